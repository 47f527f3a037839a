"""Continuation of gait branches: the predictor, the one test of "the same branch",
folds and period doublings, and the root solve that locates a stability crossing.

Used by :mod:`inerjax.sweep` (natural-parameter continuation along K and B) and by
:mod:`inerjax.design` (every trial design, and the branch map), on host arrays from
:func:`inerjax.gait.solve`.

- **Predictor**: the implicit tangent, ``z_guess = z* + dz*/dtheta dtheta``.
- **Corrector**: Newton from that guess (the engine); :func:`walk` steps a batch of
  branches along paths in parameter space, halving rejected steps, and ends a branch
  where a step of the resolution fails.
- **The same branch** (:func:`same_branch`): the corrected gait converged, it lies
  within ``jump_tol`` of the prediction (``max |z* - z_guess|``), its ``floquet_max``
  within ``floquet_tol`` of the linear prediction (when one is given), and
  ``det(I - P_z)`` kept its sign: no Floquet multiplier crossed +1, so the step did not
  pass a fold onto the branch beyond it (the fold check).
- **Folds** (:func:`is_fold`): a branch that ends with a multiplier within
  ``FOLD_MULTIPLIER_TOL`` of +1; **crossings** of ``floquet_max = 1`` are named by the
  crossing multiplier (:func:`bifurcation_kind`: -1 period doubling, a complex pair
  Neimark-Sacker, +1) and located by :func:`locate_crossings`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from inerjax.results import Result

from . import _fixed_point as fixed_point

#: A branch end whose last gait has a Floquet multiplier this close to +1 is a fold.
FOLD_MULTIPLIER_TOL = 0.02

SAME_BRANCH = "same branch"


def predict(z: np.ndarray, dz: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """The predictor ``z + dz @ dtheta`` for a batch: z (n, 6), dz (n, 6, k), dtheta (n, k)."""
    return z + np.einsum("nij,nj->ni", dz, dtheta)


def fold_indicator(floquet: np.ndarray) -> np.ndarray:
    """``det(I - P_z) = prod(1 - lambda_i)`` (real) of each design: it changes sign
    where a multiplier crosses +1, at a fold.

    Args:
        floquet: the Floquet multipliers, complex, of shape ``(..., 6)``.

    Returns:
        The real fold indicator of each design, of shape ``(...)`` (NaN where the
        multipliers are).
    """
    return np.real(np.prod(1.0 - floquet, axis=-1))


def dominant(floquet: np.ndarray) -> np.ndarray:
    """The multiplier of largest modulus of each design (NaN where there is none).

    Args:
        floquet: the Floquet multipliers, complex, of shape ``(..., 6)``.

    Returns:
        The dominant multiplier (complex) of each design, of shape ``(...)``.
    """
    k = np.argmax(np.abs(np.nan_to_num(floquet)), axis=-1)
    return np.take_along_axis(floquet, k[..., None], axis=-1)[..., 0]


class BranchTest(NamedTuple):
    """What "the same branch" tolerates (see the module docstring)."""

    jump_tol: float = 0.05  # max |z* - z_guess| (rad, m, rad/s, m/s)
    floquet_tol: float = math.inf  # max |floquet_max - predicted floquet_max|


def same_branch(
    test: BranchTest,
    status: np.ndarray,
    z: np.ndarray,
    guess: np.ndarray,
    det: np.ndarray,
    det_before: np.ndarray,
    floquet_max: np.ndarray | None = None,
    floquet_predicted: np.ndarray | None = None,
) -> tuple[np.ndarray, list[str]]:
    """Which corrected gaits of a batch are on the branch they were predicted from, and
    why not.

    Args:
        test: the tolerances (:class:`BranchTest`).
        status: the solver's status of each gait (n,) (``Result.CONVERGED`` or not).
        z: the corrected fixed points (n, 6) [rad, m, rad/s, m/s].
        guess: the predicted ones (n, 6), the same units.
        det: the fold indicator of each corrected gait (n,) (:func:`fold_indicator`).
        det_before: the fold indicator of the gait predicted from (n,) (NaN: no check).
        floquet_max: the corrected gaits' largest multiplier modulus (n,), or ``None``.
        floquet_predicted: its linear prediction (n,), NaN where there is none; with
            ``floquet_max``, or ``None`` (no check).

    Returns:
        ``(ok, reasons)``: a bool (n,) and one reason a gait, ``SAME_BRANCH`` or
        readable text (``""`` where it did not converge: the caller names the
        solver's status).
    """
    n = status.shape[0]
    converged = status == Result.CONVERGED
    with np.errstate(invalid="ignore"):
        jump = np.max(np.abs(z - guess), axis=1)
        ferr = np.zeros(n)
        if floquet_max is not None and floquet_predicted is not None:
            ferr = np.where(
                np.isfinite(floquet_predicted), np.abs(floquet_max - floquet_predicted), 0
            )
        folded = np.isfinite(det_before) & (np.sign(det) != np.sign(det_before))
    jumped = ~(jump <= test.jump_tol) | ~(ferr <= test.floquet_tol)
    ok = converged & ~jumped & ~folded
    reasons = []
    for i in range(n):
        if not converged[i]:
            reasons.append("")  # the caller names the solver's status
        elif not jump[i] <= test.jump_tol:
            reasons.append(
                f"jump to another gait (Newton moved the guess by {jump[i]:.3g} > "
                f"{test.jump_tol:g})"
            )
        elif not ferr[i] <= test.floquet_tol:
            reasons.append(
                f"jump to another gait (floquet_max {ferr[i]:.3g} from its prediction > "
                f"{test.floquet_tol:g})"
            )
        elif folded[i]:
            reasons.append(
                "a Floquet multiplier crossed +1 (det(I - P_z) changed sign: past a fold)"
            )
        else:
            reasons.append(SAME_BRANCH)
    return ok, reasons


def _scatter(values, rows: np.ndarray, n: int) -> np.ndarray:
    """``values`` of the ``rows`` of a batch of ``n``; the other rows NaN (0, False, "")."""
    v = np.asarray(values)
    fill = {"f": np.nan, "c": np.nan, "b": False, "O": ""}.get(v.dtype.kind, 0)
    out = np.full((n, *v.shape[1:]), fill, dtype=v.dtype)
    out[rows] = v
    return out


#: ``solve(theta (m, k), guess (m, 6)) -> dict`` of host arrays with at least "status",
#: "step_status", "z", "dz" (m, 6, k) and "det" (the fold indicator).
PathSolve = Callable[[np.ndarray, np.ndarray], dict[str, np.ndarray]]


def walk(
    solve: PathSolve,
    theta: np.ndarray,
    target: np.ndarray,
    z: np.ndarray,
    dz: np.ndarray,
    det: np.ndarray,
    alive: np.ndarray,
    max_step: np.ndarray,
    resolution: np.ndarray,
    test: BranchTest,
    accept: Callable[[np.ndarray, np.ndarray, dict[str, np.ndarray]], None],
    end: Callable[[np.ndarray, np.ndarray, np.ndarray], None],
) -> None:
    """Natural-parameter continuation of a batch of branches along straight paths in
    parameter space, from ``theta`` (n, k), where each gait ``z`` (with its tangent ``dz``
    (n, 6, k) and fold indicator ``det``) is known, to ``target`` (n, k).

    Each step is at most ``max_step`` (k,) in every parameter: predicted along the
    tangent (:func:`predict`), corrected by ``solve`` (only the branches still on their
    way are solved) and accepted by :func:`same_branch`. An accepted step doubles the
    next (up to the first step's length); a rejected one is halved and retried from the
    last gait. A branch whose rejected step is no longer than ``resolution`` in every
    parameter ends there.

    Args:
        solve: the corrector, a :data:`PathSolve` (``theta (m, k)``, guesses ``(m, 6)``).
        theta: where each branch starts (n, k), in the parameters' units (the sweep's
            ``(K, B)``: N/m, kg).
        target: where each branch goes (n, k), the same units.
        z: the gait at ``theta`` (n, 6) [rad, m, rad/s, m/s].
        dz: its tangent ``dz*/dtheta`` (n, 6, k).
        det: its fold indicator (n,) (:func:`fold_indicator`).
        alive: which branches walk (n,) bool.
        max_step: the longest step (k,) in each parameter, its units.
        resolution: the shortest rejected step (k,) that does not end a branch.
        test: the tolerances of :func:`same_branch`.
        accept: called as ``accept(ok (n,), theta_trial, sol)`` after every batch of
            trials (``sol`` scattered to the n branches).
        end: called as ``end(mask, reasons, theta_trial)`` when branches end, with the
            reason.

    Returns:
        None: the results go to ``accept`` and ``end``.
    """
    theta, z, dz, det = (np.array(a, dtype=float) for a in (theta, z, dz, det))
    start, delta = theta.copy(), np.asarray(target, float) - theta
    n = theta.shape[0]
    need = np.max(np.abs(delta) / np.asarray(max_step, float), axis=1)
    active = np.asarray(alive, bool) & (need > 0)
    ds_max = 1.0 / np.maximum(np.ceil(need - 1e-9), 1.0)
    ds = ds_max.copy()
    s = np.zeros(n)
    while active.any():
        s_try = np.minimum(1.0, s + ds)
        trial = np.where((s_try >= 1.0)[:, None], target, start + s_try[:, None] * delta)
        trial = np.where(active[:, None], trial, theta)
        guess = predict(z, dz, trial - theta)
        live = np.flatnonzero(active)
        sub = solve(trial[live], guess[live])
        sol = {k: _scatter(v, live, n) for k, v in sub.items()}
        on_branch, why_live = same_branch(
            test, sub["status"], sub["z"], guess[live], sub["det"], det[live]
        )
        ok = _scatter(on_branch, live, n)
        why = _scatter(np.array(why_live, dtype=object), live, n)
        accept(ok, trial, sol)
        theta = np.where(ok[:, None], trial, theta)
        z = np.where(ok[:, None], sol["z"], z)
        dz = np.where(ok[:, None, None], sol["dz"], dz)
        det = np.where(ok, sol["det"], det)
        s = np.where(ok, s_try, s)
        ds = np.where(ok, np.minimum(2.0 * ds, ds_max), ds)
        active &= ~(ok & (s >= 1.0))
        rejected = active & ~ok
        # The branch ends where a step no longer than the resolution fails.
        tried = s_try - s
        tiny = rejected & np.all(tried[:, None] * np.abs(delta) <= resolution, axis=1)
        ds = np.where(rejected, 0.5 * tried, ds)
        if tiny.any():
            reasons = np.array(
                [
                    why[i] or fixed_point.status_name(sol["status"][i], sol["step_status"][i])
                    for i in range(n)
                ],
                dtype="<U400",
            )
            end(tiny, reasons, trial)
            active &= ~tiny


def is_fold(floquet: np.ndarray) -> tuple[bool, complex]:
    """Whether a branch's last gait (its multipliers) sits at a fold.

    Args:
        floquet: the gait's Floquet multipliers (6,), complex.

    Returns:
        ``(fold, near1)``: whether the multiplier nearest +1 is within
        ``FOLD_MULTIPLIER_TOL`` of it, and that multiplier.
    """
    near1 = complex(floquet[np.argmin(np.abs(floquet - 1.0))])
    return abs(near1 - 1.0) < FOLD_MULTIPLIER_TOL, near1


def bifurcation_kind(lam: complex) -> str:
    """The kind of stability change where the dominant multiplier ``lam`` crosses the
    unit circle.

    Args:
        lam: the dominant multiplier at the crossing, complex.

    Returns:
        ``"Neimark-Sacker (complex pair)"``, ``"period doubling (multiplier -1)"``,
        ``"multiplier +1"``, or ``"unknown"`` where ``lam`` is not finite.
    """
    if not np.isfinite(lam):
        return "unknown"
    if abs(lam.imag) > 1e-6 * max(1.0, abs(lam)):
        return "Neimark-Sacker (complex pair)"
    return "period doubling (multiplier -1)" if lam.real < 0 else "multiplier +1"


class Crossings(NamedTuple):
    """Located crossings of ``floquet_max = 1`` (one a bracket)."""

    root: np.ndarray  # (m,) the parameter at the crossing
    error: np.ndarray  # (m,) its error bound
    dominant: np.ndarray  # (m,) the dominant multiplier there
    speed: np.ndarray  # (m,)
    z: np.ndarray  # (m, 6) the gait there


#: ``solve(t (m,), guess (m, 6)) -> dict`` with "status", "floquet_max",
#: "dfloquet_dt" (m,), "z" (m, 6), "dz_dt" (m, 6), "dominant", "speed".
CrossingSolve = Callable[[np.ndarray, np.ndarray], dict[str, np.ndarray]]


def locate_crossings(
    solve: CrossingSolve,
    ends: np.ndarray,
    f: np.ndarray,
    df: np.ndarray,
    z: np.ndarray,
    dz: np.ndarray,
    resolution: float,
    max_iterations: int = 100,
) -> Crossings:
    """Locate the root of ``f(t) = floquet_max - 1`` inside each bracket ``ends`` (m, 2)
    to ``resolution``: Newton's method with the implicit derivative ``df``, from the
    bracket end with the smaller ``|f|``, safeguarded by bisection (when the Newton point
    leaves the bracket, when ``|f|`` did not halve, or after a failed solve). All
    brackets go in one batch per iteration; each trial gait is warm-started from the
    nearer bracket end with its tangent.

    Args:
        solve: the gait solve, a :data:`CrossingSolve` (``t (m,)``, guesses ``(m, 6)``).
        ends: the brackets (m, 2), in the units of t (the sweep's B: kg).
        f: ``floquet_max - 1`` at the ends (m, 2).
        df: its derivative in t at the ends (m, 2), per unit of t.
        z: the gaits at the ends (m, 2, 6) [rad, m, rad/s, m/s].
        dz: their tangents in t (m, 2, 6).
        resolution: the root's tolerance, in the units of t.
        max_iterations: the most iterations.

    Returns:
        The :class:`Crossings`, one a bracket: the root, its error bound (units of t),
        the dominant multiplier, the speed [m/s] and the gait ``z`` there; all NaN
        where a bracket was not done within ``max_iterations``, the last three where
        its last trial failed.
    """
    ends, f, df, z, dz = (np.array(a, float) for a in (ends, f, df, z, dz))
    m = ends.shape[0]
    rows = np.arange(m)
    done = np.zeros(m, bool)
    bisect = np.zeros(m, bool)
    failures = np.zeros(m, int)
    root, err = np.full(m, np.nan), np.full(m, np.nan)
    dom, speed = np.full(m, np.nan, complex), np.full(m, np.nan)
    z_root = np.full((m, 6), np.nan)
    safe = lambda d: np.where(d != 0, d, np.nan)
    for _ in range(max_iterations):
        e = np.argmin(np.abs(f), axis=1)
        best = np.abs(f[rows, e])
        newton = ends[rows, e] - f[rows, e] / safe(df[rows, e])
        lo, hi = ends[:, 0], ends[:, 1]
        inside = np.isfinite(newton) & (np.minimum(lo, hi) < newton) & (newton < np.maximum(lo, hi))
        x = np.where(inside & ~bisect, newton, 0.5 * (lo + hi))
        near = (np.abs(x - hi) < np.abs(x - lo)).astype(int)
        guess = z[rows, near] + dz[rows, near] * (x - ends[rows, near])[:, None]
        sol = solve(x, guess)
        fx = sol["floquet_max"] - 1.0
        dfx = sol["dfloquet_dt"]
        good = ~done & (sol["status"] == Result.CONVERGED) & np.isfinite(fx)
        # The trial replaces the bracket end on its own side.
        side = np.where(np.sign(fx) == np.sign(f[:, 0]), 0, 1)
        for s in (0, 1):
            mask = good & (side == s)
            ends[:, s] = np.where(mask, x, ends[:, s])
            f[:, s] = np.where(mask, fx, f[:, s])
            df[:, s] = np.where(mask, dfx, df[:, s])
            z[:, s] = np.where(mask[:, None], sol["z"], z[:, s])
            dz[:, s] = np.where(mask[:, None], sol["dz_dt"], dz[:, s])
        bisect = ~good | (np.abs(fx) > 0.5 * best)
        failures += ~done & ~good
        step = np.abs(fx / safe(dfx))
        newton_done = good & (step <= 0.1 * resolution)
        width = np.abs(ends[:, 1] - ends[:, 0])
        bracket_done = ~done & ~newton_done & ((width <= resolution) | (failures >= 3))
        root = np.where(newton_done, x - fx / safe(dfx), root)
        err = np.where(newton_done, step, err)
        root = np.where(bracket_done, 0.5 * (ends[:, 0] + ends[:, 1]), root)
        err = np.where(bracket_done, 0.5 * width, err)
        # The gait of the last trial (within the resolution of the root) describes it.
        described = newton_done | (bracket_done & good)
        dom = np.where(described, sol["dominant"], dom)
        speed = np.where(described, sol["speed"], speed)
        z_root = np.where(described[:, None], sol["z"], z_root)
        done |= newton_done | bracket_done
        if done.all():
            break
    return Crossings(root, err, dom, speed, z_root)
