"""The stability boundary of the branch from the B = 0 gait over (K, B): where the
gaits lose stability as the inertance grows, by a fold (multiplier +1) at low K and
by a period doubling (multiplier -1) past the cusp where the fold disappears.

    python experiments/stability_boundary.py                            # ~15 min, 2 cores
    python experiments/stability_boundary.py --K 1460:1600:8 --B 0:0.006:16   # quicker

A sweep over the grid (its run folder holds config.json, sweep.csv, boundary.csv and
the figures, among them speed_map.png), plus stability_boundary.png: the boundary B
against K, with its kind. Rerunning resumes the sweep.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from inerjax import cli, plots, sweep


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/stability_boundary"))
    parser.add_argument("--K", default="1460:1600:15", help="the K grid [N/m] (START:STOP:N)")
    parser.add_argument("--B", default="0:0.006:31", help="the B grid [kg] (START:STOP:N)")
    parser.add_argument("--chunk", default="32", help="K lines per batch")
    args = parser.parse_args(argv)
    out: Path = args.out
    status = cli.main(["sweep", "--K", args.K, "--B", args.B, "--chunk", args.chunk,
                       "--out", str(out)])  # fmt: skip
    if status:
        return status
    result = sweep.load_sweep(out)
    plots.plot_stability_boundary(result, out / "stability_boundary.png")
    config = json.loads((out / "config.json").read_text())
    config["experiment"] = {"name": "stability_boundary", "figures": ["stability_boundary.png"]}
    (out / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    print(f"wrote {out}/stability_boundary.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
