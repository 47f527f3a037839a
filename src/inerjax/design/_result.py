"""The result of a design optimisation and its report: the history rows
(:class:`Iterate`, one per evaluated design of every start, as written to history.csv),
each start's outcome (:class:`StartResult`), the whole :class:`OptimisationResult`,
:func:`history_records` (history.csv: one column a variable, :func:`gradient_columns`,
their units :func:`history_units`), :func:`active_constraints` and :func:`summarise`
(result.json, the variables' units from ``params.UNITS`` in ``problem.units``).
"""

from __future__ import annotations

import collections
import math
from typing import Any, NamedTuple

import numpy as np

from inerjax import columns, gait
from inerjax.results import Result
from inerjax.robot import UNITS

from ._active_set import StepPlan, plan_constraints, plan_step
from ._maps import GridResult
from ._problem import (
    GSN_OUTPUT,
    GSN_SCALE,
    OBJECTIVE_OUTPUTS,
    VARIABLES,
    DesignProblem,
    OptimiserSettings,
    design_params,
)

#: |z_fresh - z*| below which a fresh solve from the paper's initial state found the
#: optimiser's gait (the re-evaluation of an optimum, a front design's re-solve).
SAME_GAIT_TOL = 1e-6

#: The short names of OBJECTIVE_OUTPUTS in the gradient columns (``dspeed_dK``,
#: ``dfloquet_dB``, ``dcompression_dKP1``, ...).
GRADIENT_LABELS = ("speed", "floquet", "compression")
#: The robustness columns of history.csv, written only where the problem has max_gsn
#: (with the gradient columns ``dgsn_d<variable>``).
ROBUSTNESS_COLUMNS = ("gsn_step_down", "g_robustness", "lam_robustness")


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
    # With max_gsn only (NaN otherwise; gradients then has a 4th row, d gsn / d theta):
    gsn_step_down: float = math.nan  # gait sensitivity norm of a step down [m/m]
    g_robustness: float = math.nan  # (gsn_step_down - this start's max_gsn) / 1 m/m
    lam_robustness: float = math.nan

    def value(self, name: str) -> float:
        return _value(self.variables, self.theta, name)

    def gradient(self, output: str, name: str) -> float:
        """d output / d name [SI]; ``output`` one of OBJECTIVE_OUTPUTS or GRADIENT_LABELS."""
        labels = OBJECTIVE_OUTPUTS if output in OBJECTIVE_OUTPUTS else GRADIENT_LABELS
        labels = (*labels, GSN_OUTPUT) if output == GSN_OUTPUT else labels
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
    status: Result  # CONVERGED, AT_EDGE, STEPS_EXHAUSTED, STALLED or NO_GAIT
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
    verification: dict[str, Any] | None = None  # the min_step_down check (verify_step_down)


def iterate_row(
    start, k, accepted, reason, theta, probe, i, g, plan, frac, err, ferr, variables=VARIABLES
) -> Iterate:
    """The history row of design ``i`` of ``probe`` (``theta``: the values of
    ``variables``), the trial of ``start`` at iteration ``k``."""
    v, j = probe.values[i], probe.jac[i]
    extra = lambda name, default: probe.extra[name][i] if name in probe.extra else default
    robust = len(g) > 2
    lam_r = float(plan.multipliers[2]) if (plan and robust) else math.nan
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
        gsn_step_down=float(v[3]) if robust else math.nan,
        g_robustness=float(g[2]) if robust else math.nan,
        lam_robustness=lam_r,
    )


# -- the report: history.csv and result.json -------------------------------------------


def active_constraints(
    problem: DesignProblem, best: Iterate, plan: StepPlan | None = None, tol: float = 1e-3
) -> list[str]:
    """Names of the constraints active at ``best``: ``stability`` / ``compression``
    where the normalised ``g`` is within ``tol`` of zero (0.01 x tol of floquet_max, of a
    metre) and, given ``plan``, its multiplier is positive; and the bounds it sits on
    (``"K max"``, ``"KP1 min"``, ...; ``"B fixed"`` for a variable with min == max).

    Args:
        problem: the design problem (its constraints, variables and bounds, SI units).
        best: the history row (:class:`Iterate`) of one of its designs.
        plan: the multipliers at ``best``; None: no multiplier test.
        tol: how near zero a normalised ``g`` is active (in the normalised units).

    Returns:
        The names, the constraints first, then the bounds in the variables' order.

    Raises:
        ValueError: where a variable of ``problem`` is not one of ``best``.
    """
    names = []
    g = (best.g_stability, best.g_compression, best.g_robustness)
    for i, name in enumerate(problem.constraint_names):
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


def gradient_columns(variables=VARIABLES, robust: bool = False) -> list[str]:
    """The gradient columns of history.csv: ``d<output>_d<variable>``, by output
    (``dgsn_d<variable>`` too where ``robust``: a problem with max_gsn)."""
    labels = (*GRADIENT_LABELS, "gsn") if robust else GRADIENT_LABELS
    return [f"d{label}_d{v}" for label in labels for v in variables]


def history_records(result: OptimisationResult) -> list[dict[str, Any]]:
    """history.csv as records: one row per evaluated design of every start. Columns:
    start, iteration, accepted, reason, one a variable (its name, SI units as in
    :func:`history_units`), the gait and the optimiser's numbers, the gradient columns
    (:func:`gradient_columns`) and z0 ... z5. For the default variables (K, B) these
    are the columns of the (K, B) optimiser.

    Args:
        result: the :class:`OptimisationResult`.

    Returns:
        One dict a row, column name to value (SI units; the robustness columns only
        where the problem has ``max_gsn``).
    """
    rows, robust = [], result.problem.max_gsn is not None
    for it in result.history:
        rec = it._asdict()
        names, theta = rec.pop("variables"), rec.pop("theta")
        grads, z = rec.pop("gradients"), rec.pop("z")
        kept = {k: rec.pop(k) for k in ROBUSTNESS_COLUMNS}
        out = {k: rec.pop(k) for k in ("start", "iteration", "accepted", "reason")}
        out.update(zip(names, theta))
        out.update(rec)
        out.update(kept if robust else {})
        out.update(zip(gradient_columns(names, robust), (g for row in grads for g in row)))
        out.update({f"z{i}": v for i, v in enumerate(z)})
        rows.append(out)
    return rows


def history_units(variables=VARIABLES, robust: bool = False) -> dict[str, str]:
    """The SI units of history.csv's variable and gradient columns (``params.UNITS``)."""
    out_units = dict(zip((*GRADIENT_LABELS, "gsn"), ("m/s", "1", "m", "m/m")))
    units = {v: UNITS[v] for v in variables}
    units.update({"gsn_step_down": "m/m"} if robust else {})
    for label in (*GRADIENT_LABELS, "gsn") if robust else GRADIENT_LABELS:
        units.update({f"d{label}_d{v}": columns.per(out_units[label], UNITS[v]) for v in variables})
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
                o: dict(zip(names, row)) for o, row in zip(result.problem.outputs, best.gradients)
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
        **(
            {}
            if pb.max_gsn is None
            else {
                "robustness": {
                    "gsn_step_down": best.gsn_step_down,
                    "limit": best.gsn_step_down - best.g_robustness * GSN_SCALE,
                    "slack": -best.g_robustness * GSN_SCALE,
                }
            }
        ),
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
            "status": s.status.message,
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
    out.update({"max_gsn": pb.max_gsn} if pb.max_gsn is not None else {})
    out.update({"min_step_down": pb.min_step_down} if pb.min_step_down is not None else {})
    return out


def summarise(
    result: OptimisationResult,
    grid: GridResult | None = None,
    reevaluation: dict[str, Any] | None = None,
    branch: GridResult | None = None,
) -> dict[str, Any]:
    """result.json: the best design, its gait and constraints, how each start fared,
    the fresh re-evaluation and the comparison with the grids.

    Args:
        result: the :class:`OptimisationResult`.
        grid: the grid search (:func:`grid_search`) to compare with, or None.
        reevaluation: from :func:`reevaluate`, included as it is, with
            ``fresh_minus_optimiser_speed`` [m/s] added to it (the dict itself).
        branch: the branch map (:func:`branch_map`) to compare with, or None.

    Returns:
        A JSON-able dict (SI units): ``problem``, ``found``, ``best``, ``constraints``
        and ``kkt`` (where found), ``iterations``, and ``step_down_check``,
        ``reevaluation``, ``grid``, ``branch_map`` where there are.
    """
    best = result.best
    out: dict[str, Any] = {"problem": _problem_summary(result.problem), "found": best is not None}
    if best is not None:
        out["best"] = _best_summary(result)
        out["constraints"] = _constraints_summary(result)
        out["kkt"] = _kkt_summary(result)
    out["iterations"] = _iterations_summary(result)
    if result.verification is not None:
        out["step_down_check"] = result.verification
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


# -- the min_step_down verification ----------------------------------------------------

#: The step-down grid of the verification: 2 mm (robustness.TOLERANCE_KINDS), shrunk so
#: that the grid ends at min_step_down.
STEP_DOWN_GRID = 2e-3


def step_down_passes(problem: DesignProblem, row: Iterate) -> dict[str, Any]:
    """The nonlinear step-down test of ``row`` at its fixed point: every step down on
    the grid up to ``problem.min_step_down`` survived (:func:`inerjax.gait.tolerance`)."""
    limit = problem.min_step_down
    spacing = limit / math.ceil(limit / STEP_DOWN_GRID - 1e-9)
    tol = gait.tolerance(
        design_params(problem, row.theta),
        np.asarray(row.z),
        "step_down",
        step=spacing,
        max_size=limit,
        settings=problem.settings,
    )
    ok = tol.tolerance is not None  # None where the status is not OK
    return {
        "start": row.start,
        "iteration": row.iteration,
        "speed": row.speed,
        "step_down_tolerance": tol.tolerance,
        "first_failure": tol.first_failure,
        "failure_reason": tol.failure_reason or (None if ok else tol.reason),
        "passed": bool(ok and tol.tolerance >= limit - 1e-12),
    }


def verify_step_down(result: OptimisationResult, max_checks: int = 60) -> OptimisationResult:
    """The result with ``best`` the fastest feasible accepted iterate that passes
    :func:`step_down_passes` (feasible iterates checked in decreasing speed, distinct
    designs only, at most ``max_checks``, until one passes; None if none does) and
    ``verification`` saying what was checked. A filter applied after the optimisation,
    not a constraint: the optimiser never sees the rollouts."""
    problem = result.problem
    rows, seen = sorted((r for r in result.history if r.feasible), key=lambda r: -r.speed), set()
    checks: list[dict[str, Any]] = []
    chosen = None
    for row in rows:
        if row.theta in seen or len(checks) >= max_checks:
            continue
        seen.add(row.theta)
        checks.append(step_down_passes(problem, row))
        if checks[-1]["passed"]:
            chosen = row
            break
    verification = {
        "min_step_down": problem.min_step_down,
        "method": "a filter, not a smooth constraint: feasible accepted iterates checked "
        "in decreasing speed by nonlinear step-down rollouts (inerjax.gait.tolerance, grid "
        f"spacing <= {STEP_DOWN_GRID} m up to min_step_down) until one passes",
        "optimiser_best_speed": None if result.best is None else result.best.speed,
        "feasible_iterates": len(rows),
        "checked": checks,
        "passed": chosen is not None,
    }
    plan = None if chosen is None else row_plan(problem, result.settings, chosen)
    start = None if chosen is None else chosen.start
    return result._replace(best=chosen, best_start=start, best_plan=plan, verification=verification)


def row_plan(problem: DesignProblem, settings: OptimiserSettings, row: Iterate) -> StepPlan:
    """The StepPlan at a history row (its values, SI gradients and constraints)."""
    g = [row.g_stability, row.g_compression]
    values = [row.speed, row.floquet_max, row.max_compression]
    if problem.max_gsn is not None:
        g.append(row.g_robustness)
        values.append(row.gsn_step_down)
    x = problem.to_box(np.asarray(row.theta))
    return plan_step(problem, settings, x, np.array(values), np.array(row.gradients), np.array(g))


def start_status(result: OptimisationResult) -> dict[str, int]:
    """How many starts of a run ended how ("converged", "steps exhausted", ...)."""
    return dict(collections.Counter(s.status.message for s in result.per_start))
