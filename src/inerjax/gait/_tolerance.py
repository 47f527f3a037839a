"""Disturbance tolerances of a gait, from batched nonlinear rollouts.

Disturbances are those of :func:`inerjax.robot.step_map`, ``w = [dh, dv]``: a step
down ``dh`` [m] at the disturbed step's touch-down and a push ``dv`` [m/s] of the hip
along the slope at its lift-off.

**Tolerance**: the largest size ``h`` on a grid such that every disturbance of size
``0 < h' <= h`` is survived, by rollouts of all the sizes (``ROLLOUT_BATCH`` a call,
one program for any grid): the disturbed step from ``z*`` and ``steps`` undisturbed
steps. Survived: no step fails and ``|z - z*|`` (2-norm) after the last step is
smaller than right after the disturbed step. Survival need not be monotonic in ``h``.

A design whose ``z*`` is not a fixed point, or whose step fails there, reports why
(its :class:`~inerjax.results.Result`), not NaN.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from inerjax import robot, runs
from inerjax.results import Result
from inerjax.robot import Params, Settings, require_float64, require_one_design

from . import _batches as batches
from . import _exported as exported
from ._engine import params_matrix

#: The gait indicators, from the step map's StepInfo.
INDICATORS = ("step_length", "step_time")

#: Tolerance kinds: the direction of ``w`` and the default grid spacing.
TOLERANCE_KINDS = {
    "step_down": ((1.0, 0.0), 2e-3),  # dh > 0 [m]
    "step_up": ((-1.0, 0.0), 2e-3),  # dh < 0, sizes given as |dh| [m]
    "push": ((0.0, 1.0), 0.02),  # dv > 0, forward (downhill) [m/s]
}
#: The largest step down a tolerance check of a design (``inerjax optimise
#: --min-step-down``, ``inerjax pareto --step-down-max``) searches to [m]: above it a
#: check rolls out more than 500 sizes of the 2 mm grid (about 10 minutes a design on
#: this machine) for a drop longer than the leg (l0 = 0.8 m).
MAX_STEP_DOWN = 1.0


def _indicators(info: robot.StepInfo) -> jax.Array:
    return jnp.stack([getattr(info, n) for n in INDICATORS])


def _one_design(params: Params, z_star) -> jax.Array:
    """``z_star`` as a step state, after checking that ``params`` is one design (these
    functions take one; ``jax.vmap`` them, or call them per design, for a batch)."""
    require_one_design(params)
    z = jnp.asarray(z_star, jnp.result_type(float))
    if z.shape != (6,):
        raise ValueError(f"z_star must be a step state of shape (6,), got {z.shape}")
    return z


# -- disturbance tolerance by batched rollouts --------------------------------------------


class Rollouts(NamedTuple):
    """Nonlinear rollouts from ``z*``, one a disturbance ``ws[m]``: the disturbed step
    (index 0) and ``steps`` undisturbed ones. Leading axis: the disturbances."""

    outcome: jax.Array  # Result.SURVIVED, STEP_FAILURE or NOT_RECOVERED
    step_status: jax.Array  # the first failed step's status (a step map Result), or OK
    failed_step: jax.Array  # its index (0 the disturbed step), -1 if none failed
    distance: jax.Array  # (steps + 1,) |z - z*| after each step (NaN after a failure)
    indicators: jax.Array  # (steps + 1, 2) INDICATORS of each step (NaN after a failure)


def _rollout(p: Params, z_star, w, steps: int, settings: Settings):
    """One disturbed rollout from ``z*``: the robot's rollout primitive with ``w`` on
    its first step (the later steps get w = 0, the undisturbed map to round-off)."""
    alive = jnp.ones((), bool)
    z_last, _, states, info = robot.scan_steps(z_star, alive, z_star, p, steps + 1, settings, w)
    ok = info.status == Result.OK  # a skipped step is NOT_RUN
    nan = jnp.asarray(jnp.nan, z_star.dtype)
    z_next = jnp.concatenate([states[1:], z_last[None]])
    dist = jnp.where(ok, jnp.linalg.norm(z_next - z_star, axis=-1), nan)
    ind = jnp.where(ok[:, None], jax.vmap(_indicators)(info), nan)
    step_status, failed_step = robot.first_failure(info)
    outcome = jnp.where(
        failed_step >= 0,
        Result.STEP_FAILURE,
        jnp.where(dist[-1] < dist[0], Result.SURVIVED, Result.NOT_RECOVERED),
    )
    return Rollouts(
        outcome=outcome.astype(jnp.int32),
        step_status=step_status.astype(jnp.int32),
        failed_step=failed_step.astype(jnp.int32),
        distance=dist,
        indicators=ind,
    )


def _batched_rollouts(p, z_star, ws, steps, settings):
    return jax.vmap(lambda w: _rollout(p, z_star, w, steps, settings))(ws)


_ROLLOUTS_TREE = jax.tree.structure(Rollouts(*[0] * 5))


def _rollout_batch(params: Params, z, ws, steps: int, settings: Settings) -> Rollouts:
    """The compiled rollout program on one batch of ``ws`` (the design's Params as a
    vector): its traced form kept on disk beside the gait engine's where a cache is set
    (``_exported.program``), so that a new process does not trace it again."""
    vector = params_matrix(params)[0]  # on the host, as the engine's rows
    name = f"rollouts-{steps}-{exported.settings_tag(settings)}"
    fn = lambda v, z, ws: _batched_rollouts(Params.from_vector(v), z, ws, steps, settings)
    return exported.program(name, fn, _ROLLOUTS_TREE, vector, z, ws)(vector, z, ws)


#: Disturbances a call of the compiled rollout program: any number runs as calls of it
#: (the last padded with undisturbed rollouts, dropped): one program a (steps, settings).
#: 13: the default grids (51 sizes and the undisturbed rollout, 52 = 4 x 13) fill every
#: batch, and on this 2-core machine a rollout costs as little as at 16 and a quarter
#: less than at 8 (a vmapped member costs little beside the batch's loops; at 26 more
#: again): ``benchmarks/rollout_batch.py``.
ROLLOUT_BATCH = 13


@runs.memoised("rollouts")
def rollouts(
    params: Params,
    z_star: jax.Array,
    ws: jax.Array,
    steps: int = 200,
    settings: Settings = Settings(),
) -> Rollouts:
    """Disturbed rollouts from ``z_star``, one per row ``[dh, dv]`` of ``ws``,
    ``ROLLOUT_BATCH`` of them a call of one ``vmap`` (on ``batches.THREADS`` threads);
    compiled once per ``(steps, settings)``.

    Args:
        params: one design (scalar leaves, SI units).
        z_star: its gait's fixed point (6,) [rad, rad, m, rad/s, rad/s, m/s].
        ws: the disturbances (n, 2), n >= 1: a step down ``dh`` [m] and a push ``dv``
            [m/s] of the first step each.
        steps: the undisturbed steps after the disturbed one.
        settings: the step map's integration settings.

    Returns:
        The :class:`Rollouts`, leading axis n: each one's outcome (a Result: SURVIVED,
        STEP_FAILURE or NOT_RECOVERED), its failing step and that step's status, and
        ``|z - z*|`` and the indicators after each step.

    Raises:
        ValueError: for ``ws`` not of shape (n, 2), or a batch of designs.
    """
    require_float64()
    ws = jnp.asarray(ws, jnp.result_type(float))
    if ws.ndim != 2 or ws.shape[1] != 2 or ws.shape[0] == 0:
        raise ValueError(f"ws must have shape (n, 2) with n >= 1, got {ws.shape}")
    n, size = ws.shape[0], ROLLOUT_BATCH
    ws = jnp.concatenate([ws, jnp.zeros((-n % size, 2), ws.dtype)])
    z = _one_design(params, z_star)

    def call(i: int) -> Rollouts:  # one batch, waited for (its thread runs it)
        out = _rollout_batch(params, z, ws[i : i + size], steps, settings)
        return jax.block_until_ready(out)

    parts = batches.in_threads(call, range(0, ws.shape[0], size))
    return jax.tree.map(lambda *a: jnp.concatenate(a)[:n], *parts)


class Tolerance(NamedTuple):
    """The disturbance tolerance of one design for one kind (``TOLERANCE_KINDS``).

    ``tolerance`` is the largest grid size up to which every size is survived (0.0 if
    the smallest is not; ``None`` where ``status`` is not Result.OK); ``first_failure`` the
    smallest size not survived (``None`` if every size up to ``max_size`` is) and
    ``failure_reason`` why. ``sizes`` and ``rollouts`` hold the whole grid (size 0,
    the undisturbed rollout, first)."""

    kind: str
    status: Result
    tolerance: float | None
    first_failure: float | None
    failure_reason: str | None
    sizes: np.ndarray
    rollouts: Rollouts

    @property
    def reason(self) -> str:
        """The status's message (``"ok"``, or why there is no tolerance)."""
        return self.status.message


def _outcome_name(r: Rollouts, m: int) -> str:
    outcome = int(r.outcome[m])
    if outcome == Result.STEP_FAILURE:
        return (
            f"step failure ({Result.message_of(r.step_status[m])}) "
            f"at step {int(r.failed_step[m])} (0: the disturbed step)"
        )
    return Result.message_of(outcome)


def _until_failure(params, z, ws, sizes, steps, settings):
    """The rollouts of :func:`tolerance` ``(until_failure=True)`` and the sizes they cover."""
    size = ROLLOUT_BATCH * batches.THREADS
    parts = []
    for start in range(0, len(sizes), size):
        part = jax.tree.map(
            np.asarray, rollouts(params, z, ws[start : start + size], steps, settings)
        )
        parts.append(part)
        undisturbed_fails = start == 0 and int(part.failed_step[0]) == 0
        disturbed = part.outcome[1:] if start == 0 else part.outcome
        if undisturbed_fails or np.any(disturbed != Result.SURVIVED):
            break
    r = jax.tree.map(lambda *a: np.concatenate(a), *parts)
    return r, sizes[: len(r.outcome)]


def tolerance(
    params: Params,
    z_star: jax.Array,
    kind: str,
    step: float | None = None,
    max_size: float = 0.1,
    steps: int = 200,
    settings: Settings = Settings(),
    *,
    tol: float = 1e-8,
    until_failure: bool = False,
) -> Tolerance:
    """The tolerance of the gait ``z_star`` of ``params`` to disturbances of ``kind``,
    on the grid ``step, 2 step, ..., max_size``. Every size is rolled out (survival need
    not be monotonic); see the module docstring for "survived". An unstable gait is
    rolled out as any other (its small disturbances do not recover). One compiled
    program per ``(steps, settings)``, shared by the kinds and grids.

    Args:
        params: one design (scalar leaves, SI units).
        z_star: its fixed point (6,) [rad, m, rad/s, m/s].
        kind: "step_down", "step_up" [m] or "push" [m/s], forward.
        step: the grid's spacing, in the kind's units (default: 2 mm, 0.02 m/s).
        max_size: the grid's largest size, in the kind's units.
        steps: the undisturbed steps after the disturbed one, >= 1.
        settings: the step map's integration settings.
        tol: the largest ``|P(z*) - z*|`` (2-norm, from the undisturbed member) of a
            fixed point.
        until_failure: roll the sizes out in increasing slices (``ROLLOUT_BATCH`` a
            thread) and stop after the slice with the first size not survived: the same
            ``tolerance``, ``first_failure`` and ``failure_reason`` (each member's
            rollout is the same to the bit), with ``sizes`` and ``rollouts`` only the
            sizes rolled out. The front's checks use it; a full grid shows every size.

    Returns:
        The :class:`Tolerance` (sizes in the kind's units); its status is
        ``Result.NOT_A_FIXED_POINT`` where ``z_star`` is not finite or
        ``|P(z*) - z*| > tol``, ``Result.FAILS_AT_FIXED_POINT`` where the step from it
        fails.

    Raises:
        ValueError: for an unknown ``kind``, ``steps < 1`` (no recovery can be seen in
            no steps), a ``step`` or ``max_size`` that is not finite or not
            ``0 < step <= max_size``, or a ``params`` that is not one design.
    """
    require_one_design(params)
    if kind not in TOLERANCE_KINDS:
        raise ValueError(f"unknown disturbance kind {kind!r}; choose from {tuple(TOLERANCE_KINDS)}")
    direction, default_step = TOLERANCE_KINDS[kind]
    step = default_step if step is None else float(step)
    max_size = float(max_size)
    if not (math.isfinite(step) and math.isfinite(max_size)):
        raise ValueError(f"step and max_size must be finite, got step={step}, max_size={max_size}")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(
            f"steps (undisturbed steps after the disturbed one) must be >= 1, got {steps!r}"
        )
    n = int(np.floor(max_size / step + 1e-9)) if step > 0 else 0
    if not (step > 0 and n >= 1):
        raise ValueError(f"need 0 < step <= max_size, got step={step}, max_size={max_size}")
    sizes = np.round(step * np.arange(n + 1), 12)  # 0.036, not 0.036000000000000004
    z = np.asarray(z_star, float)
    if z.shape != (6,) or not np.all(np.isfinite(z)):
        empty = Rollouts(*(np.zeros(0),) * 5)
        return Tolerance(kind, Result.NOT_A_FIXED_POINT, None, None, None, sizes, empty)
    ws = sizes[:, None] * np.asarray(direction)
    if until_failure:
        r, sizes = _until_failure(params, z, ws, sizes, steps, settings)
    else:
        r = jax.tree.map(np.asarray, rollouts(params, z, ws, steps, settings))
    # Member 0 is undisturbed: its first step checks z_star (residual and status).
    if int(r.failed_step[0]) == 0:
        return Tolerance(kind, Result.FAILS_AT_FIXED_POINT, None, None, None, sizes, r)
    if not float(r.distance[0, 0]) <= tol:
        return Tolerance(kind, Result.NOT_A_FIXED_POINT, None, None, None, sizes, r)
    survived = r.outcome[1:] == Result.SURVIVED
    if survived.all():
        return Tolerance(kind, Result.OK, float(sizes[-1]), None, None, sizes, r)
    m = int(np.argmin(survived)) + 1
    return Tolerance(
        kind,
        Result.OK,
        float(sizes[m - 1]),
        float(sizes[m]),
        _outcome_name(r, m),
        sizes,
        r,
    )
