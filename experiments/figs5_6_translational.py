"""Section IV, Figs 5 and 6: the vertically fixed spring-damper-inerter (eq 22). The
inerter lengthens the natural period without changing the amplitude.

    python experiments/figs5_6_translational.py          # runs/figs5_6/, a few seconds

Writes the run folder of ``inerjax translational``: fig5.png, fig6.png, config.json,
results.json (periods, amplitudes, offsets; closed form against a numerical
integration) and trajectories.csv.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from inerjax import cli


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/figs5_6"))
    args = parser.parse_args(argv)
    return cli.main(["translational", "--out", str(args.out)])


if __name__ == "__main__":
    sys.exit(main())
