"""``inerjax optimise``: maximise the periodic gait's speed over the design variables
(``--vars``, K and B by default) under the stability and compression limits."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from inerjax import design, runs
from inerjax.cli import common
from inerjax.cli import problem as problem_options
from inerjax.results import Result
from inerjax.robot import UNITS


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "optimise",
        **common.examples(
            "inerjax optimise --out runs/optimise",
            "inerjax optimise --max-gsn 14 --out runs/robust",
            "inerjax optimise --vars K B KP1 KD1 KP2 KD2 --reachable --out runs/co",
        ),
        help="maximise the periodic gait's speed over K, B (or any Params leaves) under the robot's limits",
        description=(
            "Maximise the speed of the periodic gait over the spring constant K and the "
            "inertance B (or any Params leaves, --vars), each within its box (--range NAME LO "
            "HI; default K 1400-1800 N/m, B 0-0.006 kg), subject to a stable gait with margin "
            "(floquet_max <= --margin) and the leg's maximum compression <= "
            "--max-compression. --starts designs (the start, --K and --B, and a Halton set in "
            "the box) are optimised at once with vmap: bounds by projection, the stability "
            "and compression constraints by gradient projection with Gauss-Newton "
            "restoration, steps by optax (Rprop) on the projected gradient of the implicit "
            "gradients; every trial's gait is warm-started from the accepted iterate's "
            "fixed point predicted along the implicit tangent, and a trial without a stable "
            "gait on the branch is rejected and the step halved. Then a --grid x --grid "
            "grid over the box is solved as find_gait solves it (the comparison), the "
            "branch through the optimum is mapped on a --map x --map grid by continuation "
            "(the figure's speed map), and the optimum is re-solved from the paper's "
            "initial state. The optimum's gait is drawn and set beside the paper design's "
            "(K = 1500 N/m, B = 0 with the other parameters as given; its numbers in "
            "result.json as paper_design, and a row on stdout). Writes config.json, "
            "result.json, history.csv (every evaluated design of every start, with z*), "
            "grid.csv, branch_map.csv, paths.png, progress.png, gait_trajectory.png (one "
            "step of the optimum's gait from its fixed point), gait_animation.gif (the "
            "stick figure over 3 periodic steps), gait_floquet.png (its Floquet "
            "multipliers, the unit circle and the margin) and gait_comparison.png (the "
            "optimum's and the paper design's gaits: one step each and their "
            "multipliers), and columns.csv (each CSV column's unit and meaning); one "
            "progress line per iteration on stderr. Every gait solve is "
            "kept in DIR/state as it finishes: the same command rerun in DIR resumes after "
            "Ctrl-C or a kill, with the same files. The summary leads with the best "
            "verified design (re-solved from the paper's initial state to the same gait). "
            "Exit status 0 when it "
            "ran (read 'found' in result.json), 2 for a bad argument, a folder that cannot "
            "be used or a job estimated over 24 h or the machine's memory (--force runs "
            "it), 1 if writing the folder failed (the result is printed all the same)."
        ),
    )
    common.add_output_options(parser, "runs/optimise")
    common.add_force_option(parser)
    problem_options.add_design_options(parser)
    parser.add_argument(
        "--max-gsn",
        type=float,
        default=None,
        metavar="X",
        help="robustness constraint: the gait sensitivity norm of a step down <= X [m/m], "
        "with its implicit gradient (default: none; see inerjax gait --robustness)",
    )
    parser.add_argument(
        "--min-step-down",
        type=float,
        default=None,
        metavar="H",
        help="the result must survive every step down up to H [m] (2 mm grid, 200-step "
        "rollouts): a check of the fastest feasible iterates, in order, not a smooth "
        "constraint (default: none)",
    )
    parser.add_argument(
        "--starts",
        type=common.positive_int,
        default=4,
        metavar="N",
        help="starting designs optimised at once (default: 4)",
    )
    common.add_iterations_option(parser, "of the run")
    problem_options.add_reachable_option(parser, default=False)
    parser.add_argument(
        "--grid",
        type=int,
        default=7,
        metavar="N",
        help="N x N comparison grid solved from the paper's initial state; 0 for none (default: 7)",
    )
    parser.add_argument(
        "--map",
        type=int,
        default=13,
        metavar="N",
        help="N x N continuation map of the optimum's branch for paths.png; "
        "0 for none (default: 13)",
    )
    common.add_param_options(parser)
    parser.set_defaults(handler=run)


def _progress(info: dict[str, Any]) -> None:
    """A progress line on stderr; an iteration's ends with, at the pace so far (the
    starts' evaluation and ``iteration`` iterations in ``elapsed``), the most time that
    is left: every start running all its iterations (starts that converge or stall end
    sooner)."""
    line, k = info["message"], info.get("iteration")
    if info["stage"] == "optimise" and k:
        left = runs.time_left(info["elapsed"], k + 1, info["steps"] + 1)
        line += f" (at most about {left} more)"
    print(f"optimise: {line}", file=sys.stderr, flush=True)


def _print_gaits(summary: dict[str, Any]) -> None:
    """The paper design's gait beside the optimum's: one row each."""
    paper = summary.get("paper_design")
    if paper is None:
        return
    rows = [("paper design", paper)]
    if summary.get("optimum_gait") is not None:
        label = "optimum" if _unverified_best(summary) is None else "not verified"
        rows.append((label, summary["optimum_gait"]))
    print(
        f"  {'gait':<14}{'K [N/m]':>9}  {'B [g]':>6}  {'speed [m/s]':>11}  "
        f"{'step length [m]':>15}  {'step time [s]':>13}  {'floquet_max':>11}"
    )
    for label, g in rows:
        head = f"  {label:<14}{g['K']:>9.4f}  {g['B'] * 1e3:6.4f}"
        if g["speed"] is None:
            print(f"{head}  no gait: {g['status']}")
            continue
        print(
            f"{head}  {g['speed']:11.5f}  {g['step_length']:15.4f}  {g['step_time']:13.4f}"
            f"  {g['floquet_max']:11.6f}"
        )


def _design_text(best: dict[str, Any], variables) -> str:
    """The design as text: "K = 1611.0618 N/m, B = 0.006 kg (6.0000 g)" for the default
    variables; every
    variable with its unit otherwise."""
    if tuple(variables) == ("K", "B"):
        return f"K = {best['K']:.4f} N/m, B = {best['B']:.6g} kg ({best['B'] * 1e3:.4f} g)"
    return ", ".join(f"{n} = {best[n]:.6g} {UNITS[n]}" for n in variables)


def _map_point(bf: dict[str, Any]) -> str:
    names = [k for k in bf if k != "speed"]
    if names == ["K", "B"]:
        return f"K = {bf['K']:g}, B = {bf['B'] * 1e3:.4g} g"
    return ", ".join(f"{n} = {bf[n]:g}" for n in names)


def _unverified_best(summary: dict[str, Any]) -> dict[str, Any] | None:
    """result.json's ``verified_best`` where the optimiser's best is not verified (the
    paper's initial state does not run into it), else None."""
    vb = (summary.get("reevaluation") or {}).get("verified_best")
    return None if vb is None or vb["same_as_best"] else vb


def _print_verified(summary: dict[str, Any]) -> bool:
    """The headline where the optimiser's best is not verified: the best verified
    design, or that none was found. Whether the best is verified (then nothing is
    printed)."""
    vb = _unverified_best(summary)
    if vb is None:
        return True
    if vb["found"]:
        print(
            f"optimise: best verified design {_design_text(vb, summary['problem']['variables'])}: "
            f"speed {vb['speed']:.5f} m/s, floquet_max {vb['floquet_max']:.6f} (start "
            f"{vb['start']}, iteration {vb['iteration']}; re-solved from the paper's initial "
            "state it is the same gait)"
        )
    else:
        print(
            f"optimise: no verified design: none of the {vb['checked']} fastest feasible "
            "designs is the gait a robot started in the paper's initial state runs into"
        )
    return False


def _print_optimise(summary: dict[str, Any], written: list[str], out: Path) -> None:
    if not summary["found"]:
        print("optimise: no feasible design found (see history.csv for why each start failed)")
    else:
        b, c = summary["best"], summary["constraints"]
        label = "best design" if _print_verified(summary) else "faster, not verified:"
        print(
            f"optimise: {label} {_design_text(b, summary['problem']['variables'])}: "
            f"speed {b['speed']:.5f} m/s, step length "
            f"{b['step_length']:.4f} m, step time {b['step_time']:.4f} s"
        )
        print(
            f"  floquet_max {b['floquet_max']:.6f} (margin {c['stability']['limit']:g}), "
            f"max compression {b['max_compression']:.4f} m (limit "
            f"{c['compression']['limit']:g} m); active: {', '.join(c['active']) or 'none'}"
        )
        kkt = summary["kkt"]
        print(f"  relative projected gradient {kkt['relative_projected_gradient']:.1e}")
        stopped = summary["iterations"]["per_start"][b["start"]]["status"]
        if stopped != Result.CONVERGED.message:
            print(f"  its start {b['start']}: {stopped}, so not a converged optimum")
        re = summary.get("reevaluation")
        if re is not None:
            f = re["fresh"]
            speed = "n/a" if f["speed"] is None else f"{f['speed']:.5f} m/s"
            print(
                f"  re-solved from the paper's initial state: {f['status']}, speed {speed}, "
                f"same gait: {re['same_gait']}, feasible: {f['feasible']}"
            )
    _print_gaits(summary)
    for key, label in (("grid", "grid (find_gait)"), ("branch_map", "branch map")):
        g = summary.get(key)
        if g is None:
            continue
        bf = g["best_feasible"]
        if bf is None:
            print(f"  {label} {g['shape'][0]}x{g['shape'][1]}: no feasible point")
        else:
            print(
                f"  {label} {g['shape'][0]}x{g['shape'][1]}: {g['feasible_points']} feasible, "
                f"best {bf['speed']:.5f} m/s at {_map_point(bf)}; "
                f"optimum is {g['optimum_minus_best_feasible_speed']:+.5f} m/s faster"
            )
    if written:
        print(f"wrote {out}/: {' '.join(written)}")


def _figures(out):
    from inerjax.plots.run_figures import optimisation_figures  # matplotlib only to draw

    return optimisation_figures(out)


def run(args: argparse.Namespace) -> int:
    if args.grid < 0 or args.map < 0:
        raise ValueError("--grid and --map must be >= 0")
    if args.grid == 1 or args.map == 1:
        raise ValueError("--grid and --map need at least 2 points per axis (or 0 for none)")
    problem = problem_options.design_problem(
        args,
        max_gsn=args.max_gsn,
        min_step_down=args.min_step_down,
    )
    # Refused before the starts are built; the estimate printed once they are valid.
    estimate = runs.optimise_estimate(
        args.starts, args.steps, args.grid, args.map, args.reachable, args.min_step_down
    )
    runs.check("optimise", estimate, args.force, quiet=True)
    with problem_options.named_options():
        starts = design.default_starts(problem, args.starts)
    runs.check("optimise", estimate, args.force)
    # checked before computing
    folder = common.run_folder(args, (*design.RUN_FILES, *design.GAIT_FIGURES))
    outcome = design.run_optimisation(
        problem,
        starts,
        design.OptimiserSettings(steps=args.steps, reachable=args.reachable),
        grid_points=args.grid,
        map_points=args.map,
        out=folder,
        config=vars(args),
        progress=_progress,
        figures=_figures,
    )
    if args.json:
        common.print_json(outcome.summary)
    else:
        _print_optimise(outcome.summary, outcome.written if outcome.error is None else [], args.out)
    return common.finish(outcome.error)
