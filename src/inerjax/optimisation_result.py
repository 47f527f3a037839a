"""The result of a design optimisation and its report: the history rows
(:class:`Iterate`, one per evaluated design of every start, as written to history.csv),
each start's outcome (:class:`StartResult`), the whole :class:`OptimisationResult`,
:func:`history_records` (history.csv), :func:`active_constraints` and :func:`summarise`
(result.json).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from inerjax.active_set import PLAN_CONSTRAINTS, StepPlan
from inerjax.design import CONSTRAINTS, VARIABLES, DesignProblem, OptimiserSettings
from inerjax.design_maps import GridResult


class Iterate(NamedTuple):
    """One evaluated design of one start, as recorded in history.csv."""

    start: int
    iteration: int  # 0: the start itself; k: the trial of iteration k
    accepted: bool
    reason: str
    K: float
    B: float
    speed: float
    floquet_max: float
    max_compression: float
    g_stability: float  # normalised constraints (<= 0 holds)
    g_compression: float
    feasible: bool  # accepted and both constraints hold
    kkt_residual: float  # |projected gradient| in box units (accepted iterates)
    lam_stability: float  # multipliers (NNLS) at this iterate
    lam_compression: float
    fraction: float  # step fraction (halvings) of this trial
    branch_error: float  # max |z* - predicted z*|
    floquet_error: float  # |floquet_max - linear prediction|
    step_length: float
    step_time: float
    newton_iterations: int
    dspeed_dK: float
    dspeed_dB: float
    dfloquet_dK: float
    dfloquet_dB: float
    dcompression_dK: float
    dcompression_dB: float
    z: tuple[float, ...]


class StartResult(NamedTuple):
    start: int
    K0: float
    B0: float
    status: str  # "converged", "steps exhausted", "stalled", "no gait"
    evaluations: int
    accepted: int
    rejected: int
    best: Iterate | None  # best feasible accepted iterate of this start
    last: Iterate | None  # last accepted iterate


class OptimisationResult(NamedTuple):
    problem: DesignProblem
    settings: OptimiserSettings
    starts: np.ndarray
    history: list[Iterate]
    per_start: list[StartResult]
    best: Iterate | None  # best feasible accepted iterate over all starts
    best_start: int | None
    best_plan: StepPlan | None  # multipliers and KKT residual at the best iterate


def iterate_row(start, k, accepted, reason, theta, probe, i, g, plan, frac, err, ferr) -> Iterate:
    """The history row of design ``i`` of ``probe``, the trial of ``start`` at
    iteration ``k``."""
    v, j = probe.values[i], probe.jac[i]
    extra = lambda name, default: probe.extra[name][i] if name in probe.extra else default  # noqa: E731
    return Iterate(
        start=int(start),
        iteration=k,
        accepted=bool(accepted),
        reason=reason,
        K=float(theta[0]),
        B=float(theta[1]),
        speed=float(v[0]),
        floquet_max=float(v[1]),
        max_compression=float(v[2]),
        g_stability=float(g[0]),
        g_compression=float(g[1]),
        feasible=bool(accepted and np.all(g <= 0.0)),
        kkt_residual=float(np.linalg.norm(plan.projected_gradient)) if plan else math.nan,
        lam_stability=float(plan.multipliers[0]) if plan else math.nan,
        lam_compression=float(plan.multipliers[1]) if plan else math.nan,
        fraction=float(frac),
        branch_error=float(err),
        floquet_error=float(ferr),
        step_length=float(extra("step_length", math.nan)),
        step_time=float(extra("step_time", math.nan)),
        newton_iterations=int(extra("newton_iterations", 0)),
        dspeed_dK=float(j[0, 0]),
        dspeed_dB=float(j[0, 1]),
        dfloquet_dK=float(j[1, 0]),
        dfloquet_dB=float(j[1, 1]),
        dcompression_dK=float(j[2, 0]),
        dcompression_dB=float(j[2, 1]),
        z=tuple(float(a) for a in probe.z[i]),
    )


# -- the report: history.csv and result.json -------------------------------------------


def active_constraints(
    problem: DesignProblem, best: Iterate, plan: StepPlan | None = None, tol: float = 1e-3
) -> list[str]:
    """Names of the constraints active at ``best``: ``stability`` / ``compression``
    where the normalised ``g`` is within ``tol`` of zero (0.01 x tol of floquet_max, of a
    metre) and, given ``plan``, its multiplier is positive; and the bounds it sits on."""
    names = []
    g = (best.g_stability, best.g_compression)
    for i, name in enumerate(CONSTRAINTS):
        near = g[i] >= -tol
        if near and (plan is None or plan.multipliers[i] > 0):
            names.append(name)
    for j, var in enumerate(VARIABLES):
        if not problem.free[j]:
            names.append(f"{var} fixed")
            continue
        value = (best.K, best.B)[j]
        if value <= problem.lower[j]:
            names.append(f"{var} min")
        elif value >= problem.upper[j]:
            names.append(f"{var} max")
    return names


def history_records(result: OptimisationResult) -> list[dict[str, Any]]:
    """history.csv as records: one row per evaluated design of every start."""
    rows = []
    for it in result.history:
        rec = it._asdict()
        z = rec.pop("z")
        rec.update({f"z{i}": v for i, v in enumerate(z)})
        rows.append(rec)
    return rows


def _best_summary(result: OptimisationResult) -> dict[str, Any]:
    best = result.best
    return {
        "start": result.best_start,
        "iteration": best.iteration,
        "K": best.K,
        "B": best.B,
        "speed": best.speed,
        "step_length": best.step_length,
        "step_time": best.step_time,
        "floquet_max": best.floquet_max,
        "max_compression": best.max_compression,
        "z": list(best.z),
        "gradients": {
            "speed": {"K": best.dspeed_dK, "B": best.dspeed_dB},
            "floquet_max": {"K": best.dfloquet_dK, "B": best.dfloquet_dB},
            "max_compression": {"K": best.dcompression_dK, "B": best.dcompression_dB},
        },
    }


def _constraints_summary(result: OptimisationResult) -> dict[str, Any]:
    pb, best = result.problem, result.best
    return {
        "stability": {"floquet_max": best.floquet_max, "limit": pb.margin,
                      "slack": pb.margin - best.floquet_max},
        "compression": {"max_compression": best.max_compression, "limit": pb.max_compression,
                        "slack": pb.max_compression - best.max_compression},
        "active": active_constraints(pb, best, result.best_plan),
    }  # fmt: skip


def _kkt_summary(result: OptimisationResult) -> dict[str, Any]:
    best, plan = result.best, result.best_plan
    grad = plan.projected_gradient
    speed_grad = -np.array([best.dspeed_dK, best.dspeed_dB]) * result.problem.span
    scale = max(float(np.linalg.norm(speed_grad)), 1e-300)
    return {
        "multipliers": {n: float(v) for n, v in zip(PLAN_CONSTRAINTS, plan.multipliers)},
        "projected_gradient_box_units": [float(v) for v in grad],
        "relative_projected_gradient": float(np.linalg.norm(grad) / scale),
        "note": "grad(-speed) + sum of multipliers x constraint normals, box units "
        "(fractions of each range), constraints normalised by 0.01; zero at a KKT point",
    }


def _iterations_summary(result: OptimisationResult) -> dict[str, Any]:
    return {
        "total_evaluations": len(result.history),
        "batched_calls": 1 + max((it.iteration for it in result.history), default=0),
        "per_start": [
            {
                "start": s.start,
                "K0": s.K0,
                "B0": s.B0,
                "status": s.status,
                "evaluations": s.evaluations,
                "accepted": s.accepted,
                "rejected": s.rejected,
                "best_speed": s.best.speed if s.best else None,
                "best_K": s.best.K if s.best else None,
                "best_B": s.best.B if s.best else None,
            }
            for s in result.per_start
        ],
    }


def _map_summary(g: GridResult, best: Iterate | None) -> dict[str, Any]:
    bf = g.best_feasible()
    compared = bf is not None and best is not None
    return {
        "method": g.method,
        "shape": [len(g.K), len(g.B)],
        "feasible_points": int(np.sum(g.feasible)),
        "best_feasible": None if bf is None else {"K": bf[0], "B": bf[1], "speed": bf[2]},
        "optimum_minus_best_feasible_speed": best.speed - bf[2] if compared else None,
        "optimum_beats_grid": best.speed >= bf[2] if compared else None,
    }


def summarise(
    result: OptimisationResult,
    grid: GridResult | None = None,
    reevaluation: dict[str, Any] | None = None,
    branch: GridResult | None = None,
) -> dict[str, Any]:
    """result.json: the best design, its gait and constraints, how each start fared,
    the fresh re-evaluation and the comparison with the grids. ``reevaluation`` (from
    :func:`reevaluate`) is included as it is, with ``fresh_minus_optimiser_speed``
    added to it."""
    pb, best = result.problem, result.best
    out: dict[str, Any] = {
        "problem": {
            "K_range": list(pb.K_range),
            "B_range": list(pb.B_range),
            "margin": pb.margin,
            "max_compression": pb.max_compression,
        },
        "found": best is not None,
    }
    if best is not None:
        out["best"] = _best_summary(result)
        out["constraints"] = _constraints_summary(result)
        out["kkt"] = _kkt_summary(result)
    out["iterations"] = _iterations_summary(result)
    if reevaluation is not None:
        out["reevaluation"] = reevaluation
        if best is not None and reevaluation["fresh"]["speed"] is not None:
            out["reevaluation"]["fresh_minus_optimiser_speed"] = (
                reevaluation["fresh"]["speed"] - best.speed
            )
    for key, g in (("grid", grid), ("branch_map", branch)):
        if g is not None:
            out[key] = _map_summary(g, best)
    return out
