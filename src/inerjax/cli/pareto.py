"""``inerjax pareto``: the front of top speed against robustness to a step down."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from inerjax import budget, robustness, rundir
from inerjax import pareto as front_module
from inerjax.cli import common
from inerjax.cli import problem as problem_options
from inerjax.design import OptimiserSettings
from inerjax.fronts import is_verified

RUN_FILES = ("config.json", "pareto.csv", "pareto.png")


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "pareto",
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
            "batched run. --robustness step-down reports the verified designs not "
            "dominated in (speed, step-down tolerance); the optimiser still constrains "
            "the GSN, its smooth surrogate. Writes config.json, pareto.csv (one row a "
            "level) and pareto.png; progress lines on stderr. A job estimated over 24 h "
            "or the machine's memory is refused (--force runs it)."
        ),
    )
    common.add_output_options(parser, "runs/pareto")
    common.add_force_option(parser)
    problem_options.add_design_options(parser)
    parser.add_argument(
        "--robustness",
        choices=front_module.ROBUSTNESS_MEASURES,
        default="gsn",
        help="what the front is drawn against (default: gsn)",
    )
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
    parser.add_argument(
        "--steps",
        type=common.positive_int,
        default=40,
        metavar="M",
        help="largest number of trial steps per start of each run (default: 40)",
    )
    parser.add_argument(
        "--step-down-max",
        type=float,
        default=0.1,
        metavar="M",
        help="largest step down [m] of each design's tolerance test, 2 mm grid (default: 0.1)",
    )
    problem_options.add_reachable_option(parser, default=True)
    common.add_param_options(parser)
    parser.set_defaults(handler=run)


def _progress(line: str) -> None:
    print(f"pareto: {line}", file=sys.stderr, flush=True)


def _stage(run: rundir.RunFolder, args, front) -> None:
    from inerjax import plots  # matplotlib only when figures are drawn

    run.json("config.json", common.run_config(args, summary=front_module.summary(front)))
    run.csv("pareto.csv", *rundir.records_table(front.records))
    run.write_with(
        "pareto.png",
        lambda p: plots.plot_pareto_front(front.records, p, front.robustness, front.references),
    )


def _print(front, summary: dict[str, Any]) -> None:
    print(
        f"pareto: fast optimum {front.fast.speed:.5f} m/s, GSN {front.fast_gsn:.4f}; "
        f"{summary['found']} of {len(front.records)} levels found, "
        f"{summary['same_gait']} re-solve to the same gait from the paper's initial state, "
        f"{summary['passes_step_down']} pass the step-down test; "
        f"front: {summary['front']} verified designs"
        + (
            f" ({summary['refined_levels']} levels from refining the verified span)"
            if summary["refined_levels"]
            else ""
        )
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
    top = robustness.MAX_STEP_DOWN
    if not 0.002 <= args.step_down_max <= top:
        raise ValueError(
            f"--step-down-max must be in [0.002, {top:g}] m, got {args.step_down_max:g}"
        )
    estimate = budget.pareto_estimate(args.points, args.starts, args.steps, args.step_down_max)
    budget.check("pareto", estimate, args.force, quiet=True)
    problem = problem_options.design_problem(args)
    with problem_options.named_options():  # the start, as optimise refuses it
        problem.check_inside(problem.base_theta())
    budget.check("pareto", estimate, args.force)
    folder = common.run_folder(args, RUN_FILES)  # checked before computing
    front = front_module.pareto_front(
        problem,
        points=args.points,
        robustness=args.robustness,
        starts=args.starts,
        settings=OptimiserSettings(steps=args.steps, reachable=args.reachable),
        max_size=args.step_down_max,
        progress=_progress,
    )
    summary = front_module.summary(front)
    written, error = common.save_run(folder, lambda run: _stage(run, args, front), RUN_FILES)
    if args.json:
        print(rundir.json_text({"summary": summary, "records": front.records}))
    else:
        _print(front, summary)
        common.print_written(written if error is None else [], args.out)
    return common.finish(error)
