"""``inerjax gait``: the 1-periodic gait of one design, its stability and gradients."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

import numpy as np

from inerjax import gait, robot, runs
from inerjax.cli import common
from inerjax.results import Result
from inerjax.robot import PARAM_FIELDS, UNITS, Settings

#: What ``--out DIR`` writes: config.json and, where the gait exists, the figures.
_GAIT_FILES = ("config.json",)
_GAIT_FIGURES = ("trajectory.png", "animation.gif", "floquet.png")

#: The most periodic steps animation.gif shows: the GIF keeps at most 200 frames
#: (``plots.animate_steps``), so more steps would leave fewer than 4 frames a step,
#: while each step drawn costs about 17 ms and 0.13 MB.
MAX_ANIMATION_STEPS = 50


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "gait",
        **common.examples(
            "inerjax gait --K 1500 --B 0",
            "inerjax gait --K 1611.062 --B 0.006 --margin 0.99 --out runs/gait",
            "inerjax gait --K 1500 --B 0 --robustness --json",
        ),
        help="find the 1-periodic gait of one design, its stability and gradients",
        description=(
            "Solve P(z) = z for the Poincare map P (post-impact section) by Newton's method "
            "with exact Jacobians, starting from a rollout of the paper's initial state, "
            "and report the gait's speed, step length and times, its Floquet multipliers "
            "and the gradients of speed, step length, step time and floquet_max with "
            "respect to K [per N/m] and B [per kg] by implicit differentiation. "
            "With --out DIR it also writes a run folder: config.json (the record --json "
            "prints, the parameters and the provenance), trajectory.png (one step of the "
            "gait from its fixed point z*: leg angle, leg length, body angle, ground force "
            "and hip height, stance shaded), animation.gif (the stick figure over "
            "--animation-steps periodic steps) and floquet.png (the Floquet multipliers "
            "and the unit circle); without --out nothing is written. "
            "Exit status 0 when the solve ran (read 'status': a design without a gait is "
            "a result), 2 for a bad argument or a run folder that cannot be used, 1 if "
            "writing the run folder failed (the result is printed all the same)."
        ),
    )
    common.add_param_options(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="run folder for config.json, trajectory.png, animation.gif and floquet.png, "
        "created if missing (default: none; nothing is written)",
    )
    common.add_no_write_option(parser)
    common.add_force_option(parser)
    parser.add_argument(
        "--animation-steps",
        type=common.positive_int,
        default=3,
        metavar="N",
        help=f"periodic steps shown in animation.gif, at most {MAX_ANIMATION_STEPS} (default: 3)",
    )
    parser.add_argument(
        "--margin",
        type=float,
        default=None,
        help="draw the circle |lambda| = MARGIN in floquet.png, e.g. 0.99 (default: none)",
    )
    parser.add_argument(
        "--robustness",
        action="store_true",
        help="also report the gait sensitivity norm of a step down and of a push (per "
        "indicator, with its gradients in K and B) and the largest step down, step up and "
        "push the gait survives (batched rollouts of 200 steps; about 2 minutes the first "
        "time, compiling)",
    )
    parser.set_defaults(handler=run)


def gait_record(g, grads) -> dict[str, Any]:
    ok = int(g.status) == Result.CONVERGED
    value = lambda x: float(x) if ok else None
    floquet = np.asarray(g.floquet)
    return {
        "status": gait.status_name(g.status, g.step_status),
        "converged": ok,
        "z": [float(x) for x in np.asarray(g.z)] if ok else None,
        "residual": float(g.residual),
        "iterations": int(g.iterations),
        "evaluations": int(g.evaluations),
        **{f: value(getattr(g, f)) for f in gait.GAIT_OUTPUTS},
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


def _print_robustness(r: dict[str, Any]) -> None:
    per = {"step_down": "m", "push": "m/s"}
    for d, unit in per.items():
        n = r["gsn"][d]
        if n["norm"] is None:
            print(f"  gait sensitivity norm, {d}: {r['gsn']['status']}")
            continue
        grad = n["grad"]["norm"]
        print(
            f"  gait sensitivity norm, {d.replace('_', ' ')}: {n['norm']:.6g} (step length "
            f"{n['step_length']:.6g} m/{unit}, step time {n['step_time']:.6g} s/{unit}); "
            f"d/dK = {grad['K']:+.6e} per N/m, d/dB = {grad['B']:+.6e} per kg"
        )
    for kind, t in r["tolerance"].items():
        unit = "m/s" if kind == "push" else "m"
        if t["tolerance"] is None:
            print(f"  {kind.replace('_', ' ')} tolerance: {t['status']}")
            continue
        first = (
            f"first failure {t['first_failure']:g} {unit} ({t['failure_reason']})"
            if t["first_failure"] is not None
            else f"every size survived up to {t['searched_to']:g} {unit}"
        )
        print(
            f"  {kind.replace('_', ' ')} tolerance: {t['tolerance']:g} {unit} "
            f"(grid {t['grid']:g} {unit}); {first}"
        )


def _closure(traj, z, params) -> float:
    """max |z_end - z*|: the trajectory's end (touch-down, then the impact map, eqs
    14-16) against the fixed point it started from; the drawn step closes the gait."""
    q, qd = traj.q[-1], traj.qdot[-1]
    qd_plus, _ = robot.impact_map(q, qd, params)
    end = np.concatenate([np.asarray(q)[:3], np.asarray(qd_plus)[:3]])
    return float(np.max(np.abs(end - np.asarray(z))))


def _stage_figures(run: runs.RunFolder, args, g, traj, params) -> None:
    from inerjax.plots.run_figures import gait_figures  # matplotlib only when drawn

    design = f"K = {float(params.K):g} N/m, B = {float(params.B):g} kg"
    titles = (
        f"Periodic gait ({design}): one step, {float(g.speed):.4f} m/s",
        f"periodic gait, {design}, {args.animation_steps} steps",
        f"Floquet multipliers of the gait ({design})",
    )
    drawers = gait_figures(
        traj,
        params,
        g,
        _GAIT_FIGURES,
        titles,
        steps=args.animation_steps,
        margin=args.margin,
        label="the gait",
    )
    for name, draw in drawers.items():
        run.write_with(name, draw)


def _save_gait(folder, args, rec, g, params):
    """Write the run folder (figures where the gait exists); the names and the error."""
    traj = shown = None
    if rec["converged"]:
        from inerjax.robot import step_trajectory

        traj = step_trajectory(g.z, params)
        shown = {"samples_per_phase": 200, "closure": _closure(traj, g.z, params)}

    def stage(run: runs.RunFolder) -> None:
        config = common.run_config(
            args,
            command="gait",
            params={f: float(getattr(params, f)) for f in PARAM_FIELDS},
            param_units=dict(UNITS),
            settings=dataclasses.asdict(Settings()),
            newton=gait.NewtonOptions()._asdict(),
            trajectory=shown,
            result=rec,
        )
        run.json("config.json", config)
        if traj is not None:
            _stage_figures(run, args, g, traj, params)

    expected = (*_GAIT_FILES, *(_GAIT_FIGURES if traj is not None else ()))
    return common.save_run(folder, stage, expected)


def run(args: argparse.Namespace) -> int:
    if args.margin is not None and not 0 < args.margin <= 1:
        raise ValueError(f"--margin must be in (0, 1], got {args.margin:g}")
    if args.animation_steps > MAX_ANIMATION_STEPS:
        raise ValueError(
            f"--animation-steps must be <= {MAX_ANIMATION_STEPS}, got {args.animation_steps}: "
            "animation.gif keeps at most 200 frames"
        )
    params = common.params_from_args(args)
    writes = args.out is not None and not args.no_write
    estimate = runs.gait_estimate(args.robustness, writes, args.animation_steps)
    runs.check("gait", estimate, args.force)
    # Checked (created, writable) before computing: a bad folder is exit status 2.
    names = (*_GAIT_FILES, *_GAIT_FIGURES)
    folder = runs.RunFolder(args.out, names, kind="gait") if writes else None
    # The gait engine's shared program (traced program on disk, compiled one in the
    # XLA cache: a rerun skips both; sweep and optimise read the same ones).
    g, grads = gait.gait_gradients(params)
    rec = gait_record(g, grads)
    if args.robustness and rec["converged"]:
        rec["robustness"] = gait.report(params, np.asarray(g.z))
    # The result first, then the drawing: an interrupted or failed drawing loses nothing.
    if args.json:
        common.print_json(rec)
    else:
        _print_gait(rec, params)
        if "robustness" in rec:
            _print_robustness(rec["robustness"])
        sys.stdout.flush()
    written, error = _save_gait(folder, args, rec, g, params) if folder is not None else ([], None)
    if not args.json:
        if folder is not None and not rec["converged"]:
            print("no gait: trajectory.png, animation.gif and floquet.png not drawn")
        common.print_written(written if error is None else [], args.out if writes else None)
    return common.finish(error)
