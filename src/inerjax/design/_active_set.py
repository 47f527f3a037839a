"""The constraint geometry at an accepted iterate: multipliers, the KKT residual, the
tangent projector and the restoration step (Rosen's gradient projection).

Everything is in box units (``x = (theta - lower) / span``, see
:class:`inerjax.design.DesignProblem`) for the minimisation of ``f = -speed``; the
constraint normals are those of the normalised ``g_i`` (stability, compression and, with
``max_gsn``, robustness: ``problem.constraint_names``) and of the two bounds of each of the ``d`` variables. Non-negative least squares of ``grad f`` on the normals of the candidate
constraints (those within ``active_band`` of their limit, and the bounds the iterate sits
on) gives the multipliers; their residual is the projected gradient. The constraints with
a positive multiplier are active: a step is kept in their tangent space, and a
Gauss-Newton restoration step brings them, and any violated constraint, to their limits
(just inside, ``feasibility_offset``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._problem import CONSTRAINT_SCALES, CONSTRAINTS, VARIABLES, DesignProblem, OptimiserSettings


def plan_constraints(variables=VARIABLES, constraints=CONSTRAINTS) -> tuple[str, ...]:
    """The constraints of a StepPlan's multipliers, in order: the smooth ones
    (stability, compression[, robustness]: ``problem.constraint_names``), then
    ``"<name> min"`` and ``"<name> max"`` of each variable."""
    return tuple(constraints) + tuple(f"{n} {end}" for n in variables for end in ("min", "max"))


#: The constraints of the default (K, B) problem's multipliers.
PLAN_CONSTRAINTS = plan_constraints(VARIABLES)


class StepPlan(NamedTuple):
    """The constraint geometry at an accepted iterate (box units, minimisation of
    ``f = -speed``; constraint normals of the normalised ``g_i`` and of the bounds).

    ``multipliers`` are those of :func:`plan_constraints` (stability, compression, then
    the lower and upper bound of each variable), non-negative, chosen by non-negative least squares so that ``projected_gradient =
    grad f + sum_c multipliers_c * normal_c`` is as small as possible: the KKT residual,
    zero at a constrained stationary point."""

    multipliers: np.ndarray  # (m + 2 d,), m = 2 smooth constraints (3 with max_gsn)
    projected_gradient: np.ndarray  # (d,)
    tangent: np.ndarray  # (d, d) projector onto the active constraints' tangent space
    restoration: np.ndarray  # (d,) Gauss-Newton step onto the active/violated constraints


def nonnegative_least_squares(A: np.ndarray, b: np.ndarray, slack=None) -> np.ndarray:
    """min |A^T lam + b| over lam >= 0 for a handful of columns (all subsets tried).
    Where several subsets reach the smallest residual (to 1e-9 relative: a degenerate
    vertex), the first found, or given ``slack`` (m,), the one whose columns are nearest
    their limits (least total slack): the binding constraints, not a slack one."""
    m = A.shape[0]
    cost = np.zeros(m) if slack is None else np.maximum(np.asarray(slack, float), 0.0)
    best, best_res, best_cost = np.zeros(m), float(np.linalg.norm(b)), 0.0
    for mask in range(1, 2**m):
        idx = [i for i in range(m) if mask >> i & 1]
        sub = A[idx]
        lam, *_ = np.linalg.lstsq(sub.T, -b, rcond=None)
        if np.any(lam < 0):
            continue
        res = float(np.linalg.norm(sub.T @ lam + b))
        tie = abs(res - best_res) <= 1e-9 * (1 + best_res) and cost[idx].sum() < best_cost
        if res < best_res - 1e-14 * (1 + best_res) or (tie and np.any(best)):
            best_res, best_cost = res, float(cost[idx].sum())
            best = np.zeros(m)
            best[idx] = lam
    return best


def constraint_normals(problem: DesignProblem, jac) -> tuple[np.ndarray, np.ndarray]:
    """``grad f`` (d,) and the normals (m + 2 d, d) of :func:`plan_constraints` in box
    units, from the SI derivatives ``jac`` (1 + m, d) of ``problem.outputs``."""
    jac_x = np.asarray(jac, float) * problem.span * problem.free  # d values / d x
    normals = [jac_x[1] / CONSTRAINT_SCALES[0], jac_x[2] / CONSTRAINT_SCALES[1]]
    normals += [jac_x[1 + k] / s for k, s in enumerate(problem.constraint_scales) if k >= 2]
    for row in np.eye(len(problem.variables)):
        normals += [-row, row]
    return -jac_x[0], np.array(normals)


def candidates(problem: DesignProblem, settings: OptimiserSettings, x, g) -> np.ndarray:
    """Which of :func:`plan_constraints` may be active at ``x``: the nonlinear
    constraints within ``settings.active_band`` of their limit and the bounds ``x`` sits
    on."""
    free = problem.free
    out = [gk > -settings.active_band for gk in g]
    for j in range(len(free)):
        out += [free[j] and x[j] <= 0.0, free[j] and x[j] >= 1.0]
    return np.array(out)


def multipliers(
    normals: np.ndarray, grad_f: np.ndarray, candidate: np.ndarray, slack=None
) -> np.ndarray:
    """Non-negative multipliers (m + 2 d,) of the candidate constraints (zero for the others)
    that make ``grad_f + normals^T lam`` smallest (ties broken by ``slack``, (m + 2 d,):
    see :func:`nonnegative_least_squares`)."""
    lam = np.zeros(len(normals))
    idx = np.flatnonzero(candidate)
    if idx.size:
        sub_slack = None if slack is None else np.asarray(slack)[idx]
        lam[idx] = nonnegative_least_squares(normals[idx], grad_f, sub_slack)
    return lam


def _fixed_rows(free: np.ndarray) -> list[np.ndarray]:
    eye = np.eye(len(free))
    return [eye[j] for j in range(len(free)) if not free[j]]


def tangent_projector(normals: np.ndarray, active: np.ndarray, free: np.ndarray) -> np.ndarray:
    """The projector (d, d) onto the tangent space of the active constraints and of the
    fixed variables."""
    d = len(free)
    eye = np.eye(d)
    rows = np.array(list(normals[active]) + _fixed_rows(free)).reshape(-1, d)
    return eye - np.linalg.pinv(rows) @ rows if rows.size else eye


def restoration_step(
    normals: np.ndarray, restore: np.ndarray, g: np.ndarray, free: np.ndarray, offset: float
) -> np.ndarray:
    """The least-norm step (d,) that brings the ``restore`` constraints to ``g =
    -offset`` (linearised; the bounds among them and the fixed variables stay put);
    ``g`` holds the ``m`` smooth constraints."""
    fixed, m = _fixed_rows(free), len(g)
    rows = list(normals[restore]) + fixed
    target = [-(g[i] + offset) for i in range(m) if restore[i]]
    target += [0.0] * (int(np.sum(restore[m:])) + len(fixed))
    if rows:
        s = np.linalg.pinv(np.array(rows)) @ np.array(target)
    else:
        s = np.zeros(len(free))
    return s * free


def plan_step(
    problem: DesignProblem, settings: OptimiserSettings, x, values, jac, g=None
) -> StepPlan:
    """Multipliers, KKT residual, tangent projector and restoration step at ``x``.

    ``values`` (3,) and ``jac`` (3, d) are OBJECTIVE_OUTPUTS and their SI derivatives
    (4 rows with ``max_gsn``); ``g`` the normalised constraints there (default
    ``problem.constraints(values)``; give them where ``max_gsn`` has one limit a start).
    Candidates for the active set are the nonlinear constraints within
    ``settings.active_band`` of their limit and the bounds ``x`` sits on; those with a
    positive multiplier are active. The restoration is the least-norm step that brings
    the active and the violated constraints to ``g = -feasibility_offset`` (linearised)
    while the active bounds hold; where those are more than the free variables and one
    is violated, only the violated smooth constraints (and the bounds) are restored.
    """
    free = problem.free
    grad_f, normals = constraint_normals(problem, jac)
    g = problem.constraints(values) if g is None else np.asarray(g, float)
    slack = np.concatenate([-g, np.zeros(len(normals) - len(g))])  # bounds: on them
    lam = multipliers(normals, grad_f, candidates(problem, settings, x, g), slack)
    residual = (grad_f + normals.T @ lam) * free
    active, violated = lam > 0, g > 0.0
    restore = active.copy()
    restore[: len(g)] |= violated
    if violated.any() and restore.sum() > free.sum():
        # Over-determined (e.g. a third smooth constraint in a 2-D box): a least-squares
        # compromise between conflicting equalities is no feasible step, so the violated
        # constraints and the bounds come first, the merely active smooth ones are dropped.
        restore[: len(g)] &= violated
    return StepPlan(
        lam,
        residual,
        tangent_projector(normals, active, free),
        restoration_step(normals, restore, g, free, settings.feasibility_offset),
    )


def at_bounds(problem: DesignProblem, theta) -> str:
    """The box bounds a design is on, as "B:upper K:lower" (the variables' order), or
    "none"."""
    on = [
        f"{n}:{'lower' if v <= lo else 'upper'}"
        for n, v, lo, hi, free in zip(
            problem.variables, theta, problem.lower, problem.upper, problem.free
        )
        if free and (v <= lo or v >= hi)
    ]
    return " ".join(on) or "none"
