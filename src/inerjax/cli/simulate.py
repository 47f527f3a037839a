"""``inerjax simulate``: run the robot for N steps from the paper's initial state
(Sections II-III and V)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from typing import Any

from inerjax import robot, runs
from inerjax.cli import common
from inerjax.results import Result
from inerjax.robot import PARAM_FIELDS, UNITS, Params, Settings

_LAST_STEP_FIELDS = ("speed", "step_length", "step_time", "stance_time", "flight_time")

#: The paper's speed of the converged gait with its parameters (Section V) [m/s].
_PAPER_SPEED = 0.89


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "simulate",
        **common.examples(
            "inerjax simulate --steps 150 --out runs/simulate",
            "inerjax simulate --K 1525 --steps 300 --json --no-write",
        ),
        help="Sections II-III, V: run the robot for N steps from the paper's initial state",
        description=(
            "Iterate the step map (stance, lift-off at F_z = 0, flight, touch-down, "
            "inelastic impact; the conventions of src/inerjax/robot/_hybrid.py) for N steps from "
            "the paper's initial state (th1 = 0.30 rad, l1 = 0.65 m, at rest in stance) and "
            "write config.json, steps.csv (one row a step: status, speed, step length, "
            "times, touch-down and lift-off postures, alpha, diagnostics), trajectory.png "
            "and animation.gif (the last M steps), speed.png (speed per step) and "
            "columns.csv (each CSV column's unit and meaning). "
            "A step that fails (fall, leg collapse, scuff, no lift-off or touch-down, "
            "alpha out of the arcsine's domain) ends the run: the steps before it are "
            "kept, the failure is reported (status, failed_at_step) and the figures show "
            "the last completed steps. Exit status: 0 when the simulation ran, whether or "
            "not the robot kept running (read 'status' in the output); 2 for a bad "
            "argument, invalid parameters, a run folder that cannot be used or a job "
            "estimated over 24 h or the machine's memory (--force runs it); 1 if writing "
            "the run folder failed (the result is printed all the same). Runs of more than "
            "1000 steps report their progress on stderr."
        ),
    )
    common.add_output_options(parser, "runs/simulate")
    common.add_force_option(parser)
    parser.add_argument(
        "--steps",
        type=common.positive_int,
        default=150,
        metavar="N",
        help="number of steps to run (default: 150, as in the paper)",
    )
    parser.add_argument(
        "--last",
        type=common.positive_int,
        default=5,
        metavar="M",
        help="number of final completed steps drawn in trajectory.png and animation.gif "
        "(default: 5)",
    )
    common.add_param_options(parser)
    parser.set_defaults(handler=run)


_SIMULATE_FILES = ("config.json", "steps.csv", runs.COLUMNS_FILE)
_SIMULATE_FIGURES = ("trajectory.png", "speed.png", "animation.gif")


def _simulate_figures(run: runs.RunFolder, traj, params, rows, completed: int, n: int):
    """Stage trajectory.png, speed.png and animation.gif: ``traj``, the time histories of
    the last completed steps, and the speed of every completed step."""
    from inerjax import plots  # matplotlib only when figures are drawn

    shown = int(traj.t.shape[0])
    first = completed - shown
    span = f"step {first + 1}" if shown == 1 else f"steps {first + 1}-{completed}"
    title = f"Running model: {span} of {n}"
    run.write_with(
        "trajectory.png", lambda p: plots.plot_step_trajectory(traj, params, p, title=title)
    )
    paper = all(float(getattr(params, f)) == float(getattr(Params(), f)) for f in PARAM_FIELDS)
    speeds = [row["speed"] for row in rows[:completed]]
    run.write_with(
        "speed.png",
        lambda p: plots.plot_speed(
            speeds,
            p,
            reference=_PAPER_SPEED if paper else None,
            title=f"Running speed per step ({completed} of {n} steps completed)",
        ),
    )
    run.write_with("animation.gif", lambda p: plots.animate_steps(traj, params, p))


def _simulate_progress(t0: float):
    def progress(done: int, steps: int) -> None:
        elapsed = time.perf_counter() - t0
        left = elapsed * (steps - done) / done if done else float("nan")
        print(
            f"simulate: {done:,} of {steps:,} steps [{elapsed:.0f} s, about {left:.0f} s left]",
            file=sys.stderr,
            flush=True,
        )

    return progress


def _print_simulate_summary(summary: dict[str, Any], rows, params, written, out) -> None:
    n, done = summary["steps_requested"], summary["steps_completed"]
    print(
        f"simulate: {done} of {n} steps completed, status: {summary['status']} "
        f"(K = {float(params.K):g} N/m, B = {float(params.B):g} kg, "
        f"slope = {float(params.slope):g} rad)"
    )
    if summary["failed_at_step"] is not None:
        k = summary["failed_at_step"]
        kept = f"steps 1-{k - 1} completed and kept" if k > 1 else "no step completed"
        print(f"failed at step {k}: {summary['status']} ({kept})")
    last = summary["last_step"]
    if last is not None:
        row = rows[last["step"] - 1]
        print(
            f"last completed step ({last['step']}): speed {last['speed']:.4f} m/s, "
            f"step length {last['step_length']:.4f} m, step time {last['step_time']:.4f} s "
            f"(stance {last['stance_time']:.4f} s, flight {last['flight_time']:.4f} s)"
        )
        print(
            f"  leg angle at touch-down {row['theta_td']:.4f} rad, at lift-off "
            f"{row['theta_lo']:.4f} rad, alpha {row['alpha']:.4f} rad, "
            f"max compression {row['max_compression']:.4f} m"
        )
        if last["step"] > 1:
            change = last["speed"] - rows[last["step"] - 2]["speed"]
            print(f"  speed change from the step before: {change:+.2e} m/s")
    common.print_written(written, out)


def run(args: argparse.Namespace) -> int:
    params = common.params_from_args(args)
    settings = Settings()
    n = args.steps
    runs.check("simulate", runs.simulate_estimate(n), args.force)
    folder = common.run_folder(args, (*_SIMULATE_FILES, *_SIMULATE_FIGURES))
    # A long run goes in chunks, with a progress line after each on stderr.
    progress = _simulate_progress(time.perf_counter()) if n > robot.PROGRESS_CHUNK else None
    rollout = robot.simulate(params, steps=n, settings=settings, progress=progress)
    completed = int(rollout.completed)
    status = int(rollout.status)
    failed = status != Result.OK
    rows = robot.step_rows(rollout.info, completed + 1 if failed else completed)
    summary = {
        "status": Result.message_of(status),
        "steps_completed": completed,
        "steps_requested": n,
        "failed_at_step": completed + 1 if failed else None,
        "last_step": (
            {"step": completed, **{f: rows[completed - 1][f] for f in _LAST_STEP_FIELDS}}
            if completed
            else None
        ),
    }
    traj = None
    if folder is not None and completed:
        shown = min(args.last, completed)
        traj = robot.rollout_trajectory(rollout, params, first=completed - shown, count=shown)

    def stage(run: runs.RunFolder) -> None:
        config = common.run_config(
            args,
            command="simulate",
            params={f: float(getattr(params, f)) for f in PARAM_FIELDS},
            param_units=dict(UNITS),
            settings=dataclasses.asdict(settings),
            initial_state=[float(v) for v in rollout.states[0]],
            dtype=str(rollout.states.dtype),
            steps_csv_units={"step": "1-based", "status": "name", **robot.STEP_COLUMNS},
            result=summary,
        )
        run.json("config.json", config)
        run.csv("steps.csv", *robot.steps_table(rows))
        if traj is not None:
            _simulate_figures(run, traj, params, rows, completed, n)

    expected = (*_SIMULATE_FILES, *(_SIMULATE_FIGURES if completed else ()))
    written, error = common.save_run(folder, stage, expected)
    if args.json:
        common.print_json(summary)
    else:
        _print_simulate_summary(summary, rows, params, written if error is None else [], args.out)
        if folder is not None and not completed:
            print("no step completed: trajectory.png, speed.png and animation.gif not drawn")
    return common.finish(error)
