"""Section V, Figs 7-15: running speed, step length and step time against the
inertance B for K = 1500, 1525 and 1550 N/m, one figure each as in the paper.

    python experiments/figs7_15_inerter_sweep.py                  # runs/figs7_15/, ~4 min
    python experiments/figs7_15_inerter_sweep.py --B 0:0.004:11   # a coarser grid

Runs ``inerjax sweep --K 1500 1525 1550 --B 0:0.004:41`` into the run folder
(config.json, sweep.csv, boundary.csv and the combined figures: speed.png,
step_length.png, step_time.png, floquet_max.png) and adds fig7.png ... fig15.png.
Rerunning resumes the sweep: nothing finished is recomputed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from inerjax import cli, plots, sweep
from inerjax.runs import _rundir as rundir

PAPER_K = ("1500", "1525", "1550")


def main(argv: list[str] | None = None) -> int:
    name = "figs7_15_inerter_sweep"
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/figs7_15"))
    parser.add_argument("--B", default="0:0.004:41", help="the B grid [kg] (START:STOP:N)")
    args = parser.parse_args(argv)
    out: Path = args.out
    status = cli.main(["sweep", "--K", *PAPER_K, "--B", args.B, "--out", str(out)])
    if status:
        return status
    result = sweep.load_sweep(out)
    figures = []
    for number, _, _ in plots.PAPER_SWEEP_FIGURES:
        path = out / f"fig{number}.png"
        rundir.write_with(path, lambda p, n=number: plots.plot_paper_sweep_figure(result, n, p))
        figures.append(path.name)
    # The sweep's config.json is the sweep's; the experiment records itself beside it.
    record = rundir.run_record(vars(args), experiment=name, figures=figures)
    rundir.write_json(out / "experiment.json", record)
    print(f"wrote {out}/: {' '.join(figures)} experiment.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
