"""The constrained optimiser of a design's variables (any float Params leaves; by
default ``(K, B)``), in the optax style: :func:`init` builds an
:class:`OptimiserState` for a batch of starts, :func:`step` takes one batched
iteration (the state in, a new state out; nothing hidden, nothing changed in place) and
:func:`optimise` is the thin driver that loops until :func:`finished`, calls back and
returns the :func:`final_result`, an :class:`OptimisationResult`.

Maximise the speed of the periodic gait over the variables subject to the bounds (a box),
``floquet_max <= margin`` and ``max_compression <= limit``
(:class:`inerjax.design.DesignProblem`). Every iteration is one call of the probe (the
gait engine's one compiled, vmapped program: the gait, its implicit gradients and the
implicit tangent ``dz*/dtheta``) on one trial per running start; the logic runs on the
host:

- **Scaling.** The optimiser works in box coordinates ``x = (theta - lower) / span``
  in ``[0, 1]^d``, so one step size means the same fraction of each range (``K`` in
  hundreds of N/m and ``B`` in grams with the default ranges); everything below is
  dimension-generic (``d`` variables, ``2 d`` bounds).
- **Bounds** hold exactly: every trial is projected onto the box, so an optimum on a
  bound is reached, not approached.
- **Stability and compression** are inequality constraints ``g_i(x) <= 0``, normalised
  (``g_1 = (floquet_max - margin) / 0.01``, ``g_2 = (max_compression - limit) / 0.01 m``),
  handled by gradient projection with restoration (Rosen's method, ``_active_set``): at
  an accepted iterate the multipliers come from non-negative least squares, their
  residual (the projected gradient, the KKT residual) is what the optax step is taken on
  (:func:`projected_gradient_step`, kept in the tangent space of the active
  constraints), and a Gauss-Newton restoration step brings the active and violated
  constraints to their limits (:func:`proposed_step`, capped at ``max_step``).
- **Steps** come from an optax transformation (default ``optax.rprop``: deterministic
  gradients of a badly scaled map suit its sign-based, per-coordinate step sizes; any
  ``optax.GradientTransformation`` can be passed).
- **Warm starts.** Each trial's gait is solved from the accepted iterate's fixed point,
  predicted along the implicit tangent ``z* + dz*/dx dx``: it keeps the optimiser on one
  gait branch and needs a few Newton iterations instead of a rollout.
- **Reachable gaits** (``settings.reachable``, off by default). Every trial is solved
  as ``find_gait`` solves it instead, from the paper's initial state, and judged
  against the same prediction: a fresh solve that lands on another gait than the one
  followed is a branch jump, rejected. The iterates are then gaits a robot started in
  the paper's state runs into (a boundary of that set is a constraint the optimiser
  does not see: it halves its steps toward it, and a start can stall there).
- **Rejected trials** (:func:`judge_trials`). A trial is rejected, and its step halved
  toward the accepted iterate (:func:`halve_step`), when the gait does not converge (no
  gait, a failing step), is unstable (``floquet_max >= 1``: off the stable branch), has
  non-finite gradients, or has jumped to another branch (its fixed point or its
  floquet_max far from the tangent's prediction). The optimiser's state only ever sees
  accepted iterates, so no NaN reaches it. A start without a usable gait is continued
  from the nearest start that has one (:func:`continue_from_donor`: the same design
  warm, then halfway toward that start, and so on). A start whose trial, accepted after
  rejected ones, moved less than ``edge_tol`` stops at that edge (:func:`at_edge`):
  the next full step would land past it again, to be halved back.
- **Result.** The fastest *feasible* accepted iterate over all starts and iterations
  (feasible exactly: no tolerance on the constraints); with ``min_step_down``, the
  fastest that also passes the nonlinear step-down check (a filter, not a constraint:
  ``_result.verify_step_down``).

Each start's first evaluation is ``find_gait``'s own: a rollout, then Newton.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from inerjax import gait
from inerjax.results import Result

from ._active_set import StepPlan, plan_step
from ._problem import (
    DEFAULT_SETTINGS,
    DesignProblem,
    OptimiserSettings,
    Probe,
    ProbeFn,
    branch_test,
    is_stable,
    model_probe,
    probe_rows,
    trial_verdict,
)
from ._result import Iterate, OptimisationResult, StartResult, iterate_row, verify_step_down
from ._state import Donors, Iterates, OptimiserState, Setup, Trials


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


def _optimizer_update(optimizer: optax.GradientTransformation) -> Callable:
    # One jitted, vmapped optax update for all starts; members not accepted this
    # iteration keep their state (their gradient is replaced by zeros, never NaN).
    def update(grad, state, x, accepted):
        grad = jnp.where(accepted[:, None], grad, 0.0)
        updates, new_state = jax.vmap(optimizer.update)(grad, state, x)

        def keep(new, old):
            return jnp.where(accepted.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)

        return updates, jax.tree_util.tree_map(keep, new_state, state)

    return jax.jit(update)


def init(
    problem: DesignProblem,
    starts,
    settings: OptimiserSettings = DEFAULT_SETTINGS,
    probe: ProbeFn | None = None,
    optimizer: optax.GradientTransformation | None = None,
    guesses=None,
) -> OptimiserState:
    """The state before the first iteration, whose trials are the ``starts``
    themselves, solved as ``find_gait`` solves them or, given ``guesses``, by Newton
    warm from those fixed points (a jump of more than ``jump_tolerance`` from them
    rejects the start's trial).

    Args:
        problem: the design problem.
        starts: the starts (n, d) [SI, the problem's variables in order]; with one
            ``max_gsn`` a start, n must match it.
        settings: the optimiser's settings.
        probe: the evaluation of a batch (:data:`ProbeFn`); by default the running
            model (:func:`inerjax.design.model_probe`).
        optimizer: the optax transformation; by default :func:`default_optimizer`.
        guesses: fixed points (n, 6) or (6,) [rad, m, rad/s, m/s] to start Newton from.

    Returns:
        The :class:`OptimiserState` (iteration 0, every start running).

    Raises:
        ValueError: for ``starts`` not of shape (n, d), n not matching one ``max_gsn``
            a start, or a start outside the box.
    """
    starts = np.atleast_2d(np.asarray(starts, float))
    n, d = starts.shape[0], len(problem.variables)
    if starts.shape != (n, d):
        raise ValueError(f"starts must have shape (n, {d}) {problem.variables}, got {starts.shape}")
    if isinstance(problem.max_gsn, tuple) and len(problem.max_gsn) != n:
        raise ValueError(f"max_gsn has {len(problem.max_gsn)} limits (one a start), got {n} starts")
    for i, theta in enumerate(starts):
        problem.check_inside(theta, f"start {i}")
    probe = model_probe(problem) if probe is None else probe
    optimizer = default_optimizer(settings) if optimizer is None else optimizer
    x = problem.to_box(starts)
    nan = lambda *shape: np.full((n, *shape), np.nan)
    gaits = (nan(6), nan(6, d), nan(), nan(d), nan())  # z, dz_dx, floquet, dfloquet_dx, fold
    opt_state = jax.vmap(optimizer.init)(jnp.asarray(x))
    iterates = Iterates(x, np.zeros(n, bool), *gaits, np.zeros((n, d)), opt_state)
    warm = guesses is not None
    guess = np.broadcast_to(np.asarray(guesses, float), (n, 6)).copy() if warm else np.zeros((n, 6))
    fresh = np.full(n, not warm)
    trials = Trials(x.copy(), guess, fresh, np.ones(n), np.zeros(n, int), np.zeros(n, int))
    return OptimiserState(
        setup=Setup(problem, settings, starts, probe, _optimizer_update(optimizer)),
        iteration=0,
        status=np.full(n, Result.RUNNING),
        iterates=iterates,
        trials=trials,
        donors=Donors(np.full(n, -1), nan(d), nan(6), nan(6, d), nan()),
        counts=np.zeros((n, 3), int),
        log=(),
        rows=(),
        best_rows=(None,) * n,
        last_rows=(None,) * n,
        best=None,
        best_start=None,
        best_plan=None,
    )


# -- one iteration ----------------------------------------------------------------------


class Evaluation(NamedTuple):
    """The trials of one iteration, evaluated and judged."""

    theta: np.ndarray  # (n, d) [SI]
    probe: Probe
    reasons: list[str]  # history.csv's reason: Result.ACCEPTED's message or why not
    accepted: np.ndarray  # (n,) bool (running starts only)
    g: np.ndarray  # (n, m) normalised constraints (problem.constraint_names)
    branch_error: np.ndarray  # (n,) max |z* - predicted z*|
    floquet_error: np.ndarray  # (n,) |floquet_max - linear prediction|
    fold: np.ndarray  # (n,) fold indicator


def judge_trials(state: OptimiserState, pr: Probe):
    """The rejection test of every trial: its verdict (``Result.ACCEPTED`` or why not), the
    branch error and the floquet error. A warm-started trial is a jump to another
    branch if its fixed point, or its floquet_max, is far from the linear prediction from
    the accepted iterate (or from the donor start), or a fold lies between them."""
    it, tr, dn = state.iterates, state.trials, state.donors
    fresh, n = tr.fresh, len(tr.fresh)
    finite = np.all(np.isfinite(pr.jac), axis=(1, 2)) & np.all(np.isfinite(pr.values), 1)
    stable = is_stable(pr.values[:, 1])
    with np.errstate(invalid="ignore"):
        err = np.where(fresh, 0.0, np.max(np.abs(pr.z - tr.guess), axis=1))
    err = np.where(np.isfinite(err), err, np.inf)
    base_f = np.where(it.has, it.floquet, np.nan)
    with np.errstate(invalid="ignore"):
        f_pred = base_f + np.einsum("nj,nj->n", it.dfloquet_dx, tr.x - it.x)
        ferr = np.where(fresh | ~it.has, 0.0, np.abs(pr.values[:, 1] - f_pred))
    ferr = np.where(np.isfinite(ferr), ferr, np.inf)
    det = pr.extra.get("fold_indicator", np.full(n, np.nan))
    same, why = gait.same_branch(
        branch_test(state.setup.settings),
        pr.status,
        pr.z,
        np.where(fresh[:, None], pr.z, tr.guess),
        det,
        np.where(fresh, np.nan, np.where(it.has, it.fold, dn.fold)),
        pr.values[:, 1],
        np.where(fresh | ~it.has, np.nan, f_pred),
    )
    jump = ~same
    verdicts = [trial_verdict(pr, i, stable[i], finite[i], jump[i], why[i]) for i in range(n)]
    return verdicts, err, ferr, det


def evaluate_trials(state: OptimiserState) -> Evaluation:
    """One batched probe of the running starts' trials (a start that has stopped is not
    evaluated again: :func:`probe_rows`), judged (:func:`judge_trials`)."""
    problem, tr = state.setup.problem, state.trials
    theta = problem.from_box(tr.x)
    fresh = tr.fresh | state.setup.settings.reachable
    running = np.flatnonzero(state.status == Result.RUNNING)
    pr = probe_rows(state.setup.probe, theta, tr.guess, fresh, running)
    verdicts, err, ferr, det = judge_trials(state, pr)
    accepted = np.array([v.result == Result.ACCEPTED for v in verdicts])
    ok = accepted & (state.status == Result.RUNNING)
    reasons = [v.reason for v in verdicts]
    return Evaluation(theta, pr, reasons, ok, problem.constraints(pr.values), err, ferr, det)


def projected_gradient_step(plan: StepPlan, update: np.ndarray) -> np.ndarray:
    """The optax ``update`` (taken on the projected gradient) confined to the tangent
    space of the active constraints."""
    return plan.tangent @ update


def proposed_step(plan: StepPlan, update: np.ndarray, free: np.ndarray, max_step: float):
    """The projected-gradient step plus the restoration step, on the free variables,
    scaled down to at most ``max_step`` in each coordinate: a trust region, as the
    restoration is a Newton step, large where a constraint's gradient is small."""
    s = (projected_gradient_step(plan, update) + plan.restoration) * free
    big = float(np.max(np.abs(s)))
    return s * (max_step / big if big > max_step else 1.0)


def accept_trials(state: OptimiserState, ev: Evaluation):
    """The accepted trials become the iterates: their step plans, the optax step on the
    KKT residual, and the step proposed at each (:func:`proposed_step`). Returns the
    new Iterates and the plans (None where not accepted)."""
    problem, settings = state.setup.problem, state.setup.settings
    it, tr, pr, ok = state.iterates, state.trials, ev.probe, ev.accepted
    free, n = problem.free, len(ok)
    plans: list[StepPlan | None] = [None] * n
    resid = np.zeros((n, len(free)))
    for i in np.flatnonzero(ok):
        plans[i] = plan_step(problem, settings, tr.x[i], pr.values[i], pr.jac[i], ev.g[i])
        resid[i] = plans[i].projected_gradient
    x = np.where(ok[:, None], tr.x, it.x)
    up, optax_state = state.setup.update(
        jnp.asarray(resid), it.optax, jnp.asarray(x), jnp.asarray(ok)
    )
    up = np.asarray(up)
    step = it.step.copy()
    for i in np.flatnonzero(ok):
        step[i] = proposed_step(plans[i], up[i], free, settings.max_step)
    iterates = Iterates(
        x=x,
        has=it.has | ok,
        z=np.where(ok[:, None], pr.z, it.z),
        dz_dx=np.where(ok[:, None, None], pr.dz * problem.span * free, it.dz_dx),
        floquet=np.where(ok, pr.values[:, 1], it.floquet),
        dfloquet_dx=np.where(ok[:, None], pr.jac[:, 1, :] * problem.span * free, it.dfloquet_dx),
        fold=np.where(ok, ev.fold, it.fold),
        step=step,
        optax=optax_state,
    )
    return iterates, plans


def record(state: OptimiserState, ev: Evaluation, plans) -> OptimiserState:
    """The iteration's history rows (running starts), the counts and the best rows."""
    k, counts = state.iteration, state.counts.copy()
    best_rows, last_rows = list(state.best_rows), list(state.last_rows)
    best, best_start, best_plan = state.best, state.best_start, state.best_plan
    rows = []
    for i in np.flatnonzero(state.status == Result.RUNNING):
        ok = ev.accepted[i]
        errors = (state.trials.fraction[i], ev.branch_error[i], ev.floquet_error[i])
        args = (ev.reasons[i], ev.theta[i], ev.probe, i, ev.g[i], plans[i], *errors)
        row = iterate_row(i, k, ok, *args, variables=state.setup.problem.variables)
        rows.append(row)
        counts[i, 0] += 1
        counts[i, 1 if ok else 2] += 1
        if ok:
            last_rows[i] = row
            if row.feasible and (best_rows[i] is None or row.speed > best_rows[i].speed):
                best_rows[i] = row
            if row.feasible and (best is None or row.speed > best.speed):
                best, best_start, best_plan = row, int(i), plans[i]
    return state._replace(
        counts=counts,
        log=(tuple(rows), state.log),
        rows=tuple(rows),
        best_rows=tuple(best_rows),
        last_rows=tuple(last_rows),
        best=best,
        best_start=best_start,
        best_plan=best_plan,
    )


def halve_step(fraction: float, halvings: int, accepted: bool) -> tuple[float, int]:
    """The step fraction and the count of consecutive rejections after a trial: the
    full step after an accepted trial, half the last one after a rejected trial (the
    next trial lies halfway toward the accepted iterate)."""
    return (1.0, 0) if accepted else (fraction * 0.5, halvings + 1)


def at_edge(state: OptimiserState, i: int, accepted: bool) -> bool:
    """Whether start ``i``'s trial, accepted after rejected ones, moved less than
    ``edge_tol`` from the iterate before it: the last rejected trial lay at twice that
    step, so an edge of the usable designs (unstable, no gait, another branch) is within
    ``edge_tol`` ahead, where the next full step would land again (``Result.AT_EDGE``)."""
    it, tr = state.iterates, state.trials
    if not (accepted and tr.halvings[i] > 0 and it.has[i]):
        return False
    return float(np.max(np.abs(tr.x[i] - it.x[i]))) < state.setup.settings.edge_tol


def continue_from_donor(state: OptimiserState, iterates: Iterates, i: int, donors, halvings):
    """The next trial of start ``i``, which has no gait yet: the same design warm from
    the nearest start that has one (its donor), then halfway toward the donor, and so
    on. Updates ``donors`` and ``halvings`` (copies) in place; returns the trial's
    ``(x, guess)``, or None when the start has no gait to continue from (``no gait``)."""
    trial = state.trials.x[i]
    if donors.index[i] < 0:
        have = np.flatnonzero(iterates.has)
        if have.size == 0:
            return None
        d = have[np.argmin(np.max(np.abs(iterates.x[have] - trial), axis=1))]
        donors.index[i] = d
        donors.x[i], donors.z[i], donors.dz_dx[i] = iterates.x[d], iterates.z[d], iterates.dz_dx[d]
        donors.fold[i] = iterates.fold[d]
        target = trial
    else:
        halvings[i] += 1
        if halvings[i] > state.setup.settings.max_halvings:
            return None
        target = donors.x[i] + 0.5 * (trial - donors.x[i])
    return target, donors.z[i] + donors.dz_dx[i] @ (target - donors.x[i])


def next_trials(state: OptimiserState, iterates: Iterates, accepted: np.ndarray):
    """Each running start's next trial: the accepted iterate plus the (halved) proposed
    step, projected onto the box, warm from the tangent's prediction; a start stops when
    converged (``patience`` accepted steps below ``xtol``), at an edge (:func:`at_edge`)
    or stalled (more than ``max_halvings`` rejections in a row). Returns the new Trials,
    Donors and status."""
    settings, tr = state.setup.settings, state.trials
    x, guess, fraction = tr.x.copy(), tr.guess.copy(), tr.fraction.copy()
    halvings, small, status = tr.halvings.copy(), tr.small.copy(), state.status.copy()
    donors = Donors(*(a.copy() for a in state.donors))
    for i in np.flatnonzero(state.status == Result.RUNNING):
        if not iterates.has[i]:
            nxt = continue_from_donor(state, iterates, i, donors, halvings)
            if nxt is None:
                status[i] = Result.NO_GAIT
            else:
                x[i], guess[i] = nxt
            continue
        edge = at_edge(state, i, accepted[i])
        fraction[i], halvings[i] = halve_step(fraction[i], halvings[i], accepted[i])
        target = np.clip(iterates.x[i] + fraction[i] * iterates.step[i], 0.0, 1.0)
        moved = float(np.max(np.abs(target - iterates.x[i])))
        small[i] = small[i] + 1 if (accepted[i] and moved < settings.xtol) else 0
        if small[i] >= settings.patience:
            status[i] = Result.CONVERGED
        elif edge:
            status[i] = Result.AT_EDGE
        elif halvings[i] > settings.max_halvings:
            status[i] = Result.STALLED
        x[i] = target
        guess[i] = iterates.z[i] + iterates.dz_dx[i] @ (target - iterates.x[i])
    trials = Trials(x, guess, np.zeros(len(x), bool), fraction, halvings, small)
    return trials, donors, status


def step(state: OptimiserState) -> OptimiserState:
    """One iteration: evaluate every running start's trial in one batched call, accept
    or reject each, record the rows, and plan the next trials.

    Args:
        state: the :class:`OptimiserState` (unchanged: nothing is changed in place).

    Returns:
        The state after the iteration.
    """
    ev = evaluate_trials(state)
    iterates, plans = accept_trials(state, ev)
    state = record(state, ev, plans)
    trials, donors, status = next_trials(state, iterates, ev.accepted)
    return state._replace(
        iteration=state.iteration + 1,
        status=status,
        iterates=iterates,
        trials=trials,
        donors=donors,
    )


# -- the driver -------------------------------------------------------------------------


def finished(state: OptimiserState) -> bool:
    """Whether the run is over: every start has stopped, or ``settings.steps``
    iterations ran after the starts'.

    Args:
        state: the :class:`OptimiserState`.

    Returns:
        True when it is over.
    """
    return state.iteration > state.setup.settings.steps or not np.any(
        state.status == Result.RUNNING
    )


def final_result(state: OptimiserState) -> OptimisationResult:
    """The result of a run stopped at ``state`` (starts still running: steps exhausted).

    Args:
        state: the :class:`OptimiserState`.

    Returns:
        The :class:`OptimisationResult` (SI units); with the problem's
        ``min_step_down``, its best the fastest that passes the step-down check.
    """
    setup = state.setup
    status = np.where(state.status == Result.RUNNING, Result.STEPS_EXHAUSTED, state.status)
    per_start = [
        StartResult(
            start=i,
            variables=setup.problem.variables,
            theta0=tuple(float(v) for v in setup.starts[i]),
            status=Result(int(status[i])),
            evaluations=int(state.counts[i, 0]),
            accepted=int(state.counts[i, 1]),
            rejected=int(state.counts[i, 2]),
            best=state.best_rows[i],
            last=state.last_rows[i],
        )
        for i in range(len(status))
    ]
    result = OptimisationResult(
        problem=setup.problem,
        settings=setup.settings,
        starts=setup.starts,
        history=list(state.history),
        per_start=per_start,
        best=state.best,
        best_start=state.best_start,
        best_plan=state.best_plan,
    )
    return result if setup.problem.min_step_down is None else verify_step_down(result)


def optimise(
    problem: DesignProblem,
    starts,
    settings: OptimiserSettings = DEFAULT_SETTINGS,
    probe: ProbeFn | None = None,
    optimizer: optax.GradientTransformation | None = None,
    callback: Callable[[int, list[Iterate], Iterate | None], None] | None = None,
) -> OptimisationResult:
    """Maximise speed from every design of ``starts`` at once.

    Every iteration is one batched evaluation (``probe``): the starts themselves first,
    then one trial per start and iteration, for ``settings.steps`` iterations or until
    every start has converged or stopped.

    Args:
        problem: the design problem.
        starts: the starts (n, d) [SI].
        settings: the optimiser's settings.
        probe: the evaluation of a batch; default: the running model,
            :func:`inerjax.design.model_probe`, the gait engine's one compiled program.
        optimizer: the optax transformation; by default :func:`default_optimizer`.
        callback: called as ``callback(iteration, rows, best)`` after each iteration
            with that iteration's history rows and the best feasible iterate so far.

    Returns:
        The :class:`OptimisationResult` (:func:`final_result`).

    Raises:
        ValueError: as :func:`init`.
    """
    state = init(problem, starts, settings, probe, optimizer)
    while not finished(state):
        state = step(state)
        if callback is not None:
            callback(state.iteration - 1, list(state.rows), state.best)
    return final_result(state)
