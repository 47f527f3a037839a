"""Redraw every figure in docs/ (the README's figures) from the current code.

    python experiments/docs_figures.py                   # all of them, ~10 min on 2 cores
    python experiments/docs_figures.py --only simulate   # one run: see --help

Each figure comes from one run of the command line (or of an experiment) into
``runs/docs/<run>/`` (rerunning resumes the sweeps), and is copied to ``docs/`` under the
name the README shows. ``docs/figures.json`` records, for each figure, the run and the
command that drew it, and the provenance of the code (``rundir.run_record``): which
commit drew the figures on the page.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

from inerjax import cli
from inerjax import runs as rundir

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments"))

import figs7_15_inerter_sweep  # noqa: E402
import stability_boundary  # noqa: E402

#: The stored speed-robustness fronts (run folders of ``inerjax pareto``, see the README's
#: "How robust is the fast design?" for the commands): label -> folder.
FRONTS = {
    "K, B": ROOT / "docs" / "robust" / "kb",
    "K, B + gains": ROOT / "docs" / "robust" / "coupled",
}


def draw_fronts(out: Path) -> int:
    """The stored fronts redrawn from their pareto.csv and config.json (no computing):
    each one's own figure and both together."""
    from inerjax import design as fronts
    from inerjax import plots

    out.mkdir(parents=True, exist_ok=True)
    records = {label: fronts.read_front(path / "pareto.csv") for label, path in FRONTS.items()}
    summaries = {
        label: json.loads((path / "config.json").read_text())["summary"]
        for label, path in FRONTS.items()
    }
    for (label, recs), name in zip(records.items(), ("kb", "coupled")):
        refs = summaries[label]["references"]
        title = f"{label}: {len([r for r in recs if fronts.in_front(r)])} verified designs"
        plots.plot_pareto_front(recs, out / f"{name}_pareto.png", "gsn", refs, title=title)
    plots.plot_fronts(records, out / "fronts.png", summaries["K, B"]["references"])
    return 0


def draw_robot(out: Path) -> int:
    """The model's schematic with its coordinates (no computing)."""
    from inerjax.plots.robot import plot_robot

    plot_robot(out / "robot.png")
    return 0


#: run name -> (how to run it into a folder, {file in the run folder: name in docs/}).
RUNS = {
    "robot": (draw_robot, {"robot.png": "robot.png"}),
    "translational": (
        lambda out: cli.main(["translational", "--out", str(out)]),
        {"fig5.png": "fig5.png", "fig6.png": "fig6.png"},
    ),
    "simulate": (
        lambda out: cli.main(["simulate", "--out", str(out)]),
        {
            "trajectory.png": "simulate_trajectory.png",
            "speed.png": "simulate_speed.png",
            "animation.gif": "simulate_animation.gif",
        },
    ),
    "sweep": (
        lambda out: figs7_15_inerter_sweep.main(["--out", str(out)]),
        {
            "speed.png": "sweep_speed.png",
            "step_length.png": "sweep_step_length.png",
            "step_time.png": "sweep_step_time.png",
            "floquet_max.png": "sweep_floquet_max.png",
        },
    ),
    "stability_boundary": (
        lambda out: stability_boundary.main(["--out", str(out)]),
        {
            "speed_map.png": "sweep_speed_map.png",
            "stability_boundary.png": "stability_boundary.png",
        },
    ),
    "optimise": (
        lambda out: cli.main(["optimise", "--out", str(out)]),
        {
            "paths.png": "optimise_paths.png",
            "progress.png": "optimise_progress.png",
            "gait_comparison.png": "optimise_gait_comparison.png",
        },
    ),
    "gait": (
        lambda out: cli.main(
            ["gait", "--K", "1611.062", "--B", "0.006", "--margin", "0.99", "--out", str(out)]
        ),
        {"trajectory.png": "gait_trajectory.png", "floquet.png": "gait_floquet.png"},
    ),
    "robust": (
        draw_fronts,
        {
            "fronts.png": "robust_fronts.png",
            "kb_pareto.png": "robust/kb/pareto.png",
            "coupled_pareto.png": "robust/coupled/pareto.png",
        },
    ),
}


def _relative(path: Path) -> str:
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--only",
        nargs="+",
        choices=list(RUNS),
        default=list(RUNS),
        help="the runs to redraw (default: all)",
    )
    parser.add_argument(
        "--runs",
        type=Path,
        default=ROOT / "runs" / "docs",
        help="where the runs go (default: runs/docs)",
    )
    parser.add_argument("--docs", type=Path, default=ROOT / "docs")
    args = parser.parse_args(argv)
    record_path = args.docs / "figures.json"
    record = json.loads(record_path.read_text()) if record_path.exists() else {}
    figures = dict(record.get("figures", {}))
    source = rundir.run_record({})["source"]  # the code that draws (commit, or hash)
    for name in args.only:
        run, files = RUNS[name]
        out = args.runs / name
        t0 = time.perf_counter()
        print(f"docs_figures: {name} -> {out}", file=sys.stderr, flush=True)
        status = run(out)
        if status:
            print(f"docs_figures: {name} failed (exit status {status})", file=sys.stderr)
            return status
        for source_file, target in files.items():
            shutil.copyfile(out / source_file, args.docs / target)
            figures[target] = {
                "run": name,
                "file": source_file,
                "seconds": round(time.perf_counter() - t0, 1),
                "commit": source.get("commit"),
                "dirty": source.get("dirty"),
            }
    # No machine paths: the folders relative to the repository (or as given).
    options = {k: _relative(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    record = rundir.run_record(options, figures=figures)
    rundir.write_json(record_path, record)
    print(f"wrote {args.docs}/: {' '.join(sorted(figures))} figures.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
