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
import sys
from pathlib import Path

from inerjax import cli, plots, sweep
from inerjax.runs import _rundir as rundir


def main(argv: list[str] | None = None) -> int:
    name = "stability_boundary"
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/stability_boundary"))
    parser.add_argument("--K", default="1460:1600:15", help="the K grid [N/m] (START:STOP:N)")
    parser.add_argument("--B", default="0:0.006:31", help="the B grid [kg] (START:STOP:N)")
    parser.add_argument("--chunk", default="32", help="K lines per batch")
    args = parser.parse_args(argv)
    out: Path = args.out
    status = cli.main(
        ["sweep", "--K", args.K, "--B", args.B, "--chunk", args.chunk, "--out", str(out)]
    )
    if status:
        return status
    result = sweep.load_sweep(out)
    path = out / "stability_boundary.png"
    rundir.write_with(path, lambda p: plots.plot_stability_boundary(result, p))
    # The sweep's config.json is the sweep's; the experiment records itself beside it.
    record = rundir.run_record(vars(args), experiment=name, figures=[path.name])
    rundir.write_json(out / "experiment.json", record)
    print(f"wrote {out}/: {path.name} experiment.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
