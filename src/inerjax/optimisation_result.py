"""The result of a design optimisation and its report: the history rows
(:class:`Iterate`, one per evaluated design of every start, as written to history.csv),
each start's outcome (:class:`StartResult`), the whole :class:`OptimisationResult`,
:func:`history_records` (history.csv: one column a variable, :func:`gradient_columns`,
their units :func:`history_units`), :func:`active_constraints` and :func:`summarise`
(result.json, the variables' units from ``params.UNITS`` in ``problem.units``).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from inerjax.active_set import StepPlan, plan_constraints
from inerjax.design import (
    CONSTRAINTS,
    OBJECTIVE_OUTPUTS,
    VARIABLES,
    DesignProblem,
    OptimiserSettings,
)
from inerjax.design_maps import GridResult
from inerjax.params import UNITS

#: The short names of OBJECTIVE_OUTPUTS in the gradient columns (``dspeed_dK``,
#: ``dfloquet_dB``, ``dcompression_dKP1``, ...).
GRADIENT_LABELS = ("speed", "floquet", "compression")


def _value(names: tuple[str, ...], values: tuple[float, ...], name: str) -> float:
    if name not in names:
        raise ValueError(f"{name} is not a variable of this design {names}")
    return values[names.index(name)]


class Iterate(NamedTuple):
    """One evaluated design of one start, as recorded in history.csv. ``theta`` holds
    the values of ``variables``; ``value(name)`` (and ``K``, ``B`` where they are
    variables) reads one, ``gradient(output, name)`` (and ``dspeed_dK`` ...) one SI
    derivative of an OBJECTIVE_OUTPUTS output."""

    start: int
    iteration: int  # 0: the start itself; k: the trial of iteration k
    accepted: bool
    reason: str
    variables: tuple[str, ...]
    theta: tuple[float, ...]  # the design [SI], one value a variable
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
    gradients: tuple[tuple[float, ...], ...]  # (3, d) d OBJECTIVE_OUTPUTS / d theta [SI]
    z: tuple[float, ...]

    def value(self, name: str) -> float:
        return _value(self.variables, self.theta, name)

    def gradient(self, output: str, name: str) -> float:
        """d output / d name [SI]; ``output`` one of OBJECTIVE_OUTPUTS or GRADIENT_LABELS."""
        labels = OBJECTIVE_OUTPUTS if output in OBJECTIVE_OUTPUTS else GRADIENT_LABELS
        return _value(self.variables, self.gradients[labels.index(output)], name)

    K = property(lambda self: self.value("K"))
    B = property(lambda self: self.value("B"))
    dspeed_dK = property(lambda self: self.gradient("speed", "K"))
    dspeed_dB = property(lambda self: self.gradient("speed", "B"))
    dfloquet_dK = property(lambda self: self.gradient("floquet", "K"))
    dfloquet_dB = property(lambda self: self.gradient("floquet", "B"))
    dcompression_dK = property(lambda self: self.gradient("compression", "K"))
    dcompression_dB = property(lambda self: self.gradient("compression", "B"))


class StartResult(NamedTuple):
    start: int
    variables: tuple[str, ...]
    theta0: tuple[float, ...]  # the start's design [SI]
    status: str  # "converged", "steps exhausted", "stalled", "no gait"
    evaluations: int
    accepted: int
    rejected: int
    best: Iterate | None  # best feasible accepted iterate of this start
    last: Iterate | None  # last accepted iterate

    def value(self, name: str) -> float:
        """The start's value of variable ``name``."""
        return _value(self.variables, self.theta0, name)

    K0 = property(lambda self: self.value("K"))
    B0 = property(lambda self: self.value("B"))


class OptimisationResult(NamedTuple):
    problem: DesignProblem
    settings: OptimiserSettings
    starts: np.ndarray
    history: list[Iterate]
    per_start: list[StartResult]
    best: Iterate | None  # best feasible accepted iterate over all starts
    best_start: int | None
    best_plan: StepPlan | None  # multipliers and KKT residual at the best iterate


def iterate_row(
    start, k, accepted, reason, theta, probe, i, g, plan, frac, err, ferr, variables=VARIABLES
) -> Iterate:
    """The history row of design ``i`` of ``probe`` (``theta``: the values of
    ``variables``), the trial of ``start`` at iteration ``k``."""
    v, j = probe.values[i], probe.jac[i]
    extra = lambda name, default: probe.extra[name][i] if name in probe.extra else default
    return Iterate(
        start=int(start),
        iteration=k,
        accepted=bool(accepted),
        reason=reason,
        variables=tuple(variables),
        theta=tuple(float(a) for a in theta),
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
        gradients=tuple(tuple(float(a) for a in row) for row in j),
        z=tuple(float(a) for a in probe.z[i]),
    )


# -- the report: history.csv and result.json -------------------------------------------


def active_constraints(
    problem: DesignProblem, best: Iterate, plan: StepPlan | None = None, tol: float = 1e-3
) -> list[str]:
    """Names of the constraints active at ``best``: ``stability`` / ``compression``
    where the normalised ``g`` is within ``tol`` of zero (0.01 x tol of floquet_max, of a
    metre) and, given ``plan``, its multiplier is positive; and the bounds it sits on
    (``"K max"``, ``"KP1 min"``, ...; ``"B fixed"`` for a variable with min == max)."""
    names = []
    g = (best.g_stability, best.g_compression)
    for i, name in enumerate(CONSTRAINTS):
        near = g[i] >= -tol
        if near and (plan is None or plan.multipliers[i] > 0):
            names.append(name)
    for j, var in enumerate(problem.variables):
        if not problem.free[j]:
            names.append(f"{var} fixed")
            continue
        value = best.value(var)
        if value <= problem.lower[j]:
            names.append(f"{var} min")
        elif value >= problem.upper[j]:
            names.append(f"{var} max")
    return names


def gradient_columns(variables=VARIABLES) -> list[str]:
    """The gradient columns of history.csv: ``d<output>_d<variable>``, by output."""
    return [f"d{label}_d{v}" for label in GRADIENT_LABELS for v in variables]


def history_records(result: OptimisationResult) -> list[dict[str, Any]]:
    """history.csv as records: one row per evaluated design of every start. Columns:
    start, iteration, accepted, reason, one a variable (its name, SI units as in
    :func:`history_units`), the gait and the optimiser's numbers, the gradient columns
    (:func:`gradient_columns`) and z0 ... z5. For the default variables (K, B) these
    are the columns of the (K, B) optimiser."""
    rows = []
    for it in result.history:
        rec = it._asdict()
        names, theta = rec.pop("variables"), rec.pop("theta")
        grads, z = rec.pop("gradients"), rec.pop("z")
        out = {k: rec.pop(k) for k in ("start", "iteration", "accepted", "reason")}
        out.update(zip(names, theta))
        out.update(rec)
        out.update(zip(gradient_columns(names), (g for row in grads for g in row)))
        out.update({f"z{i}": v for i, v in enumerate(z)})
        rows.append(out)
    return rows


def history_units(variables=VARIABLES) -> dict[str, str]:
    """The SI units of history.csv's variable and gradient columns (``params.UNITS``)."""
    out_units = dict(zip(GRADIENT_LABELS, ("m/s", "1", "m")))
    units = {v: UNITS[v] for v in variables}
    for label in GRADIENT_LABELS:
        units.update({f"d{label}_d{v}": f"({out_units[label]})/({UNITS[v]})" for v in variables})
    return units


def _best_summary(result: OptimisationResult) -> dict[str, Any]:
    best = result.best
    names = best.variables
    out = {"start": result.best_start, "iteration": best.iteration}
    out.update(zip(names, best.theta))
    out.update(
        {
            "speed": best.speed,
            "step_length": best.step_length,
            "step_time": best.step_time,
            "floquet_max": best.floquet_max,
            "max_compression": best.max_compression,
            "z": list(best.z),
            "gradients": {
                o: dict(zip(names, row)) for o, row in zip(OBJECTIVE_OUTPUTS, best.gradients)
            },
        }
    )
    return out


def _constraints_summary(result: OptimisationResult) -> dict[str, Any]:
    pb, best = result.problem, result.best
    return {
        "stability": {
            "floquet_max": best.floquet_max,
            "limit": pb.margin,
            "slack": pb.margin - best.floquet_max,
        },
        "compression": {
            "max_compression": best.max_compression,
            "limit": pb.max_compression,
            "slack": pb.max_compression - best.max_compression,
        },
        "active": active_constraints(pb, best, result.best_plan),
    }


def _kkt_summary(result: OptimisationResult) -> dict[str, Any]:
    best, plan = result.best, result.best_plan
    grad = plan.projected_gradient
    speed_grad = -np.array(best.gradients[0]) * result.problem.span
    scale = max(float(np.linalg.norm(speed_grad)), 1e-300)
    names = plan_constraints(result.problem.variables)
    return {
        "multipliers": {n: float(v) for n, v in zip(names, plan.multipliers)},
        "projected_gradient_box_units": [float(v) for v in grad],
        "relative_projected_gradient": float(np.linalg.norm(grad) / scale),
        "note": "grad(-speed) + sum of multipliers x constraint normals, box units "
        "(fractions of each range), constraints normalised by 0.01; zero at a KKT point",
    }


def start_key(name: str) -> str:
    """result.json's key of a start's value of variable ``name``: ``K0``, ``B0``, and
    ``KP1_0`` for a name that ends in a digit."""
    return f"{name}_0" if name[-1].isdigit() else f"{name}0"


def _start_summary(s: StartResult) -> dict[str, Any]:
    out: dict[str, Any] = {"start": s.start}
    out.update({start_key(v): x for v, x in zip(s.variables, s.theta0)})
    out.update(
        {
            "status": s.status,
            "evaluations": s.evaluations,
            "accepted": s.accepted,
            "rejected": s.rejected,
            "best_speed": s.best.speed if s.best else None,
        }
    )
    out.update({f"best_{v}": s.best.value(v) if s.best else None for v in s.variables})
    return out


def _iterations_summary(result: OptimisationResult) -> dict[str, Any]:
    return {
        "total_evaluations": len(result.history),
        "batched_calls": 1 + max((it.iteration for it in result.history), default=0),
        "per_start": [_start_summary(s) for s in result.per_start],
    }


def _map_summary(g: GridResult, best: Iterate | None) -> dict[str, Any]:
    bf = g.best_feasible()
    compared = bf is not None and best is not None
    best_feasible = None if bf is None else {g.axes[0]: bf[0], g.axes[1]: bf[1], "speed": bf[2]}
    return {
        "method": g.method,
        "shape": [len(g.first), len(g.second)],
        "feasible_points": int(np.sum(g.feasible)),
        "best_feasible": best_feasible,
        "optimum_minus_best_feasible_speed": best.speed - bf[2] if compared else None,
        "optimum_beats_grid": best.speed >= bf[2] if compared else None,
        "axes": list(g.axes),
        "fixed": dict(g.fixed),
    }


def _problem_summary(pb: DesignProblem) -> dict[str, Any]:
    out: dict[str, Any] = {f"{n}_range": list(pb.ranges[n]) for n in ("K", "B") if n in pb.ranges}
    out.update(
        {
            "margin": pb.margin,
            "max_compression": pb.max_compression,
            "variables": list(pb.variables),
            "ranges": {n: list(r) for n, r in pb.ranges.items()},
            "units": {n: UNITS[n] for n in pb.variables},
        }
    )
    return out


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
    best = result.best
    out: dict[str, Any] = {"problem": _problem_summary(result.problem), "found": best is not None}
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
