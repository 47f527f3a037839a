"""``inerjax translational``: Section IV, the vertically fixed spring-damper-inerter
(Figs 5 and 6)."""

from __future__ import annotations

import argparse
from typing import Any

from inerjax import robot, runs
from inerjax.cli import common

_TRANSLATIONAL_DEFAULTS = {"M1": 5.0, "K1": 1500.0, "B1": 0.0, "D1": 0.0}


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "translational",
        **common.examples(
            "inerjax translational",
            "inerjax translational --json --no-write",
            "inerjax translational --M1 5 --K1 1500 --B1 3 --D1 10 --out runs/custom",
        ),
        help="Section IV: the vertically fixed spring-damper-inerter (Figs 5 and 6)",
        description=(
            "Evaluate eq (26)/(27) for the paper's four conditions (Normal, Mass, Spring, "
            "Inerter) and the inerter sweep B1 = 0, 5, 10, 14.7, check each against a "
            "numerical integration of eq (22), and write fig5.png, fig6.png, config.json, "
            "results.json, trajectories.csv and columns.csv (each CSV column's unit and "
            "meaning). Giving any of --M1/--K1/--B1/--D1 adds a "
            '"custom" condition (the others default to the Normal condition). '
            "The offset is the static equilibrium -M1 g/K1 (negative); only under-damped "
            "motion (zeta < 1) is covered."
        ),
    )
    common.add_output_options(parser, "runs/translational")
    common.add_force_option(parser)
    parser.add_argument("--t-end", type=float, default=1.5, help="end time [s] (default: 1.5)")
    parser.add_argument(
        "--dt", type=float, default=1e-3, help="sampling interval [s] (default: 0.001)"
    )
    parser.add_argument(
        "--substeps",
        type=int,
        default=4,
        help="Runge-Kutta steps per sampling interval (default: 4)",
    )
    units = {"M1": "kg", "K1": "N/m", "B1": "kg, i.e. N/(m/s^2)", "D1": "N s/m"}
    for name, unit in units.items():
        parser.add_argument(
            f"--{name}",
            type=float,
            default=None,
            help=f"custom condition: {name} [{unit}] (default {_TRANSLATIONAL_DEFAULTS[name]:g})",
        )
    parser.set_defaults(handler=run)


def _print_table(results: dict[str, list[dict[str, Any]]]) -> None:
    header = (
        f"{'condition':<10} {'M1':>6} {'K1':>7} {'B1':>6} {'D1':>6} {'period [s]':>11} "
        f"{'amplitude [m]':>14} {'offset [m]':>11} {'max |err| [m]':>14}"
    )
    for title, rows in (
        ("Fig. 5 conditions", results["conditions"]),
        ("Fig. 6 inerter sweep", results["sweep"]),
    ):
        print(title)
        print(header)
        for row in rows:
            print(
                f"{row['name']:<10} {row['M1']:>6g} {row['K1']:>7g} {row['B1']:>6g} "
                f"{row['D1']:>6g} {row['period']:>11.4f} {row['amplitude']:>14.5f} "
                f"{row['offset']:>11.5f} {row['max_error_vs_numerical']:>14.1e}"
            )
        print()


_TRANSLATIONAL_FILES = (
    "fig5.png",
    "fig6.png",
    "config.json",
    "results.json",
    "trajectories.csv",
    runs.COLUMNS_FILE,
)


def run(args: argparse.Namespace) -> int:
    conditions = dict(robot.PAPER_CONDITIONS)
    custom = {k: getattr(args, k) for k in _TRANSLATIONAL_DEFAULTS}
    if any(v is not None for v in custom.values()):
        values = {k: (_TRANSLATIONAL_DEFAULTS[k] if v is None else v) for k, v in custom.items()}
        conditions["custom"] = robot.translational_params(**values)
    samples = robot.time_samples(args.t_end, args.dt, args.substeps)
    runs.check("translational", runs.translational_estimate(samples), args.force)
    folder = common.run_folder(args, _TRANSLATIONAL_FILES)
    analysis = robot.analyse_translational(
        t_end=args.t_end, dt=args.dt, conditions=conditions, substeps=args.substeps
    )
    results = {
        "conditions": [robot.condition_record(r) for r in analysis.conditions],
        "sweep": [robot.condition_record(r) for r in analysis.sweep],
    }

    def stage(run: runs.RunFolder) -> None:
        from inerjax import plots  # matplotlib only when figures are drawn

        run.write_with("fig5.png", lambda p: plots.plot_translational_conditions(analysis, p))
        run.write_with("fig6.png", lambda p: plots.plot_translational_sweep(analysis, p))
        run.json("config.json", common.run_config(args, command="translational"))
        run.json("results.json", runs.versioned(results))
        run.csv("trajectories.csv", *robot.trajectory_table(analysis))

    written, error = common.save_run(folder, stage)
    if args.json:
        common.print_json(results)
    else:
        _print_table(results)
        common.print_written(written if error is None else [], args.out)
    return common.finish(error)
