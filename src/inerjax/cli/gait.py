"""``inerjax gait``: the 1-periodic gait of one design, its stability and gradients."""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from inerjax import gait as gait_mod
from inerjax.cli import common


def add_parser(subparsers) -> None:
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
    common.add_param_options(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(handler=run)


def gait_record(g, grads) -> dict[str, Any]:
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


def run(args: argparse.Namespace) -> int:
    params = common.params_from_args(args)
    # The gait engine's shared program (traced program on disk, compiled one in the
    # XLA cache: a rerun skips both; sweep and optimise read the same ones).
    g, grads = gait_mod.gait_gradients(params)
    rec = gait_record(g, grads)
    if args.json:
        print(json.dumps(rec))
    else:
        _print_gait(rec, params)
    return 0


# -- sweep (Section V, Figs 7-15, and the stability boundary) ------------------------------------
