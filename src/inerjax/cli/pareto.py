"""``inerjax pareto``: the front of top speed against robustness to a step down."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from inerjax import design, gait
from inerjax import runs as runs_pkg
from inerjax.cli import common
from inerjax.cli import problem as problem_options
from inerjax.design import OptimiserSettings, history_records, is_verified
from inerjax.robot import PARAM_FIELDS

RUN_FILES = ("config.json", "pareto.csv", "history.csv", "pareto.png", runs_pkg.COLUMNS_FILE)


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "pareto",
        **common.examples(
            "inerjax pareto --vars K B --points 10 --out runs/pareto",
            "inerjax pareto --vars K B KP1 KD1 KP2 KD2 --points 6 --seed-front docs/robust/kb/pareto.csv --out runs/co",
        ),
        help="the front of top speed against robustness (GSN of a step down)",
        description=(
            "The epsilon-constraint front of the gait's top speed against its robustness "
            "to a step down. The problem of inerjax optimise without a robustness limit "
            "gives the fast optimum and its gait sensitivity norm (GSN) of a step down; "
            "the same problem with the GSN minimised instead gives the robust end; "
            "--points limits on the GSN, from the fast end's value down to the robust "
            "end's, are then optimised as the starts of ONE "
            "batched optimiser run, started at both ends (the GSN is a smooth "
            "constraint with its implicit gradient). Each level's design is re-solved from "
            "the paper's initial state and its step-down tolerance measured by nonlinear "
            "rollouts (2 mm grid); it is verified, and a front design, where the re-solve "
            "finds the same gait and the gait survives the first step. Where fewer than "
            "--points designs are verified, --points limits over the verified span (from "
            "the fast end down to the least verified limit) are solved too, in one more "
            "batched run. --measure step-down reports the verified designs not "
            "dominated in (speed, step-down tolerance); the optimiser still constrains "
            "the GSN, its smooth surrogate. Writes config.json, pareto.csv (one row a "
            "level), history.csv (every design each run evaluated, with why a trial was "
            "rejected), pareto.png and columns.csv (each CSV column's unit and meaning); "
            "progress lines on stderr. Every computation is kept "
            "in DIR/state as it finishes: the same command rerun in DIR resumes. A job "
            "estimated over 24 h or the machine's memory is refused (--force runs it)."
        ),
    )
    common.add_output_options(parser, "runs/pareto")
    common.add_force_option(parser)
    problem_options.add_design_options(parser)
    parser.add_argument(
        "--measure",
        dest="robustness",
        choices=design.ROBUSTNESS_MEASURES,
        default="gsn",
        help="the robustness measure the front is drawn against (default: gsn)",
    )
    common.add_deprecated(parser, "--robustness", "--measure", dest="robustness",
                          choices=design.ROBUSTNESS_MEASURES)  # fmt: skip
    parser.add_argument(
        "--points", type=common.positive_int, default=10, help="levels (default: 10)"
    )
    parser.add_argument(
        "--starts",
        type=common.positive_int,
        default=4,
        metavar="N",
        help="starts of the unconstrained run (default: 4)",
    )
    common.add_iterations_option(parser, "of each run")
    parser.add_argument(
        "--step-down-max",
        type=float,
        default=0.1,
        metavar="M",
        help="largest step down [m] of each design's tolerance test, 2 mm grid (default: 0.1)",
    )
    parser.add_argument(
        "--seed-front",
        default=None,
        metavar="CSV",
        help="another front's pareto.csv (e.g. docs/robust/kb/pareto.csv) whose verified "
        "designs also start the runs, the other variables at their base values (the "
        f"paper's gains): its {design.FAST_END_SEEDS} fastest the unconstrained run, "
        "and at each level the "
        "fastest within the level's limit, so that no level is slower than its seed "
        "(default: none)",
    )
    problem_options.add_reachable_option(parser, default=True)
    common.add_param_options(parser)
    parser.set_defaults(handler=run)


def _seeds(path: str | None, problem) -> list:
    """The --seed-front designs as seeds of ``problem`` (each checked inside its box)."""
    if path is None:
        return []
    try:
        records = design.read_front(path)
    except (OSError, KeyError, ValueError) as err:
        raise ValueError(f"--seed-front {path} cannot be read as a pareto.csv: {err}") from None
    base = {f: float(getattr(problem.base, f)) for f in PARAM_FIELDS}
    try:
        seeds = design.front_seeds(records, problem.variables, base)
        for i, seed in enumerate(seeds):
            problem.check_inside(seed.theta, f"--seed-front design {i}")
    except (ValueError, KeyError) as err:
        raise ValueError(f"--seed-front {path}: {err}") from None
    return seeds


def _progress(line: str) -> None:
    # One write a line: the front's two ends report from two threads.
    sys.stderr.write(f"pareto: {line}\n")
    sys.stderr.flush()


def history_rows(front) -> list[dict[str, Any]]:
    """history.csv: every evaluated design of the front's runs, with the run's name
    (``unconstrained``; ``robust_end``, whose ``speed`` column is minus the GSN;
    ``constrained``; ``refinement``) and the start's GSN limit (empty where none)
    first, then optimise's history.csv columns; every row has every column."""
    runs = (
        ("unconstrained", front.unconstrained),
        ("robust_end", front.robust),
        ("constrained", front.constrained),
        ("refinement", front.refinement),
    )
    rows = []
    for name, result in runs:
        limits = None if result is None else result.problem.max_gsn
        for rec in [] if result is None else history_records(result):
            limit = limits[rec["start"]] if isinstance(limits, tuple) else limits
            rows.append({"run": name, "max_gsn": limit, **rec})
    keys = list(dict.fromkeys(k for r in rows for k in r))
    return [{k: r.get(k) for k in keys} for r in rows]


def _stage(run: runs_pkg.RunFolder, args, front) -> None:
    from inerjax import plots  # matplotlib only when figures are drawn

    run.json("config.json", common.run_config(args, summary=design.summary(front)))
    run.csv("pareto.csv", *runs_pkg.records_table(front.records))
    run.csv("history.csv", *runs_pkg.records_table(history_rows(front)))
    run.write_with(
        "pareto.png",
        lambda p: plots.plot_pareto_front(front.records, p, front.robustness, front.references),
    )


def _print_headline(front) -> None:
    """The first line: the fastest verified front design (re-solved from the paper's
    initial state to the same gait, and surviving the first step down), or that there
    is none."""
    verified = [r for r in front.records if is_verified(r)]
    if not verified:
        print(
            "pareto: no verified design: none re-solves to its gait from the paper's "
            "initial state and survives the first step down"
        )
        return
    r = max(verified, key=lambda r: r["speed"])
    values = ", ".join(f"{n} = {r[n]:g}" for n in front.problem.variables)
    tol = r["step_down_tolerance"]
    print(
        f"pareto: fastest verified design {r['speed']:.5f} m/s (level {r['level']}), GSN "
        f"{r['gsn_step_down']:.4f}, step-down tolerance "
        f"{'n/a' if tol is None else f'{tol:.3f} m'}, at {values}"
    )


def _fast_label(front) -> str:
    """The unconstrained run's best, and whether it is a verified front design."""
    names = front.problem.variables
    same = [
        r for r in front.records if r["found"] and [r[n] for n in names] == list(front.fast.theta)
    ]
    if not same:
        return "fast optimum (the unconstrained run's best; levels found faster designs)"
    return "fast optimum" if any(is_verified(r) for r in same) else "fast optimum (not verified)"


def _print(front, summary: dict[str, Any]) -> None:
    _print_headline(front)
    fast = _fast_label(front)
    distinct = f"{summary['distinct_front_designs']} distinct"
    if summary["seeded_levels"]:
        distinct += f", {summary['seeded_levels']} found from a seed start"
    refined = summary["refined_levels"]
    print(
        f"pareto: {fast} {front.fast.speed:.5f} m/s, GSN {front.fast_gsn:.4f}; "
        f"{summary['found']} of {len(front.records)} levels found, "
        f"{summary['same_gait']} re-solve to the same gait from the paper's initial state, "
        f"{summary['passes_step_down']} pass the step-down test; "
        f"front: {summary['front']} verified designs ({distinct})"
        + (f" ({refined} levels from refining the verified span)" if refined else "")
    )
    end = front.references.get("robust_end")
    if end is not None:
        values = ", ".join(f"{n} = {v:g}" for n, v in zip(front.problem.variables, end["theta"]))
        print(
            f"pareto: robust end (least GSN) {end['speed']:.5f} m/s, "
            f"GSN {end['gsn_step_down']:.4f} at {values}"
        )
    print(
        f"  {'level':>5} {'max_gsn':>9} {'speed':>9} {'GSN':>9} {'step-down [m]':>13}"
        "  same gait  verified"
    )
    for r in front.records:
        if not r["found"]:
            print(f"  {r['level']:>5} {r['max_gsn']:9.4f}  no feasible design")
            continue
        tol = r["step_down_tolerance"]
        tol_text = "n/a" if tol is None else f"{tol:.3f}"
        print(
            f"  {r['level']:>5} {r['max_gsn']:9.4f} {r['speed']:9.5f} {r['gsn_step_down']:9.4f}"
            f" {tol_text:>13}  {str(r['same_gait']):>9}  {is_verified(r)}"
        )


def run(args: argparse.Namespace) -> int:
    top = gait.MAX_STEP_DOWN
    if not 0.002 <= args.step_down_max <= top:
        raise ValueError(
            f"--step-down-max must be in [0.002, {top:g}] m, got {args.step_down_max:g}"
        )
    estimate = runs_pkg.pareto_estimate(args.points, args.starts, args.steps, args.step_down_max)
    runs_pkg.check("pareto", estimate, args.force, quiet=True)
    problem = problem_options.design_problem(args)
    with problem_options.named_options():  # the start, as optimise refuses it
        problem.check_inside(problem.base_theta())
    seeds = _seeds(args.seed_front, problem)
    # Up to a level a seed, each with one more start; each variable adds to the GSN's cost.
    estimate = runs_pkg.pareto_estimate(
        args.points,
        args.starts,
        args.steps,
        args.step_down_max,
        len(seeds),
        len(problem.variables),
    )
    runs_pkg.check("pareto", estimate, args.force)
    folder = common.run_folder(args, RUN_FILES)  # checked before computing
    # Every solve and check is kept in the run folder as it finishes: a rerun resumes.
    with runs_pkg.kept_in(None if folder is None else folder.path) as store:
        front = design.pareto_front(
            problem,
            points=args.points,
            robustness=args.robustness,
            starts=args.starts,
            settings=OptimiserSettings(steps=args.steps, reachable=args.reachable),
            max_size=args.step_down_max,
            progress=_progress,
            seeds=seeds,
        )
    resumed = runs_pkg.resumed_text(store)
    if resumed is not None:
        _progress(resumed)
    summary = design.summary(front)
    written, error = common.save_run(folder, lambda run: _stage(run, args, front), RUN_FILES)
    if args.json:
        common.print_json({"summary": summary, "records": front.records})
    else:
        _print(front, summary)
        common.print_written(written if error is None else [], args.out)
    return common.finish(error)
