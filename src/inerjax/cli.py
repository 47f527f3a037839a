"""The ``inerjax`` command line: a thin layer over the library.

Each subcommand is registered by ``_add_<name>(subparsers)``, which sets the handler
``_run_<name>(args) -> int``; :func:`main` parses, turns float64 on, and runs the
handler through :func:`_guarded`, so every subcommand reports a bad argument the same
way: one line on stderr and exit status 2. To add a subcommand, write the pair and list
``_add_<name>`` in ``_SUBCOMMANDS``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any, NoReturn

import jax

from inerjax import rundir

EXIT_USAGE = 2
"""Exit status for a bad argument or invalid parameters (as argparse uses)."""

EXIT_FAILURE = 1


#: What argparse must read as a negative number (a value), not as an option: as well as
#: "-5" and "-0.5", exponents ("-1e5"), infinity and NaN ("-inf"; the validation then
#: refuses what is bad, with its reason).
_NEGATIVE_NUMBER = re.compile(
    r"^-(?:(?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?|inf|infinity|nan)$", re.IGNORECASE
)


class _ArgumentParser(argparse.ArgumentParser):
    """argparse, but an error is one line on stderr (no usage block) and exit status 2,
    and every negative number is a value."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # argparse's own pattern takes "-inf" and "-1e5" for options ("expected one
        # argument"); subparsers are built with this class, so they share the fix.
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _fail(message: str, status: int = EXIT_USAGE) -> int:
    print(f"inerjax: error: {message}", file=sys.stderr)
    return status


def _guarded(handler: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """Run a subcommand; a ``ValueError`` (parameter validation, a job too large) or a
    run folder that cannot be used becomes one stderr line and exit status 2, a failure
    to write status 1."""
    try:
        return handler(args)
    except (ValueError, rundir.RunFolderError) as err:
        return _fail(str(err))
    except rundir.WriteError as err:
        return _fail(str(err), EXIT_FAILURE)
    except OSError as err:
        where = f": {err.filename}" if err.filename else ""
        return _fail(f"{err.strerror or err}{where}", EXIT_FAILURE)


def _version() -> str:
    try:
        return metadata.version("inerjax")
    except metadata.PackageNotFoundError:
        return "unknown"


def _run_config(args: argparse.Namespace, **extra: Any) -> dict[str, Any]:
    """What ``config.json`` records for any subcommand: the parsed arguments, versions."""
    options = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    options.pop("handler", None)
    return {
        **options,
        **extra,
        "inerjax_version": _version(),
        "jax_version": jax.__version__,
        "jax_enable_x64": bool(jax.config.jax_enable_x64),
    }


def _add_output_options(parser: argparse.ArgumentParser, default_out: str) -> None:
    parser.add_argument(
        "--out",
        type=Path,
        default=Path(default_out),
        metavar="DIR",
        help=f"run folder for figures and results, created if missing (default: {default_out})",
    )
    parser.add_argument(
        "--no-write", action="store_true", help="compute and print only; write no run folder"
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object to stdout instead of a table"
    )


def _add_force_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--force",
        action="store_true",
        help="run even a job estimated to take more than 24 h or more memory than the "
        "machine has (refused otherwise)",
    )


def _run_folder(args: argparse.Namespace, names: Sequence[str]) -> rundir.RunFolder | None:
    """The run folder (``--out``), created and checked before any computation (a folder
    that cannot be written is an error, exit status 2); None with ``--no-write``."""
    return None if args.no_write else rundir.RunFolder(args.out, names)


def _save_run(folder: rundir.RunFolder | None, stage, expected=None):
    """Write the run's files (``stage(folder)`` stages them); return the names written
    and the error, if any (then some or none were written: the error says which)."""
    if folder is None:
        return [], None
    try:
        return folder.save(stage, expected), None
    except rundir.WriteError as err:
        return err.written, err


def _finish(error: rundir.WriteError | None) -> int:
    """The exit status after the result has been printed: 1 (and the error's one line)
    if the run folder could not be written."""
    return 0 if error is None else _fail(str(error), EXIT_FAILURE)


# -- translational (Section IV, Figs 5 and 6) --------------------------------------------------

_TRANSLATIONAL_DEFAULTS = {"M1": 5.0, "K1": 1500.0, "B1": 0.0, "D1": 0.0}


def _add_translational(subparsers) -> None:
    parser = subparsers.add_parser(
        "translational",
        help="Section IV: the vertically fixed spring-damper-inerter (Figs 5 and 6)",
        description=(
            "Evaluate eq (26)/(27) for the paper's four conditions (Normal, Mass, Spring, "
            "Inerter) and the inerter sweep B1 = 0, 5, 10, 14.7, check each against a "
            "numerical integration of eq (22), and write fig5.png, fig6.png, config.json, "
            "results.json and trajectories.csv. Giving any of --M1/--K1/--B1/--D1 adds a "
            '"custom" condition (the others default to the Normal condition). '
            "The offset is the static equilibrium -M1 g/K1 (negative); only under-damped "
            "motion (zeta < 1) is covered."
        ),
    )
    _add_output_options(parser, "runs/translational")
    _add_force_option(parser)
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
    units = {"M1": "kg", "K1": "N/m", "B1": "N/(m/s^2)", "D1": "N/(m/s)"}
    for name, unit in units.items():
        parser.add_argument(
            f"--{name}",
            type=float,
            default=None,
            help=f"custom condition: {name} [{unit}] (default {_TRANSLATIONAL_DEFAULTS[name]:g})",
        )
    parser.set_defaults(handler=_run_translational)


def _condition_record(r) -> dict[str, Any]:
    c = r.characteristics
    return {
        "name": r.name,
        **{f: float(getattr(r.params, f)) for f in ("M1", "K1", "B1", "D1", "g")},
        "period": c.period,
        "damped_period": c.damped_period,
        "zeta": c.zeta,
        "amplitude": c.amplitude,
        "offset": c.offset,
        "max_error_vs_numerical": r.max_error,
    }


def _print_table(results: dict[str, list[dict[str, Any]]]) -> None:
    header = (
        f"{'condition':<10} {'M1':>6} {'K1':>7} {'B1':>6} {'D1':>6} {'period [s]':>11} "
        f"{'amplitude [m]':>14} {'offset [m]':>11} {'max |err| [m]':>14}"
    )
    for title, rows in (("Fig. 5 conditions", results["conditions"]),
                        ("Fig. 6 inerter sweep", results["sweep"])):  # fmt: skip
        print(title)
        print(header)
        for row in rows:
            print(
                f"{row['name']:<10} {row['M1']:>6g} {row['K1']:>7g} {row['B1']:>6g} "
                f"{row['D1']:>6g} {row['period']:>11.4f} {row['amplitude']:>14.5f} "
                f"{row['offset']:>11.5f} {row['max_error_vs_numerical']:>14.1e}"
            )
        print()


_TRANSLATIONAL_FILES = ("fig5.png", "fig6.png", "config.json", "results.json", "trajectories.csv")


def _trajectory_table(analysis):
    """trajectories.csv: the header and the rows (one a sample), as strings."""
    rows = (*analysis.conditions, *analysis.sweep)
    header = ["t_s", *(f"z_m[{r.name}]" for r in rows)]
    # "+ 0.0" turns the -0.0 of z(0) = offset * 0 into 0.
    lines = (
        [f"{t:.6g}", *(f"{float(r.z[i]) + 0.0:.17g}" for r in rows)]
        for i, t in enumerate(analysis.t)
    )
    return header, lines


def _run_translational(args: argparse.Namespace) -> int:
    from inerjax import budget, plots
    from inerjax import translational as tr

    conditions = dict(tr.PAPER_CONDITIONS)
    custom = {k: getattr(args, k) for k in _TRANSLATIONAL_DEFAULTS}
    if any(v is not None for v in custom.values()):
        values = {k: (_TRANSLATIONAL_DEFAULTS[k] if v is None else v) for k, v in custom.items()}
        conditions["custom"] = tr.translational_params(**values)
    samples = tr.time_samples(args.t_end, args.dt, args.substeps)
    budget.check("translational", budget.translational_estimate(samples), args.force)
    folder = _run_folder(args, _TRANSLATIONAL_FILES)
    analysis = tr.analyse_translational(
        t_end=args.t_end, dt=args.dt, conditions=conditions, substeps=args.substeps
    )
    results = {
        "conditions": [_condition_record(r) for r in analysis.conditions],
        "sweep": [_condition_record(r) for r in analysis.sweep],
    }

    def stage(run: rundir.RunFolder) -> None:
        run.write_with("fig5.png", lambda p: plots.plot_translational_conditions(analysis, p))
        run.write_with("fig6.png", lambda p: plots.plot_translational_sweep(analysis, p))
        run.json("config.json", _run_config(args, command="translational"))
        run.json("results.json", results)
        run.csv("trajectories.csv", *_trajectory_table(analysis))

    written, error = _save_run(folder, stage)
    if args.json:
        print(json.dumps(results))
    else:
        _print_table(results)
        if written and error is None:
            print(f"wrote {args.out}/: {' '.join(written)}")
    return _finish(error)


# -- simulate (Sections II-III and V) ----------------------------------------------------------

_PARAM_HELP = {
    "m1": "foot mass",
    "m2": "body mass",
    "l0": "natural leg length",
    "K": "leg spring constant",
    "B": "inerter constant (inertance)",
    "I": "body inertia about the hip",
    "g": "gravitational acceleration",
    "KP1": "stance body-attitude gain, eq (17)",
    "KD1": "stance body-rate gain, eq (17)",
    "KP2": "flight leg-angle gain, eq (18)",
    "KD2": "flight leg-rate gain, eq (18)",
    "slope": "slope angle phi, downhill is +x",
}

#: Columns of steps.csv: the StepInfo fields written per step, SI units.
_STEP_COLUMNS = {
    "speed": "m/s",
    "step_length": "m",
    "step_time": "s",
    "stance_time": "s",
    "flight_time": "s",
    "theta_td": "rad",
    "theta_lo": "rad",
    "l_td": "m",
    "l_lo": "m",
    "alpha": "rad",
    "max_compression": "m",
    "foot_clearance": "m",
    "dip_depth": "m",
    "impact_loss": "J",
}

_LAST_STEP_FIELDS = ("speed", "step_length", "step_time", "stance_time", "flight_time")

#: The paper's speed of the converged gait with its parameters (Section V) [m/s].
_PAPER_SPEED = 0.89


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _add_param_options(parser: argparse.ArgumentParser, exclude: tuple[str, ...] = ()) -> None:
    """``--<field>`` for every Params field not in ``exclude``, defaulting to the paper's
    values."""
    from inerjax.params import PAPER_VALUES, PARAM_FIELDS, UNITS

    for name in PARAM_FIELDS:
        if name in exclude:
            continue
        parser.add_argument(
            f"--{name}",
            type=float,
            default=None,
            metavar="VALUE",
            help=f"{_PARAM_HELP[name]} [{UNITS[name]}] (default: {PAPER_VALUES[name]:g})",
        )


def _params_from_args(args: argparse.Namespace):
    """Params from the ``--<field>`` options (validated: a bad value is a ValueError)."""
    from inerjax.params import PARAM_FIELDS, Params

    return Params(**{f: getattr(args, f) for f in PARAM_FIELDS if getattr(args, f) is not None})


def _add_simulate(subparsers) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="Sections II-III, V: run the robot for N steps from the paper's initial state",
        description=(
            "Iterate the step map (stance, lift-off at F_z = 0, flight, touch-down, "
            "inelastic impact; the conventions of src/inerjax/hybrid.py) for N steps from "
            "the paper's initial state (th1 = 0.30 rad, l1 = 0.65 m, at rest in stance) and "
            "write config.json, steps.csv (one row a step: status, speed, step length, "
            "times, touch-down and lift-off postures, alpha, diagnostics), trajectory.png "
            "and animation.gif (the last M steps) and speed.png (speed per step). "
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
    _add_output_options(parser, "runs/simulate")
    _add_force_option(parser)
    parser.add_argument(
        "--steps",
        type=_positive_int,
        default=150,
        metavar="N",
        help="number of steps to run (default: 150, as in the paper)",
    )
    parser.add_argument(
        "--last",
        type=_positive_int,
        default=5,
        metavar="M",
        help="number of final completed steps drawn in trajectory.png and animation.gif "
        "(default: 5)",
    )
    _add_param_options(parser)
    parser.set_defaults(handler=_run_simulate)


def _step_rows(info, count: int) -> list[dict[str, Any]]:
    """The first ``count`` steps of a rollout's StepInfo as records (NaN where unknown)."""
    import numpy as np

    from inerjax.simulate import status_name

    status = np.asarray(info.status)
    columns = {name: np.asarray(getattr(info, name), float) for name in _STEP_COLUMNS}
    return [
        {
            "step": k + 1,
            "status": status_name(status[k]),
            **{name: float(values[k]) for name, values in columns.items()},
        }
        for k in range(count)
    ]


_SIMULATE_FILES = ("config.json", "steps.csv")
_SIMULATE_FIGURES = ("trajectory.png", "speed.png", "animation.gif")


def _steps_table(rows: list[dict[str, Any]]):
    """steps.csv: the header and the rows (one a step; repr keeps every digit)."""
    header = ["step", "status", *_STEP_COLUMNS]
    return header, ([r["step"], r["status"], *(repr(r[c]) for c in _STEP_COLUMNS)] for r in rows)


def _simulate_figures(run: rundir.RunFolder, traj, params, rows, completed: int, n: int):
    """Stage trajectory.png, speed.png and animation.gif: ``traj``, the time histories of
    the last completed steps, and the speed of every completed step."""
    from inerjax import plots
    from inerjax.params import PARAM_FIELDS, Params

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
    import time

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
    if written:
        print(f"wrote {out}/: {' '.join(written)}")


def _run_simulate(args: argparse.Namespace) -> int:
    import dataclasses
    import time

    import numpy as np

    from inerjax import budget
    from inerjax.hybrid import OK
    from inerjax.params import PARAM_FIELDS, UNITS, Settings
    from inerjax.simulate import PROGRESS_CHUNK, rollout_trajectory, simulate, status_name

    params = _params_from_args(args)
    settings = Settings()
    n = args.steps
    budget.check("simulate", budget.simulate_estimate(n), args.force)
    folder = _run_folder(args, (*_SIMULATE_FILES, *_SIMULATE_FIGURES))
    # A long run goes in chunks, with a progress line after each on stderr.
    progress = _simulate_progress(time.perf_counter()) if n > PROGRESS_CHUNK else None
    rollout = simulate(params, steps=n, settings=settings, progress=progress)
    completed = int(rollout.completed)
    status = int(rollout.status)
    failed = status != OK
    rows = _step_rows(rollout.info, completed + 1 if failed else completed)
    summary = {
        "status": status_name(status),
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
        traj = rollout_trajectory(rollout, params, first=completed - shown, count=shown)

    def stage(run: rundir.RunFolder) -> None:
        config = _run_config(
            args,
            command="simulate",
            params={f: float(getattr(params, f)) for f in PARAM_FIELDS},
            param_units=dict(UNITS),
            settings=dataclasses.asdict(settings),
            initial_state=[float(v) for v in rollout.states[0]],
            dtype=str(rollout.states.dtype),
            numpy_version=np.__version__,
            steps_csv_units={"step": "1-based", "status": "name", **_STEP_COLUMNS},
            result=summary,
        )
        run.json("config.json", config)
        run.csv("steps.csv", *_steps_table(rows))
        if traj is not None:
            _simulate_figures(run, traj, params, rows, completed, n)

    expected = (*_SIMULATE_FILES, *(_SIMULATE_FIGURES if completed else ()))
    written, error = _save_run(folder, stage, expected)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_simulate_summary(summary, rows, params, written if error is None else [], args.out)
        if folder is not None and not completed:
            print("no step completed: trajectory.png, speed.png and animation.gif not drawn")
    return _finish(error)


# -- gait (periodic gaits) ----------------------------------------------------------------------


def _add_gait(subparsers) -> None:
    parser = subparsers.add_parser(
        "gait",
        help="find the 1-periodic gait of one design, its stability and gradients",
        description=(
            "Solve P(z) = z for the Poincare map P (post-impact section) by Newton's method "
            "with exact Jacobians, starting from a rollout of the paper's initial state, "
            "and report the gait's speed, step length and times, its Floquet multipliers "
            "and the gradients of speed, step length, step time and floquet_max with "
            "respect to K [per N/m] and B [per kg] by implicit differentiation. "
            "Exit status 0 when the solve ran (read 'status': a design without a gait is "
            "a result), 2 for a bad argument."
        ),
    )
    _add_param_options(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(handler=_run_gait)


def _gait_record(g, grads) -> dict[str, Any]:
    import numpy as np

    from inerjax import gait as gait_mod

    ok = int(g.status) == gait_mod.CONVERGED
    value = lambda x: float(x) if ok else None
    floquet = np.asarray(g.floquet)
    return {
        "status": gait_mod.status_name(g.status, g.step_status),
        "converged": ok,
        "z": [float(x) for x in np.asarray(g.z)] if ok else None,
        "residual": float(g.residual),
        "iterations": int(g.iterations),
        "evaluations": int(g.evaluations),
        **{f: value(getattr(g, f)) for f in gait_mod.GAIT_OUTPUTS},
        "floquet": [[float(x.real), float(x.imag)] for x in floquet] if ok else None,
        "floquet_max": value(g.floquet_max),
        "stable": bool(g.stable),
        "grad": {out: {name: value(v) for name, v in per.items()} for out, per in grads.items()},
    }


def _print_gait(rec: dict[str, Any], params) -> None:
    print(
        f"gait: {rec['status']} (K = {float(params.K):g} N/m, B = {float(params.B):g} kg, "
        f"slope = {float(params.slope):g} rad), residual {rec['residual']:.1e} after "
        f"{rec['evaluations']} evaluations ({rec['iterations']} with the Jacobian)"
    )
    if not rec["converged"]:
        return
    print(
        f"  speed {rec['speed']:.6f} m/s, step length {rec['step_length']:.6f} m, "
        f"step time {rec['step_time']:.6f} s (stance {rec['stance_time']:.6f} s, "
        f"flight {rec['flight_time']:.6f} s), max compression {rec['max_compression']:.5f} m"
    )
    mods = ", ".join(f"{abs(complex(*f)):.4f}" for f in rec["floquet"])
    stable = "stable" if rec["stable"] else "unstable"
    print(
        f"  Floquet multipliers |lambda|: {mods} -> floquet_max {rec['floquet_max']:.6f} ({stable})"
    )
    units = {"speed": "m/s", "step_length": "m", "step_time": "s", "floquet_max": "1"}
    for out, per in rec["grad"].items():
        print(
            f"  d{out}/dK = {per['K']:+.6e} {units[out]}/(N/m), "
            f"d{out}/dB = {per['B']:+.6e} {units[out]}/kg"
        )


def _run_gait(args: argparse.Namespace) -> int:
    from inerjax.gait import gait_gradients

    params = _params_from_args(args)
    # The gait engine's shared program (traced program on disk, compiled one in the
    # XLA cache: a rerun skips both; sweep and optimise read the same ones).
    g, grads = gait_gradients(params)
    rec = _gait_record(g, grads)
    if args.json:
        print(json.dumps(rec))
    else:
        _print_gait(rec, params)
    return 0


# -- sweep (Section V, Figs 7-15, and the stability boundary) ------------------------------------

#: Both K and B need at least this many values for the speed map over (K, B).
_MAP_MIN_VALUES = 4


def _add_sweep(subparsers) -> None:
    from inerjax.params import PAPER_VALUES

    parser = subparsers.add_parser(
        "sweep",
        help="Section V, Figs 7-15: gaits over a K x B grid, continuation, stability boundary",
        description=(
            "Find the periodic gaits of every design of the grid K x B (other Params "
            "fields fixed), batched with vmap in chunks of K lines and sharded over the "
            "local JAX devices. Along each K line the sweep follows the branch that starts "
            "at the B = 0 gait (reached by continuation in K from the anchor design "
            "K = --anchor-K, B = 0), predicting each gait from its neighbour with the "
            "implicit tangent dz*/dB; a fold or failure ends the branch and is reported. "
            "Where floquet_max crosses 1 the crossing is located to --resolution kg. "
            "Writes config.json, sweep.csv (one row a design), boundary.csv (per K: the "
            "stability boundary and the end of the branch, with the reason), and "
            "speed.png, step_length.png, step_time.png, floquet_max.png (one curve per K, "
            "solid where stable, dashed where unstable) and, when K and B both take at "
            f"least {_MAP_MIN_VALUES} values, speed_map.png. Progress goes to stderr. "
            "The state is saved after every B column: rerunning the same command resumes "
            "a killed sweep; different arguments into the same --out are refused. "
            "Exit status 0 when the sweep ran (failed designs are results), 2 for a bad "
            "argument, a folder holding another sweep or that cannot be used, or a job "
            "estimated over 24 h or the machine's memory (--force runs it); 1 if writing "
            "the folder failed (the result is printed all the same), 130 when interrupted."
        ),
    )
    parser.add_argument(
        "--K",
        nargs="+",
        required=True,
        metavar="K",
        help="spring constants [N/m]: values and/or START:STOP:N ranges (N values, inclusive)",
    )
    parser.add_argument(
        "--B",
        nargs="+",
        required=True,
        metavar="B",
        help="inertances [kg], increasing: START:STOP:N (N evenly spaced values from START "
        "to STOP inclusive, N >= 1) and/or values, e.g. 0:0.004:41",
    )
    _add_output_options(parser, "runs/sweep")
    _add_force_option(parser)
    _add_param_options(parser, exclude=("K", "B"))
    parser.add_argument(
        "--anchor-K",
        type=float,
        default=PAPER_VALUES["K"],
        metavar="K",
        help="K [N/m] of the B = 0 design whose gait (from the paper's initial state) starts "
        f"the branch (default: {PAPER_VALUES['K']:g}, the paper's)",
    )
    parser.add_argument(
        "--max-dK",
        type=float,
        default=10.0,
        metavar="DK",
        help="largest continuation step in K [N/m] (default: 10)",
    )
    parser.add_argument(
        "--max-dB",
        type=float,
        default=None,
        metavar="DB",
        help="largest continuation step in B [kg] (default: the grid spacing)",
    )
    parser.add_argument(
        "--resolution",
        type=float,
        default=1e-6,
        metavar="KG",
        help="precision of branch ends and stability boundaries [kg] (default: 1e-6)",
    )
    parser.add_argument(
        "--chunk",
        type=_positive_int,
        default=32,
        metavar="N",
        help="K lines solved together in one batch (default: 32; memory grows with it)",
    )
    parser.add_argument("--no-figures", action="store_true", help="write no PNG figures")
    parser.add_argument(
        "--distributed",
        action="store_true",
        help="call jax.distributed.initialize() first (one process per host; see README)",
    )
    parser.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                        help="with --distributed: the coordinator's address")  # fmt: skip
    parser.add_argument("--num-processes", type=_positive_int, default=None, metavar="N",
                        help="with --distributed: the number of processes")  # fmt: skip
    parser.add_argument("--process-id", type=int, default=None, metavar="I",
                        help="with --distributed: this process's index, 0 ... N-1")  # fmt: skip
    parser.set_defaults(handler=_run_sweep)


def _sweep_progress(info: dict[str, Any]) -> None:
    rate, eta = info["rate"], info["eta"]
    timing = (
        f", {rate:.3g} designs/s, about {eta:.0f} s left"
        if rate == rate
        else f", {info['elapsed']:.0f} s elapsed"
    )
    print(
        f"sweep: {info['done']}/{info['total']} designs ({info['message']}){timing}",
        file=sys.stderr,
        flush=True,
    )


_SWEEP_FIGURES = ("speed.png", "step_length.png", "step_time.png", "floquet_max.png")
_SWEEP_FILES = ("config.json", "sweep.csv", "boundary.csv", "state/", *_SWEEP_FIGURES,
                "speed_map.png")  # fmt: skip


def _sweep_figure_names(result) -> list[str]:
    names = list(_SWEEP_FIGURES)
    if len(result.K) >= _MAP_MIN_VALUES and len(result.B) >= _MAP_MIN_VALUES:
        names.append("speed_map.png")
    return names


def _sweep_figures(run: rundir.RunFolder, result) -> None:
    from inerjax import plots

    for quantity in ("speed", "step_length", "step_time"):
        run.write_with(
            f"{quantity}.png", lambda p, q=quantity: plots.plot_sweep_quantity(result, q, p)
        )
    run.write_with("floquet_max.png", lambda p: plots.plot_sweep_floquet(result, p))
    if "speed_map.png" in _sweep_figure_names(result):
        run.write_with("speed_map.png", lambda p: plots.plot_sweep_map(result, p))


def _sweep_summary(result) -> dict[str, Any]:
    import numpy as np

    on = result.status == "converged"
    return {
        "designs": int(result.status.size),
        "converged": int(on.sum()),
        "stable": int(np.asarray(result.values["stable"]).sum()),
        "anchor": result.anchor,
        "boundary": result.boundary,
        "stats": result.stats,
    }


def _print_sweep(result, summary: dict[str, Any]) -> None:
    print(
        f"sweep: {summary['converged']} of {summary['designs']} designs on the branch, "
        f"{summary['stable']} stable ({len(result.K)} K x {len(result.B)} B)"
    )
    if result.anchor:
        print(
            f"anchor gait (K = {result.spec.anchor_K:g}, B = 0): {result.anchor['status']}, "
            f"speed {result.anchor['speed']:.4f} m/s, floquet_max {result.anchor['floquet_max']:.4f}"
        )
    width = max([len("kind")] + [len(str(r.get("boundary_kind", ""))) for r in result.boundary])
    print(f"{'K [N/m]':>8}  {'stability boundary B [kg]':<26} {'kind':<{width}}  branch end")
    for row in result.boundary:
        b = row.get("B_boundary", "")
        b_text = f"{b:.7f} +- {row['B_boundary_error']:.1e}" if b != "" else "-"
        end = row.get("branch_end_B", "")
        end_text = (
            f"after B = {end:.7f}: {row['branch_end_reason']}"
            if end != ""
            else row.get("branch_end_reason", "")
        )
        print(f"{row['K']:>8g}  {b_text:<26} {row.get('boundary_kind', ''):<{width}}  {end_text}")


def _run_sweep(args: argparse.Namespace) -> int:
    import numpy as np

    from inerjax import budget, sweep
    from inerjax.params import PARAM_FIELDS

    if args.distributed:
        jax.distributed.initialize(
            coordinator_address=args.coordinator,
            num_processes=args.num_processes,
            process_id=args.process_id,
        )
    # The grid's size from the tokens, before building it: an absurd grid is refused
    # before its arrays exist; then the continuation's step rule on the built grid.
    sizes = (budget.grid_count(args.K), budget.grid_count(args.B))
    budget.check("sweep", budget.sweep_estimate(*sizes, chunk=args.chunk), args.force, quiet=True)
    K = sweep.parse_grid(args.K, "K")
    B = sweep.parse_grid(args.B, "B")
    params = tuple(
        (f, getattr(args, f))
        for f in PARAM_FIELDS
        if f not in ("K", "B") and getattr(args, f) is not None
    )
    spec = sweep.SweepSpec(
        K=tuple(K),
        B=tuple(B),
        params=params,
        anchor_K=args.anchor_K,
        max_dK=args.max_dK,
        max_dB=args.max_dB,
        resolution=args.resolution,
        chunk=args.chunk,
    )
    estimate = budget.sweep_estimate(
        spec.K, spec.B, spec.anchor_K, spec.max_dK, spec.step_B, spec.chunk
    )
    budget.check("sweep", estimate, args.force)
    out: Path | None = None if args.no_write else args.out
    writer = out is not None and jax.process_index() == 0
    folder = rundir.RunFolder(out, _SWEEP_FILES) if writer else None
    devices = jax.devices()
    config = _run_config(
        args,
        command="sweep",
        devices={
            "count": len(devices),
            "platform": devices[0].platform,
            "processes": jax.process_count(),
        },
        numpy_version=np.__version__,
        dtype="float64",
        sweep_csv_units=sweep.SWEEP_COLUMNS,
        boundary_csv_units=sweep.BOUNDARY_COLUMNS,
    )
    try:
        result = sweep.run_sweep(spec, out=out, progress=_sweep_progress, config=config)
    except KeyboardInterrupt:
        print(
            "inerjax: interrupted; the finished columns are saved: rerun the same command "
            "to resume",
            file=sys.stderr,
        )
        return 130
    summary = _sweep_summary(result)
    figures = [] if args.no_figures else _sweep_figure_names(result)

    def stage(run: rundir.RunFolder) -> None:
        # run_sweep wrote config.json (the spec), the state, sweep.csv and boundary.csv.
        config = json.loads((out / "config.json").read_text())
        config["result"] = {k: v for k, v in summary.items() if k != "boundary"}
        # One entry per invocation: a resumed sweep keeps the timings of the earlier runs.
        config.setdefault("runs", []).append(result.stats)
        run.json("config.json", config)
        if not args.no_figures:
            _sweep_figures(run, result)

    saved, error = _save_run(folder, stage, ["config.json", *figures])
    by_sweep = ["sweep.csv", "boundary.csv"]
    if error is not None:
        error = error.also_written([*by_sweep, "state/"])
    written = [] if folder is None or error else ["config.json", *by_sweep, *saved[1:]]
    if args.json:
        print(json.dumps(summary))
    else:
        _print_sweep(result, summary)
        if written:
            print(f"wrote {out}/: {' '.join(written)}")
    return _finish(error)


# -- optimise (design optimisation of K and B) ---------------------------------------------------

_OPTIMISE_FIGURES = ("paths.png", "progress.png")
_OPTIMISE_FILES = ("config.json", "result.json", "history.csv", "grid.csv", "branch_map.csv",
                   *_OPTIMISE_FIGURES)  # fmt: skip


def _add_optimise(subparsers) -> None:
    from inerjax.params import PAPER_VALUES

    parser = subparsers.add_parser(
        "optimise",
        help="maximise the periodic gait's speed over (K, B) under stability and compression limits",
        description=(
            "Maximise the speed of the periodic gait over the spring constant K and the "
            "inertance B, within --K-range x --B-range, subject to a stable gait with margin "
            "(floquet_max <= --margin) and the leg's maximum compression <= "
            "--max-compression. --starts designs (the start --K0/--B0 and a Halton set in "
            "the box) are optimised at once with vmap: bounds by projection, the stability "
            "and compression constraints by gradient projection with Gauss-Newton "
            "restoration, steps by optax (Rprop) on the projected gradient of the implicit "
            "gradients; every trial's gait is warm-started from the accepted iterate's "
            "fixed point predicted along the implicit tangent, and a trial without a stable "
            "gait on the branch is rejected and the step halved. Then a --grid x --grid "
            "grid over the box is solved as find_gait solves it (the comparison), the "
            "branch through the optimum is mapped on a --map x --map grid by continuation "
            "(the figure's speed map), and the optimum is re-solved from the paper's "
            "initial state. Writes config.json, result.json, history.csv (every evaluated "
            "design of every start, with z*), grid.csv, branch_map.csv, paths.png and "
            "progress.png; one progress line per iteration on stderr. Exit status 0 when it "
            "ran (read 'found' in result.json), 2 for a bad argument, a folder that cannot "
            "be used or a job estimated over 24 h or the machine's memory (--force runs "
            "it), 1 if writing the folder failed (the result is printed all the same)."
        ),
    )
    _add_output_options(parser, "runs/optimise")
    _add_force_option(parser)
    parser.add_argument("--K0", type=float, default=PAPER_VALUES["K"], metavar="K",
                        help="start: spring constant [N/m] (default: 1500)")  # fmt: skip
    parser.add_argument("--B0", type=float, default=PAPER_VALUES["B"], metavar="B",
                        help="start: inertance [kg] (default: 0)")  # fmt: skip
    parser.add_argument("--K-range", type=float, nargs=2, default=(1400.0, 1800.0),
                        metavar=("MIN", "MAX"), help="K bounds [N/m] (default: 1400 1800)")  # fmt: skip
    parser.add_argument("--B-range", type=float, nargs=2, default=(0.0, 0.006),
                        metavar=("MIN", "MAX"), help="B bounds [kg] (default: 0 0.006)")  # fmt: skip
    parser.add_argument("--margin", type=float, default=0.99,
                        help="stability margin: floquet_max <= MARGIN (default: 0.99)")  # fmt: skip
    parser.add_argument("--max-compression", type=float, default=0.2, metavar="M",
                        help="limit on the leg's maximum compression [m] (default: 0.2)")  # fmt: skip
    parser.add_argument("--starts", type=_positive_int, default=4, metavar="N",
                        help="starting designs optimised at once (default: 4)")  # fmt: skip
    parser.add_argument("--steps", type=_positive_int, default=40, metavar="M",
                        help="largest number of trial steps per start (default: 40)")  # fmt: skip
    parser.add_argument("--grid", type=int, default=7, metavar="N",
                        help="N x N comparison grid solved from the paper's initial state; "
                        "0 for none (default: 7)")  # fmt: skip
    parser.add_argument("--map", type=int, default=13, metavar="N",
                        help="N x N continuation map of the optimum's branch for paths.png; "
                        "0 for none (default: 13)")  # fmt: skip
    _add_param_options(parser, exclude=("K", "B"))
    parser.set_defaults(handler=_run_optimise, K=None, B=None)


def _optimise_progress(steps: int, t0: float):
    import time

    def progress(k, rows, best) -> None:
        accepted = sum(r.accepted for r in rows)
        reasons: dict[str, int] = {}
        for r in rows:
            if not r.accepted:
                reasons[r.reason] = reasons.get(r.reason, 0) + 1
        rejected = ", ".join(f"{n} {why}" for why, n in reasons.items()) or "none"
        head = "starts" if k == 0 else f"iteration {k}/{steps}"
        best_text = (
            f"best feasible {best.speed:.5f} m/s at K = {best.K:.3f} N/m, B = {best.B * 1e3:.4f} g "
            f"(start {best.start})"
            if best is not None
            else "no feasible design yet"
        )
        print(
            f"optimise: {head}: {best_text}; {len(rows)} evaluated, {accepted} accepted, "
            f"rejected: {rejected} [{time.perf_counter() - t0:.1f} s]",
            file=sys.stderr,
            flush=True,
        )

    return progress


def _records_table(rows: list[dict[str, Any]]):
    """A CSV table of records (the first one's keys as the header; floats by repr, so
    every digit is kept); no header and no rows for no records."""
    if not rows:
        return None, []
    header = list(rows[0])
    fmt = lambda v: repr(v) if isinstance(v, float) else v
    return header, ([fmt(row.get(k, "")) for k in header] for row in rows)


def _grid_records(grid) -> list[dict[str, Any]]:
    return [
        {
            "K": float(grid.K[i]),
            "B": float(grid.B[j]),
            "status": str(grid.reason[i, j]),
            "speed": float(grid.speed[i, j]),
            "floquet_max": float(grid.floquet_max[i, j]),
            "max_compression": float(grid.max_compression[i, j]),
            "feasible": bool(grid.feasible[i, j]),
        }
        for i in range(len(grid.K))
        for j in range(len(grid.B))
    ]


def _print_optimise(summary: dict[str, Any], written: list[str], out: Path) -> None:
    if not summary["found"]:
        print("optimise: no feasible design found (see history.csv for why each start failed)")
    else:
        b, c = summary["best"], summary["constraints"]
        print(
            f"optimise: best design K = {b['K']:.4f} N/m, B = {b['B']:.6g} kg "
            f"({b['B'] * 1e3:.4f} g): speed {b['speed']:.5f} m/s, step length "
            f"{b['step_length']:.4f} m, step time {b['step_time']:.4f} s"
        )
        print(
            f"  floquet_max {b['floquet_max']:.6f} (margin {c['stability']['limit']:g}), "
            f"max compression {b['max_compression']:.4f} m (limit "
            f"{c['compression']['limit']:g} m); active: {', '.join(c['active']) or 'none'}"
        )
        kkt = summary["kkt"]
        print(f"  relative projected gradient {kkt['relative_projected_gradient']:.1e}")
        re = summary.get("reevaluation")
        if re is not None:
            f = re["fresh"]
            speed = "n/a" if f["speed"] is None else f"{f['speed']:.5f} m/s"
            print(
                f"  re-solved from the paper's initial state: {f['status']}, speed {speed}, "
                f"same gait: {re['same_gait']}, feasible: {f['feasible']}"
            )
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
                f"best {bf['speed']:.5f} m/s at K = {bf['K']:g}, B = {bf['B'] * 1e3:.4g} g; "
                f"optimum is {g['optimum_minus_best_feasible_speed']:+.5f} m/s faster"
            )
    if written:
        print(f"wrote {out}/: {' '.join(written)}")


def _run_optimise(args: argparse.Namespace) -> int:
    import dataclasses
    import time

    from inerjax import budget, plots
    from inerjax import optimise as opt
    from inerjax.params import PARAM_FIELDS

    if args.grid < 0 or args.map < 0:
        raise ValueError("--grid and --map must be >= 0")
    if args.grid == 1 or args.map == 1:
        raise ValueError("--grid and --map need at least 2 points per axis (or 0 for none)")
    params = _params_from_args(args)
    problem = opt.DesignProblem(
        K_range=tuple(args.K_range),
        B_range=tuple(args.B_range),
        margin=args.margin,
        max_compression=args.max_compression,
        base=params,
    )
    # Refused before the starts are built; the estimate printed once they are valid.
    estimate = budget.optimise_estimate(args.starts, args.steps, args.grid, args.map)
    budget.check("optimise", estimate, args.force, quiet=True)
    starts = opt.default_starts(problem, args.starts, args.K0, args.B0)
    budget.check("optimise", estimate, args.force)
    folder = _run_folder(args, _OPTIMISE_FILES)
    settings = opt.OptimiserSettings(steps=args.steps)
    probe = opt.model_probe(problem)  # the engine's shared program, whatever --starts
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    result = opt.optimise(
        problem, starts, settings, probe=probe, callback=_optimise_progress(args.steps, t0)
    )
    timing["optimise"] = time.perf_counter() - t0
    best = result.best
    reevaluation = branch = grid = None
    if best is not None:
        t = time.perf_counter()
        reevaluation = opt.reevaluate(problem, probe, best.K, best.B, best.z)
        timing["reevaluation"] = time.perf_counter() - t
    if args.grid:
        t = time.perf_counter()
        print(f"optimise: solving the {args.grid}x{args.grid} comparison grid ...",
              file=sys.stderr, flush=True)  # fmt: skip
        grid = opt.grid_search(problem, probe, args.grid, args.grid)
        timing["grid"] = time.perf_counter() - t
    if args.map and best is not None:
        t = time.perf_counter()
        print(f"optimise: mapping the optimum's branch on {args.map}x{args.map} ...",
              file=sys.stderr, flush=True)  # fmt: skip
        branch = opt.branch_map(problem, probe, [best.K, best.B], best.z, args.map, args.map,
                                batch_size=args.starts, settings=settings)  # fmt: skip
        timing["branch_map"] = time.perf_counter() - t
    summary = opt.summarise(result, grid=grid, reevaluation=reevaluation, branch=branch)
    timing["total"] = time.perf_counter() - t0
    summary["timing_s"] = timing

    def stage(run: rundir.RunFolder) -> None:
        config = _run_config(
            args,
            command="optimise",
            params={f: float(getattr(params, f)) for f in PARAM_FIELDS},
            starts=[[float(a) for a in s] for s in starts],
            optimiser=settings._asdict(),
            newton=problem.newton._asdict(),
            settings=dataclasses.asdict(problem.settings),
            constraint_scales=dict(zip(opt.CONSTRAINTS, opt.CONSTRAINT_SCALES)),
        )
        run.json("config.json", config)
        run.json("result.json", summary)
        run.csv("history.csv", *_records_table(opt.history_records(result)))
        if grid is not None:
            run.csv("grid.csv", *_records_table(_grid_records(grid)))
        if branch is not None:
            run.csv("branch_map.csv", *_records_table(_grid_records(branch)))
        run.write_with(
            "paths.png",
            lambda p: plots.plot_optimisation_paths(result, p, branch=branch, grid=grid),
        )
        run.write_with("progress.png", lambda p: plots.plot_optimisation_progress(result, p))

    expected = ["config.json", "result.json", "history.csv"]
    expected += ["grid.csv"] if grid is not None else []
    expected += ["branch_map.csv"] if branch is not None else []
    expected += list(_OPTIMISE_FIGURES)
    written, error = _save_run(folder, stage, expected)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_optimise(summary, written if error is None else [], args.out)
    return _finish(error)


# -- entry point --------------------------------------------------------------------------------

_SUBCOMMANDS = (_add_translational, _add_simulate, _add_gait, _add_sweep, _add_optimise)


def build_parser() -> argparse.ArgumentParser:
    parser = _ArgumentParser(
        prog="inerjax",
        description="Differentiable simulation of a running robot with a spring-inerter leg.",
    )
    parser.add_argument("--version", action="version", version=f"inerjax {_version()}")
    subparsers = parser.add_subparsers(title="commands", dest="command", required=True)
    for add in _SUBCOMMANDS:
        add(subparsers)
    return parser


def _enable_compilation_cache() -> None:
    """Keep compiled programs on disk (``$INERJAX_CACHE_DIR``, default
    ``~/.cache/inerjax/jax``; set it empty to disable), so that a second run of a
    command skips most of JAX's compilation; an entry that fails to load is removed,
    so that this run's compilation writes it again (:mod:`inerjax.xla_cache`)."""
    import os

    from inerjax import xla_cache

    path = os.environ.get("INERJAX_CACHE_DIR", str(Path.home() / ".cache" / "inerjax" / "jax"))
    if path and not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    if jax.config.jax_compilation_cache_dir:
        xla_cache.install_repair()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); return the exit
    status (0 success, 2 bad argument or parameters, 1 other failure). float64 is turned
    on here, at the entry point."""
    jax.config.update("jax_enable_x64", True)
    _enable_compilation_cache()
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # --help, --version, or a usage error already reported
        if exit_.code is None:
            return 0
        return exit_.code if isinstance(exit_.code, int) else EXIT_USAGE
    return _guarded(args.handler, args)
