"""Constrained design optimisation of the leg's spring ``K`` and inerter ``B``.

Maximise the speed of the periodic gait over ``(K, B)`` subject to

- ``K`` and ``B`` within their ranges (a box),
- the gait exists and is stable with a margin, ``floquet_max <= margin``,
- the leg's maximum compression within its limit, ``max_compression <= limit``.

The gait solves are one compiled, vmapped program (:func:`evaluate_designs`: the gait,
the implicit gradients of speed, floquet_max and max_compression, and the implicit
tangent ``dz*/d(K, B)`` of the fixed point), shared by every iterate of every start;
the optimiser's logic runs on the host, one batched call per iteration:

- **Scaling.** The optimiser works in box coordinates ``x = (theta - lower) / span``
  in ``[0, 1]^2``, so one step size means the same fraction of each range (``K`` in
  hundreds of N/m and ``B`` in grams with the default ranges).
- **Bounds** hold exactly: every trial is projected onto the box, so an optimum on a
  bound is reached, not approached.
- **Stability and compression** are inequality constraints ``g_i(x) <= 0``, normalised
  (``g_1 = (floquet_max - margin) / 0.01``, ``g_2 = (max_compression - limit) / 0.01 m``),
  handled by gradient projection with restoration (Rosen's method): at an accepted
  iterate, non-negative least squares of ``grad(-speed)`` on the normals of the
  candidate constraints (those within ``active_band`` of their limit, and the bounds the
  iterate sits on) gives the multipliers; their residual is the projected gradient, the
  KKT residual. The optax step is taken on that residual and kept in the tangent space
  of the active constraints (positive multipliers), and a Gauss-Newton restoration step
  brings the active and any violated constraints to their limits (just inside,
  ``feasibility_offset``). The step is capped at ``max_step``.
- **Steps** come from an optax transformation (default ``optax.rprop``: deterministic
  gradients of a badly scaled map suit its sign-based, per-coordinate step sizes; any
  ``optax.GradientTransformation`` can be passed).
- **Warm starts.** Each trial's gait is solved from the accepted iterate's fixed point,
  predicted along the implicit tangent ``z* + dz*/dx dx``: it keeps the optimiser on one
  gait branch and needs a few Newton iterations instead of a rollout.
- **Rejected trials.** A trial is rejected, and its step halved toward the accepted
  iterate, when the gait does not converge (no gait, a failing step), is unstable
  (``floquet_max >= 1``: off the stable branch), has non-finite gradients, or has jumped
  to another branch (its fixed point or its floquet_max far from the tangent's
  prediction). The optimiser's state only ever sees accepted iterates, so no NaN reaches
  it. A start without a usable gait is continued from the nearest start that has one (the
  same design warm, then halfway toward that start, and so on).
- **Result.** The fastest *feasible* accepted iterate over all starts and iterations
  (feasible exactly: no tolerance on the constraints).

Each start's first evaluation is ``find_gait``'s own: a rollout from the paper's initial
state, then Newton. The default multi-start set is the given start plus a Halton set in
the box. :func:`grid_search` (fresh solves) and :func:`branch_map` (continuation) give
the references a result is compared with, :func:`reevaluate` the fresh re-solve of the
optimum and :func:`summarise` the run's ``result.json``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from inerjax import continuation, engine, gait
from inerjax.params import Params, Settings, batch_params

#: The outputs whose gradients the optimiser uses, in this order.
OBJECTIVE_OUTPUTS = ("speed", "floquet_max", "max_compression")

#: The inequality constraints ``g_i <= 0`` (names used in history.csv and result.json).
CONSTRAINTS = ("stability", "compression")

#: Normalisation of the constraints: 0.01 of floquet_max, 0.01 m of compression.
CONSTRAINT_SCALES = (0.01, 0.01)

VARIABLES = ("K", "B")

# Why a trial was rejected (or "accepted"), as written to history.csv.
ACCEPTED = "accepted"
UNSTABLE = "unstable (floquet_max >= 1)"
BRANCH_JUMP = "branch jump"
NO_GRADIENT = "gradient not finite"


# -- the problem -----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DesignProblem:
    """Maximise the gait's speed over ``(K, B)`` in the box ``K_range x B_range``
    [N/m, kg] subject to ``floquet_max <= margin`` and ``max_compression <=
    max_compression`` [m]; every other Params field from ``base``. Validated."""

    K_range: tuple[float, float] = (1400.0, 1800.0)
    B_range: tuple[float, float] = (0.0, 0.006)
    margin: float = 0.99
    max_compression: float = 0.2
    # A factory, not Params() itself: building JAX arrays at import would initialise the
    # backend before a user can start jax.distributed (inerjax sweep --distributed).
    base: Params = dataclasses.field(default_factory=Params)
    settings: Settings = Settings()
    newton: gait.NewtonOptions = gait.NewtonOptions()

    def __post_init__(self):
        for name in ("K_range", "B_range"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise ValueError(f"{name} must be finite with min <= max, got {lo:g} {hi:g}")
            object.__setattr__(self, name, (lo, hi))
        if self.K_range[0] <= 0:
            raise ValueError(f"K_range must be > 0 N/m, got {self.K_range[0]:g}")
        if self.B_range[0] < 0:
            raise ValueError(f"B_range must be >= 0 kg, got {self.B_range[0]:g}")
        if not (0 < self.margin <= 1):
            raise ValueError(f"margin must be in (0, 1], got {self.margin:g}")
        if not (self.max_compression > 0 and math.isfinite(self.max_compression)):
            raise ValueError(f"max_compression must be > 0 m, got {self.max_compression:g}")

    @property
    def lower(self) -> np.ndarray:
        return np.array([self.K_range[0], self.B_range[0]])

    @property
    def upper(self) -> np.ndarray:
        return np.array([self.K_range[1], self.B_range[1]])

    @property
    def span(self) -> np.ndarray:
        """The box's size; a fixed variable (min == max) gets span 1 and no steps."""
        span = self.upper - self.lower
        return np.where(span > 0, span, 1.0)

    @property
    def free(self) -> np.ndarray:
        return self.upper > self.lower

    def to_box(self, theta) -> np.ndarray:
        return (np.asarray(theta, float) - self.lower) / self.span

    def from_box(self, x) -> np.ndarray:
        return self.lower + np.asarray(x, float) * self.span

    def contains(self, theta) -> np.ndarray:
        theta = np.asarray(theta, float)
        return np.all((theta >= self.lower) & (theta <= self.upper), axis=-1)

    def constraints(self, values) -> np.ndarray:
        """Normalised ``g_i`` of OBJECTIVE_OUTPUTS values ``(..., 3)``: ``<= 0`` holds."""
        values = np.asarray(values, float)
        limits = np.array([self.margin, self.max_compression])
        return (values[..., 1:3] - limits) / np.array(CONSTRAINT_SCALES)


def halton(n: int, bases: tuple[int, int] = (2, 3), skip: int = 1) -> np.ndarray:
    """The first ``n`` points (after ``skip``) of the Halton sequence in ``[0, 1)^2``."""

    def radical_inverse(i: int, b: int) -> float:
        f, r = 1.0, 0.0
        while i > 0:
            f /= b
            r += f * (i % b)
            i //= b
        return r

    return np.array([[radical_inverse(i, b) for b in bases] for i in range(skip, skip + n)])


def default_starts(problem: DesignProblem, n: int, K0: float, B0: float) -> np.ndarray:
    """``(K0, B0)`` and ``n - 1`` Halton points inside the box, shape (n, 2) [N/m, kg]."""
    if n < 1:
        raise ValueError(f"the number of starts must be >= 1, got {n}")
    start = np.array([[K0, B0]], float)
    if not problem.contains(start[0]):
        raise ValueError(
            f"the start K0 = {K0:g} N/m, B0 = {B0:g} kg is outside K_range {problem.K_range} "
            f"x B_range {problem.B_range}"
        )
    # reshape: halton(0) is an empty (0,) array, which would not broadcast with free.
    others = problem.from_box(halton(n - 1).reshape(n - 1, 2) * problem.free)
    return np.concatenate([start, others])[:n]


# -- probes: what the optimiser evaluates ---------------------------------------------


class Probe(NamedTuple):
    """One batch of evaluated designs, host-side (NumPy), SI units."""

    status: np.ndarray  # (n,) gait status code (gait.CONVERGED, ...)
    reason: list[str]  # (n,) readable status
    values: np.ndarray  # (n, 3) OBJECTIVE_OUTPUTS
    jac: np.ndarray  # (n, 3, 2) d values / d (K, B)
    z: np.ndarray  # (n, 6) fixed point
    dz: np.ndarray  # (n, 6, 2) d z* / d (K, B)
    extra: dict[str, np.ndarray]  # step_length, step_time, iterations, residual ...


#: A probe function: (theta (n, 2) [N/m, kg], guess (n, 6), fresh (n,)) -> Probe.
ProbeFn = Callable[[np.ndarray, np.ndarray, np.ndarray], Probe]


def model_probe(problem: DesignProblem, batch_size: int = engine.DEFAULT_BATCH) -> ProbeFn:
    """The running model's probe: the gait engine (:func:`inerjax.engine.solve`, the one
    compiled program that every entry point shares) with the implicit derivatives of
    ``OBJECTIVE_OUTPUTS`` and of the fixed point in (K, B), ``batch_size`` designs a
    device a call (the default is the program every other caller uses)."""
    rows = [engine.DERIVATIVE_OUTPUTS.index(o) for o in OBJECTIVE_OUTPUTS]

    def probe(theta, guess, fresh) -> Probe:
        theta = np.asarray(theta, float)
        p = batch_params(problem.base, K=theta[:, 0], B=theta[:, 1])
        sol = engine.solve(
            p,
            np.asarray(guess, float),
            np.asarray(fresh, bool),
            names=VARIABLES,
            settings=problem.settings,
            options=problem.newton,
            batch=batch_size,
        )
        g = sol.gait
        status = np.asarray(g.status, int)
        return Probe(
            status=status,
            reason=[gait.status_name(s, t) for s, t in zip(status, g.step_status)],
            values=np.stack([np.asarray(getattr(g, o), float) for o in OBJECTIVE_OUTPUTS], 1),
            jac=sol.doutputs[:, rows, :],
            z=np.asarray(g.z, float),
            dz=sol.dz,
            extra={
                "step_length": np.asarray(g.step_length, float),
                "step_time": np.asarray(g.step_time, float),
                "stance_time": np.asarray(g.stance_time, float),
                "flight_time": np.asarray(g.flight_time, float),
                "residual": np.asarray(g.residual, float),
                "newton_iterations": np.asarray(g.iterations, int),
                "fold_indicator": continuation.fold_indicator(g.floquet),
            },
        )

    return probe


# -- the constrained step ----------------------------------------------------------------


class OptimiserSettings(NamedTuple):
    """Settings of the constrained optimiser (lengths in box units: fractions of each
    range; constraints normalised, see ``CONSTRAINT_SCALES``)."""

    steps: int = 40  # trial evaluations per start after the start's own
    learning_rate: float = 0.05  # initial step of the optax transformation
    max_step: float = 0.25  # largest step of the default optimizer (Rprop)
    active_band: float = 1.0  # a constraint with g > -active_band is a candidate for the active set
    feasibility_offset: float = 1e-5  # restoration aims at g = -offset (1e-7 of floquet_max)
    max_halvings: int = 10  # consecutive rejected trials before a start stops
    jump_tolerance: float = 0.5  # max |z* - predicted z*| before a trial is a branch jump
    floquet_tolerance: float = 0.05  # max |floquet_max - predicted| before it is one too
    xtol: float = 1e-6  # a start has converged after ``patience`` steps below this
    patience: int = 3


_DEFAULT_SETTINGS = OptimiserSettings()


def default_optimizer(settings: OptimiserSettings) -> optax.GradientTransformation:
    """Rprop on the projected gradient: sign-based steps with per-coordinate step sizes
    grown by 1.2 while the sign holds and halved when it flips (fast travel, then a
    geometric refinement; the gradient's badly scaled magnitude does not matter)."""
    return optax.rprop(
        settings.learning_rate,
        eta_minus=0.5,
        eta_plus=1.2,
        min_step_size=1e-12,
        max_step_size=settings.max_step,
    )


class StepPlan(NamedTuple):
    """The constraint geometry at an accepted iterate (box units, minimisation of
    ``f = -speed``; constraint normals of the normalised ``g_i`` and of the bounds).

    ``multipliers`` are (stability, compression, K lower, K upper, B lower, B upper),
    non-negative, chosen by non-negative least squares so that ``projected_gradient =
    grad f + sum_c multipliers_c * normal_c`` is as small as possible: the KKT residual,
    zero at a constrained stationary point."""

    multipliers: np.ndarray  # (6,)
    projected_gradient: np.ndarray  # (2,)
    tangent: np.ndarray  # (2, 2) projector onto the active constraints' tangent space
    restoration: np.ndarray  # (2,) Gauss-Newton step onto the active/violated constraints


def _nnls_small(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """min |A^T lam + b| over lam >= 0 for a handful of columns (all subsets tried)."""
    m = A.shape[0]
    best, best_res = np.zeros(m), float(np.linalg.norm(b))
    for mask in range(1, 2**m):
        idx = [i for i in range(m) if mask >> i & 1]
        sub = A[idx]
        lam, *_ = np.linalg.lstsq(sub.T, -b, rcond=None)
        if np.any(lam < 0):
            continue
        res = float(np.linalg.norm(sub.T @ lam + b))
        if res < best_res - 1e-14 * (1 + best_res):
            best_res = res
            best = np.zeros(m)
            best[idx] = lam
    return best


def plan_step(problem: DesignProblem, settings: OptimiserSettings, x, values, jac) -> StepPlan:
    """Multipliers, KKT residual, tangent projector and restoration step at ``x``.

    ``values`` (3,) and ``jac`` (3, 2) are OBJECTIVE_OUTPUTS and their SI derivatives.
    Candidates for the active set are the nonlinear constraints within
    ``settings.active_band`` of their limit and the bounds ``x`` sits on; those with a
    positive multiplier are active. The restoration is the least-norm step that brings
    the active and the violated constraints to ``g = -feasibility_offset`` (linearised)
    while the active bounds hold.
    """
    free = problem.free
    jac_x = np.asarray(jac, float) * problem.span * free  # d values / d x
    grad_f = -jac_x[0]
    g = problem.constraints(values)
    normals = [jac_x[1] / CONSTRAINT_SCALES[0], jac_x[2] / CONSTRAINT_SCALES[1]]
    eye = np.eye(2)
    normals += [-eye[0], eye[0], -eye[1], eye[1]]
    normals = np.array(normals)
    candidate = np.array(
        [
            g[0] > -settings.active_band,
            g[1] > -settings.active_band,
            free[0] and x[0] <= 0.0,
            free[0] and x[0] >= 1.0,
            free[1] and x[1] <= 0.0,
            free[1] and x[1] >= 1.0,
        ]
    )
    lam = np.zeros(6)
    idx = np.flatnonzero(candidate)
    if idx.size:
        lam[idx] = _nnls_small(normals[idx], grad_f)
    residual = (grad_f + normals.T @ lam) * free
    active = lam > 0
    fixed_rows = [eye[j] for j in range(2) if not free[j]]
    tangent_rows = np.array(list(normals[active]) + fixed_rows).reshape(-1, 2)
    tangent = eye - np.linalg.pinv(tangent_rows) @ tangent_rows if tangent_rows.size else eye
    restore = active.copy()
    restore[:2] |= g > 0.0
    rows = list(normals[restore]) + fixed_rows
    target = [-(g[i] + settings.feasibility_offset) for i in range(2) if restore[i]]
    target += [0.0] * (int(np.sum(restore[2:])) + len(fixed_rows))
    if rows:
        s = np.linalg.pinv(np.array(rows)) @ np.array(target)
    else:
        s = np.zeros(2)
    return StepPlan(lam, residual, tangent, s * free)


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


def _optimizer_step(optimizer):
    # One jitted, vmapped optax update for all starts; members not accepted this
    # iteration keep their state (their gradient is replaced by zeros, never NaN).
    def step(grad, state, x, accepted):
        grad = jnp.where(accepted[:, None], grad, 0.0)
        updates, new_state = jax.vmap(optimizer.update)(grad, state, x)

        def keep(new, old):
            return jnp.where(accepted.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)

        return updates, jax.tree_util.tree_map(keep, new_state, state)

    return jax.jit(step)


def _row(start, k, accepted, reason, theta, probe, i, g, plan, frac, err, ferr) -> Iterate:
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


def _branch_test(settings: OptimiserSettings) -> continuation.BranchTest:
    return continuation.BranchTest(settings.jump_tolerance, settings.floquet_tolerance)


def _rejection_reason(probe: Probe, i: int, stable, finite, jump, why: str = "") -> str:
    if probe.status[i] != gait.CONVERGED:
        return probe.reason[i]
    if not stable:
        return UNSTABLE
    if not finite:
        return NO_GRADIENT
    if jump:
        return f"{BRANCH_JUMP}: {why}" if why else BRANCH_JUMP
    return ACCEPTED


def optimise(
    problem: DesignProblem,
    starts,
    settings: OptimiserSettings = _DEFAULT_SETTINGS,
    probe: ProbeFn | None = None,
    optimizer: optax.GradientTransformation | None = None,
    callback: Callable[[int, list[Iterate], Iterate | None], None] | None = None,
) -> OptimisationResult:
    """Maximise speed from every design of ``starts`` (n, 2) [N/m, kg] at once.

    Every iteration is one batched evaluation (``probe``; default: the running model,
    :func:`model_probe`, the gait engine's one compiled program): the starts
    themselves first, then one trial per start and iteration, for ``settings.steps``
    iterations or until every start has converged or stopped.
    ``callback(iteration, rows, best)`` is called after each iteration with that
    iteration's history rows and the best feasible iterate so far.
    """
    starts = np.atleast_2d(np.asarray(starts, float))
    n = starts.shape[0]
    if starts.shape != (n, 2):
        raise ValueError(f"starts must have shape (n, 2), got {starts.shape}")
    if not np.all(problem.contains(starts)):
        raise ValueError("every start must lie inside K_range x B_range")
    probe = model_probe(problem) if probe is None else probe
    optimizer = default_optimizer(settings) if optimizer is None else optimizer
    opt_step = _optimizer_step(optimizer)
    free = problem.free

    # Per start: the accepted iterate (box units), its gait and the step proposed there.
    x = problem.to_box(starts)
    has = np.zeros(n, bool)
    z = np.full((n, 6), np.nan)
    dz_dx = np.full((n, 6, 2), np.nan)
    floquet = np.full(n, np.nan)  # floquet_max of the accepted iterate, and d/dx
    dfloquet_dx = np.full((n, 2), np.nan)
    state = jax.vmap(optimizer.init)(jnp.asarray(x))
    step = np.zeros((n, 2))
    frac = np.ones(n)
    halvings = np.zeros(n, int)
    small = np.zeros(n, int)
    status = np.array(["running"] * n, dtype=object)
    best_rows: list[Iterate | None] = [None] * n
    last_rows: list[Iterate | None] = [None] * n
    counts = np.zeros((n, 3), int)  # evaluations, accepted, rejected
    history: list[Iterate] = []
    best: Iterate | None = None
    best_start: int | None = None
    best_plan: StepPlan | None = None

    # The first trial of every start is the start itself, solved as find_gait does.
    trial = x.copy()
    guess = np.zeros((n, 6))
    fresh = np.ones(n, bool)
    donor = np.full(n, -1)  # for a start without a gait: the start it continues from
    donor_x = np.full((n, 2), np.nan)  # and that start's iterate at the time
    donor_z = np.full((n, 6), np.nan)
    donor_dz = np.full((n, 6, 2), np.nan)
    det_acc = np.full(n, np.nan)  # the fold indicator det(I - P_z) of the accepted iterate
    donor_det = np.full(n, np.nan)  # and of the donor's

    for k in range(settings.steps + 1):
        active = status == "running"
        if not np.any(active):
            break
        theta = problem.from_box(trial)
        pr = probe(theta, guess, fresh)
        finite = np.all(np.isfinite(pr.jac), axis=(1, 2)) & np.all(np.isfinite(pr.values), 1)
        stable = pr.values[:, 1] < 1.0
        with np.errstate(invalid="ignore"):
            err = np.where(fresh, 0.0, np.max(np.abs(pr.z - guess), axis=1))
        err = np.where(np.isfinite(err), err, np.inf)
        # A warm-started trial is a jump to another branch if its fixed point, or its
        # floquet_max, is far from the linear prediction from the accepted iterate.
        base_f = np.where(has, floquet, np.nan)
        with np.errstate(invalid="ignore"):
            f_pred = base_f + np.einsum("nj,nj->n", dfloquet_dx, trial - x)
            ferr = np.where(fresh | ~has, 0.0, np.abs(pr.values[:, 1] - f_pred))
        ferr = np.where(np.isfinite(ferr), ferr, np.inf)
        # The one branch test of the continuation (with its fold check), against the
        # prediction from the accepted iterate (or from the donor start).
        det = pr.extra.get("fold_indicator", np.full(n, np.nan))
        same, why = continuation.same_branch(
            _branch_test(settings),
            pr.status,
            pr.z,
            np.where(fresh[:, None], pr.z, guess),
            det,
            np.where(fresh, np.nan, np.where(has, det_acc, donor_det)),
            pr.values[:, 1],
            np.where(fresh | ~has, np.nan, f_pred),
        )
        jump = ~same
        reasons = [
            _rejection_reason(pr, i, stable[i], finite[i], jump[i], why[i]) for i in range(n)
        ]
        ok = np.array([r == ACCEPTED for r in reasons]) & active
        g = problem.constraints(pr.values)

        # Accepted trials become the iterates; the optax step is taken on the KKT
        # residual (the projected gradient), then confined to the active constraints'
        # tangent space, and the restoration step is added.
        plans: list[StepPlan | None] = [None] * n
        resid = np.zeros((n, 2))
        for i in np.flatnonzero(ok):
            plans[i] = plan_step(problem, settings, trial[i], pr.values[i], pr.jac[i])
            resid[i] = plans[i].projected_gradient
        x = np.where(ok[:, None], trial, x)
        has = has | ok
        z = np.where(ok[:, None], pr.z, z)
        dz_dx = np.where(ok[:, None, None], pr.dz * problem.span * free, dz_dx)
        floquet = np.where(ok, pr.values[:, 1], floquet)
        det_acc = np.where(ok, det, det_acc)
        dfloquet_dx = np.where(ok[:, None], pr.jac[:, 1, :] * problem.span * free, dfloquet_dx)
        up, state = opt_step(jnp.asarray(resid), state, jnp.asarray(x), jnp.asarray(ok))
        up = np.asarray(up)
        for i in np.flatnonzero(ok):
            s = (plans[i].tangent @ up[i] + plans[i].restoration) * free
            # A trust region on the step: the restoration is a Newton step, large
            # where a constraint's gradient is small.
            big = float(np.max(np.abs(s)))
            step[i] = s * (settings.max_step / big if big > settings.max_step else 1.0)

        rows = []
        for i in np.flatnonzero(active):
            counts[i, 0] += 1
            counts[i, 1 if ok[i] else 2] += 1
            row = _row(
                i, k, ok[i], reasons[i], theta[i], pr, i, g[i], plans[i], frac[i], err[i], ferr[i]
            )
            rows.append(row)
            if ok[i]:
                last_rows[i] = row
                if row.feasible and (best_rows[i] is None or row.speed > best_rows[i].speed):
                    best_rows[i] = row
                if row.feasible and (best is None or row.speed > best.speed):
                    best, best_start, best_plan = row, int(i), plans[i]
        history.extend(rows)

        # The next trial of each start.
        next_trial, next_guess = trial.copy(), guess.copy()
        for i in np.flatnonzero(active):
            if has[i]:
                if ok[i]:
                    halvings[i] = 0
                    frac[i] = 1.0
                else:
                    halvings[i] += 1
                    frac[i] *= 0.5
                target = np.clip(x[i] + frac[i] * step[i], 0.0, 1.0)
                moved = float(np.max(np.abs(target - x[i])))
                small[i] = small[i] + 1 if (ok[i] and moved < settings.xtol) else 0
                if small[i] >= settings.patience:
                    status[i] = "converged"
                elif halvings[i] > settings.max_halvings:
                    status[i] = "stalled"
                next_trial[i] = target
                next_guess[i] = z[i] + dz_dx[i] @ (target - x[i])
                continue
            # No gait at this start yet: continue from the nearest start that has one,
            # at the same design first, then halfway toward the donor, and so on.
            if donor[i] < 0:
                donors = np.flatnonzero(has)
                if donors.size == 0:
                    status[i] = "no gait"
                    continue
                donor[i] = donors[np.argmin(np.max(np.abs(x[donors] - trial[i]), axis=1))]
                donor_x[i], donor_z[i], donor_dz[i] = x[donor[i]], z[donor[i]], dz_dx[donor[i]]
                donor_det[i] = det_acc[donor[i]]
                target = trial[i]
            else:
                halvings[i] += 1
                if halvings[i] > settings.max_halvings:
                    status[i] = "no gait"
                    continue
                target = donor_x[i] + 0.5 * (trial[i] - donor_x[i])
            next_trial[i] = target
            next_guess[i] = donor_z[i] + donor_dz[i] @ (target - donor_x[i])
        trial, guess, fresh = next_trial, next_guess, np.zeros(n, bool)
        if callback is not None:
            callback(k, rows, best)

    for i in range(n):
        if status[i] == "running":
            status[i] = "steps exhausted"
    per_start = [
        StartResult(
            start=i,
            K0=float(starts[i, 0]),
            B0=float(starts[i, 1]),
            status=str(status[i]),
            evaluations=int(counts[i, 0]),
            accepted=int(counts[i, 1]),
            rejected=int(counts[i, 2]),
            best=best_rows[i],
            last=last_rows[i],
        )
        for i in range(n)
    ]
    return OptimisationResult(
        problem=problem,
        settings=settings,
        starts=starts,
        history=history,
        per_start=per_start,
        best=best,
        best_start=best_start,
        best_plan=best_plan,
    )


# -- grids, re-evaluation and the report ------------------------------------------------


class GridResult(NamedTuple):
    """Gaits on a ``len(K) x len(B)`` grid of designs (arrays indexed ``[iK, iB]``)."""

    K: np.ndarray  # (nK,) [N/m]
    B: np.ndarray  # (nB,) [kg]
    status: np.ndarray  # (nK, nB) gait status code, or -1 where not solved
    reason: np.ndarray  # (nK, nB) readable status (object array)
    speed: np.ndarray  # (nK, nB), NaN where no gait
    floquet_max: np.ndarray
    max_compression: np.ndarray
    feasible: np.ndarray  # converged, stable with the margin, compression within the limit
    z: np.ndarray  # (nK, nB, 6)
    method: str  # "fresh" (find_gait's default guess) or "continuation"

    def best_feasible(self) -> tuple[float, float, float] | None:
        """``(K, B, speed)`` of the fastest feasible design of the grid, or None."""
        if not np.any(self.feasible):
            return None
        speed = np.where(self.feasible, self.speed, -np.inf)
        i, j = np.unravel_index(np.argmax(speed), speed.shape)
        return float(self.K[i]), float(self.B[j]), float(self.speed[i, j])


def _grid_axes(problem: DesignProblem, n_K: int, n_B: int):
    K = np.linspace(*problem.K_range, n_K) if problem.free[0] else np.array([problem.K_range[0]])
    B = np.linspace(*problem.B_range, n_B) if problem.free[1] else np.array([problem.B_range[0]])
    return K, B


def _feasible(problem: DesignProblem, status, values) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return (
            (status == gait.CONVERGED)
            & (values[..., 1] <= problem.margin)
            & (values[..., 2] <= problem.max_compression)
        )


def grid_search(problem: DesignProblem, probe: ProbeFn, n_K: int, n_B: int) -> GridResult:
    """Every design of an ``n_K x n_B`` grid over the box solved as ``find_gait`` solves
    it (from the paper's initial state, independent of the optimiser): the reference a
    result must beat."""
    K, B = _grid_axes(problem, n_K, n_B)
    theta = np.stack(np.meshgrid(K, B, indexing="ij"), -1).reshape(-1, 2)
    pr = probe(theta, np.zeros((len(theta), 6)), np.ones(len(theta), bool))
    shape = (len(K), len(B))
    return GridResult(
        K=K,
        B=B,
        status=pr.status.reshape(shape),
        reason=np.array(pr.reason, dtype=object).reshape(shape),
        speed=pr.values[:, 0].reshape(shape),
        floquet_max=pr.values[:, 1].reshape(shape),
        max_compression=pr.values[:, 2].reshape(shape),
        feasible=_feasible(problem, pr.status, pr.values).reshape(shape),
        z=pr.z.reshape(shape + (6,)),
        method="fresh",
    )


def branch_map(
    problem: DesignProblem,
    probe: ProbeFn,
    seed_theta,
    seed_z,
    n_K: int,
    n_B: int,
    batch_size: int,
    settings: OptimiserSettings = _DEFAULT_SETTINGS,
) -> GridResult:
    """The stable gait branch through ``seed_theta`` (its fixed point ``seed_z``) on an
    ``n_K x n_B`` grid, by continuation: the grid node nearest the seed is solved from
    ``seed_z``, then every node from a solved neighbour's fixed point, predicted along its
    implicit tangent, wave by wave in batches of ``batch_size``. A node is on the branch
    when its gait converges, is stable and passes the optimiser's branch-jump tests;
    only such nodes are continued from, and a node that failed from one neighbour (but
    not as unstable) is tried again from each other neighbour that reaches the branch.
    The speed map that the optimiser sees."""
    K, B = _grid_axes(problem, n_K, n_B)
    shape = (len(K), len(B))
    status = np.full(shape, -1)
    reason = np.full(shape, "not reached", dtype=object)
    values = np.full(shape + (3,), np.nan)
    z = np.full(shape + (6,), np.nan)
    on_branch = np.zeros(shape, bool)
    node_x = lambda i, j: problem.to_box([K[i], B[j]])  # noqa: E731
    seed_x = problem.to_box(seed_theta)
    dist = [
        (float(np.max(np.abs(node_x(i, j) - seed_x))), (i, j))
        for i in range(shape[0])
        for j in range(shape[1])
    ]
    start = min(dist)[1]
    # queue entries: node, guess, predicted floquet and the fold indicator of the node
    # continued from (NaN: no prediction)
    queue = [(start, np.asarray(seed_z, float), np.nan, np.nan)]
    pending = {start}  # nodes in the queue
    tried = set()  # (node, neighbour it was continued from)
    jac_x = {}
    while queue:
        batch, queue = queue[:batch_size], queue[batch_size:]
        theta = np.array([[K[i], B[j]] for (i, j), *_ in batch])
        guesses = np.array([gz for _, gz, _, _ in batch])
        pr = probe(theta, guesses, np.zeros(len(batch), bool))
        pending -= {node for node, *_ in batch}
        det = pr.extra.get("fold_indicator", np.full(len(batch), np.nan))
        same, why = continuation.same_branch(
            _branch_test(settings),
            pr.status,
            pr.z,
            guesses,
            det,
            np.array([d for *_, d in batch]),
            pr.values[:, 1],
            np.array([f for _, _, f, _ in batch]),
        )
        for m, ((i, j), _, _, _) in enumerate(batch):
            status[i, j] = pr.status[m]
            values[i, j] = pr.values[m]
            z[i, j] = pr.z[m]
            stable = bool(pr.values[m, 1] < 1.0)
            reason[i, j] = _rejection_reason(
                pr, m, stable, bool(np.all(np.isfinite(pr.jac[m]))),
                not same[m] and (i, j) != start, why[m],
            )  # fmt: skip
            if reason[i, j] != ACCEPTED:
                continue
            reason[i, j] = "converged"
            on_branch[i, j] = True
            jac_x[(i, j)] = (pr.dz[m] * problem.span, pr.jac[m, 1] * problem.span)
            for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                inside = 0 <= a < shape[0] and 0 <= b < shape[1]
                if not inside or on_branch[a, b] or (a, b) in pending:
                    continue
                if reason[a, b] == UNSTABLE:
                    continue  # a gait there, but unstable: off the stable branch
                if ((a, b), (i, j)) in tried:
                    continue
                tried.add(((a, b), (i, j)))
                pending.add((a, b))
                dx = node_x(a, b) - node_x(i, j)
                dzx, dfx = jac_x[(i, j)]
                queue.append(
                    ((a, b), pr.z[m] + dzx @ dx, float(pr.values[m, 1] + dfx @ dx), det[m])
                )
    values = np.where(on_branch[..., None], values, np.nan)
    return GridResult(
        K=K,
        B=B,
        status=status,
        reason=reason,
        speed=values[..., 0],
        floquet_max=values[..., 1],
        max_compression=values[..., 2],
        feasible=on_branch & _feasible(problem, status, values),
        z=np.where(on_branch[..., None], z, np.nan),
        method="continuation",
    )


def reevaluate(problem: DesignProblem, probe: ProbeFn, K: float, B: float, z) -> dict[str, Any]:
    """The design ``(K, B)`` solved afresh as ``find_gait(p)`` solves it (from the
    paper's initial state) and, for comparison, warm from the optimiser's fixed point
    ``z``: both gaits with their constraint values."""
    theta = np.array([[K, B], [K, B]])
    guess = np.stack([np.zeros(6), np.asarray(z, float)])
    pr = probe(theta, guess, np.array([True, False]))
    out = {}
    for m, name in enumerate(("fresh", "warm")):
        v = pr.values[m]
        ok = pr.status[m] == gait.CONVERGED
        out[name] = {
            "status": pr.reason[m],
            "speed": float(v[0]) if ok else None,
            "floquet_max": float(v[1]) if ok else None,
            "max_compression": float(v[2]) if ok else None,
            "step_length": float(pr.extra["step_length"][m]) if ok else None,
            "step_time": float(pr.extra["step_time"][m]) if ok else None,
            "residual": float(pr.extra["residual"][m]),
            "z": [float(a) for a in pr.z[m]] if ok else None,
            "feasible": bool(_feasible(problem, pr.status[m : m + 1], v[None])[0]),
        }
    fresh, warm = out["fresh"], out["warm"]
    same = fresh["z"] is not None and warm["z"] is not None
    out["same_gait"] = bool(same and np.max(np.abs(np.subtract(fresh["z"], warm["z"]))) < 1e-6)
    return out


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


def summarise(
    result: OptimisationResult,
    grid: GridResult | None = None,
    reevaluation: dict[str, Any] | None = None,
    branch: GridResult | None = None,
) -> dict[str, Any]:
    """result.json: the best design, its gait and constraints, how each start fared,
    the fresh re-evaluation and the comparison with the grids."""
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
        plan = result.best_plan
        grad = plan.projected_gradient
        scale = max(
            float(np.linalg.norm(-np.array([best.dspeed_dK, best.dspeed_dB]) * pb.span)), 1e-300
        )
        out["best"] = {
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
        out["constraints"] = {
            "stability": {"floquet_max": best.floquet_max, "limit": pb.margin,
                          "slack": pb.margin - best.floquet_max},
            "compression": {"max_compression": best.max_compression, "limit": pb.max_compression,
                            "slack": pb.max_compression - best.max_compression},
            "active": active_constraints(pb, best, plan),
        }  # fmt: skip
        names = ("stability", "compression", "K min", "K max", "B min", "B max")
        out["kkt"] = {
            "multipliers": {n: float(v) for n, v in zip(names, plan.multipliers)},
            "projected_gradient_box_units": [float(v) for v in grad],
            "relative_projected_gradient": float(np.linalg.norm(grad) / scale),
            "note": "grad(-speed) + sum of multipliers x constraint normals, box units "
            "(fractions of each range), constraints normalised by 0.01; zero at a KKT point",
        }
    out["iterations"] = {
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
    if reevaluation is not None:
        out["reevaluation"] = reevaluation
        if best is not None and reevaluation["fresh"]["speed"] is not None:
            out["reevaluation"]["fresh_minus_optimiser_speed"] = (
                reevaluation["fresh"]["speed"] - best.speed
            )
    for key, g in (("grid", grid), ("branch_map", branch)):
        if g is None:
            continue
        bf = g.best_feasible()
        out[key] = {
            "method": g.method,
            "shape": [len(g.K), len(g.B)],
            "feasible_points": int(np.sum(g.feasible)),
            "best_feasible": None if bf is None else {"K": bf[0], "B": bf[1], "speed": bf[2]},
            "optimum_minus_best_feasible_speed": (
                None if (bf is None or best is None) else best.speed - bf[2]
            ),
            "optimum_beats_grid": None if (bf is None or best is None) else best.speed >= bf[2],
        }
    return out
