"""Rollouts of the running robot: many steps of the step map from an initial state, and
the time history of a step for figures.

:func:`simulate` iterates :func:`inerjax.robot.step_map` by calls of one jitted
``lax.scan`` of ``SCAN_STEPS`` steps (the paper's Section V runs 150 steps from
:func:`inerjax.robot.initial_state`). Once a step fails, the later steps are not run: a
``lax.cond`` skips them and marks them ``NOT_RUN``, and the steps before are kept; a
``progress`` callback is told the steps done as they are. :func:`step_trajectory`
re-integrates one step's stance and flight on a fine grid of equal Runge-Kutta steps, with the phase times and the leg target alpha
found by the step map, so its end points are the step map's lift-off and touch-down
states. All of it needs float64 (:func:`inerjax.robot.require_float64`).

Everything here is a pure function of ``(state, params)``; ``samples`` and ``Settings``
are static (changing them recompiles), parameter values and the number of steps are
not.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from inerjax import runs
from inerjax.results import Result

from ._hybrid import (
    StepInfo,
    flight_field,
    ground_force,
    initial_state,
    stance_field,
    step_map,
)
from ._integrate import rk_step
from ._model import hip_position
from ._params import Params, Settings, require_float64

__all__ = [
    "Rollout",
    "StepTrajectory",
    "rollout_trajectory",
    "scan_steps",
    "simulate",
    "step_trajectory",
]


class Rollout(NamedTuple):
    """``steps`` steps of the step map from ``states[0]``.

    ``states[k]`` is the post-impact state z before step ``k`` (0-based) and
    ``states[steps]`` the state after the last; ``info`` is :class:`StepInfo` stacked
    over the steps. A failed step has NaN numbers and its failure code in
    ``info.status``; the steps after it have status ``Result.NOT_RUN`` and NaN states.
    """

    states: jax.Array  # (steps + 1, 6)
    info: StepInfo  # each field (steps, ...)
    completed: jax.Array  # number of steps that ended OK (the steps before the first failure)
    status: jax.Array  # the first failure's code, or Result.OK


def _not_run_info(info_shape: StepInfo) -> StepInfo:
    def fill(s):
        if jnp.issubdtype(s.dtype, jnp.integer):
            return jnp.full(s.shape, Result.NOT_RUN, s.dtype)
        return jnp.full(s.shape, jnp.nan, s.dtype)

    return jax.tree.map(fill, info_shape)


def scan_steps(z_start, alive, z_ref, p: Params, steps: int, settings: Settings, w=None):
    """The rollout primitive: ``steps`` steps of the step map in one ``lax.scan``, from
    ``z_start`` (``alive``: no step has failed yet). After a failure the steps are
    skipped (status ``Result.NOT_RUN``, NaN states); ``z_ref`` is a good state fed to
    a skipped step (under ``vmap`` ``lax.cond`` runs both branches, and a step from
    NaN would integrate to the phase timeout). ``w``: the disturbance ``[dh, dv]`` of
    the first step (``step_map``'s), the later steps get ``w = 0``; ``None`` is the
    undisturbed program. :func:`simulate` and the disturbance tolerances
    (:func:`inerjax.gait.rollouts`) both run it.

    Args:
        z_start: the post-impact state to start from (6,) [rad, m, rad/s, m/s].
        alive: a bool scalar, whether no step has failed yet (``False``: all skipped).
        z_ref: a good post-impact state (6,), fed to the skipped steps.
        p: one design (scalar leaves, SI units).
        steps: the number of steps (static: a new value recompiles).
        settings: the step map's integration settings.
        w: the first step's disturbance ``[dh, dv]`` (2,) [m, m/s], or ``None``.

    Returns:
        ``(z_last, alive, states, info)``: the state after the last step (NaN after a
        failure), whether every step ended OK, the state before each step
        ``(steps, 6)`` and each step's :class:`StepInfo` (each field ``(steps, ...)``).
    """
    info_shape = jax.eval_shape(lambda z: step_map(z, p, settings)[1], z_ref)

    def skip(z, k):
        return jnp.full_like(z, jnp.nan), _not_run_info(info_shape)

    def run(z, k):
        if w is None:
            return step_map(z, p, settings)
        return step_map(z, p, settings, w=jnp.where(k == 0, w, jnp.zeros_like(w)))

    def body(carry, k):
        z, alive = carry
        z_in = jnp.where(alive, z, z_ref)
        z_next, info = jax.lax.cond(alive, run, skip, z_in, k)
        return (z_next, alive & (info.status == Result.OK)), (z, info)

    (z_last, alive), (states, info) = jax.lax.scan(body, (z_start, alive), jnp.arange(steps))
    return z_last, alive, states, info


def first_failure(info: StepInfo) -> tuple[jax.Array, jax.Array]:
    """The first failed step of a rollout (after it :func:`scan_steps` skips the rest).

    Args:
        info: the StepInfo of the rollout's steps (each field ``(steps, ...)``).

    Returns:
        ``(status, index)``: the first failed step's status (a Result, in the status's
        dtype) and its index, or ``Result.OK`` and -1 where every step ended OK.
    """
    failed = info.status != Result.OK
    first = jnp.argmax(failed)
    any_failed = jnp.any(failed)
    status = jnp.where(any_failed, info.status[first], Result.OK).astype(info.status.dtype)
    return status, jnp.where(any_failed, first, -1)


def _as_rollout(states: jax.Array, info: StepInfo) -> Rollout:
    """The Rollout of the states ``(steps + 1, 6)`` and the StepInfo of the steps."""
    return Rollout(
        states=states,
        info=info,
        completed=jnp.sum(info.status == Result.OK),
        status=first_failure(info)[0],
    )


_simulate_chunk = jax.jit(scan_steps, static_argnames=("steps", "settings"))

#: Steps of the one compiled rollout program (a ``lax.scan``): a rollout of any length
#: runs as calls of it, the steps past the requested number dropped (a step costs about
#: 1.5 ms, so a short rollout wastes at most tens of milliseconds), and every length
#: shares one program a ``Settings``.
SCAN_STEPS = 25
#: Steps between progress reports of a long rollout (about 6 s on a 2-core CPU).
PROGRESS_CHUNK = 1000


def _rollout(z0, params, steps: int, settings: Settings, progress=None, chunk=PROGRESS_CHUNK):
    """``steps`` steps as ``ceil(steps / SCAN_STEPS)`` calls of the compiled scan, each
    from the last one's state (the same steps as one scan, so the same results),
    calling ``progress(done, steps)`` once at least ``chunk`` more steps are done and
    at the end."""
    z, alive = z0, jnp.ones((), bool)
    states, infos, reported = [], [], 0
    for k in range(-(-steps // SCAN_STEPS)):
        z, alive, s, info = _simulate_chunk(
            z, alive, z0, params, steps=SCAN_STEPS, settings=settings
        )
        states.append(s)
        infos.append(info)
        done = min((k + 1) * SCAN_STEPS, steps)
        if progress is not None and (done - reported >= chunk or done == steps):
            jax.block_until_ready(z)  # report steps done, not steps dispatched
            progress(done, steps)
            reported = done
    # states[k] is the state before step k, so the state after step `steps` is the next
    # chunk's first (or the last chunk's end).
    all_states = jnp.concatenate([*states, z[None]], axis=0)[: steps + 1]
    info = jax.tree.map(lambda *parts: jnp.concatenate(parts, axis=0)[:steps], *infos)
    return _as_rollout(all_states, info)


def _as_state(z0) -> jax.Array:
    if z0 is None:
        return initial_state()
    z0 = jnp.asarray(z0, dtype=jnp.result_type(float))
    if z0.shape != (6,):
        raise ValueError(f"z0 must have shape (6,), got {z0.shape}")
    return z0


def simulate(
    params: Params,
    steps: int = 150,
    z0: jax.Array | None = None,
    settings: Settings = Settings(),
    *,
    progress: Callable[[int, int], None] | None = None,
    chunk: int = PROGRESS_CHUNK,
) -> Rollout:
    """Run ``steps`` steps of the step map (eqs 13-21) from the post-impact state ``z0``
    (default: the paper's initial state, Section V) with the parameters ``params``.

    Calls of one jitted ``lax.scan`` of ``SCAN_STEPS`` steps, compiled once per
    ``settings``: other lengths, parameter values or initial states do not recompile.
    After the first failed step the rest are skipped (status ``Result.NOT_RUN``). For a
    batch of designs ``jax.vmap(lambda p: simulate(p, steps))``. Differentiable in
    forward mode (``jax.jacfwd``; its compilation takes minutes on a CPU).

    Needs float64.

    Args:
        params: the design (scalar leaves, SI units).
        steps: how many steps to run, >= 1.
        z0: the post-impact state to start from (6,) [rad, m, rad/s, m/s]; by default
            the paper's initial state.
        settings: the step map's integration settings.
        progress: called as ``progress(done, steps)`` each time at least ``chunk`` more
            steps are done, and at the end.
        chunk: steps between progress calls.

    Returns:
        The :class:`Rollout`: the states ``(steps + 1, 6)``, each step's ``StepInfo``
        (status, step length [m], step time [s], ...), the number of steps completed and
        the first failure's status; the steps after a failure are ``NOT_RUN``.
    """
    require_float64()
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    if not isinstance(chunk, int) or isinstance(chunk, bool) or chunk < 1:
        raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
    return _rollout(_as_state(z0), params, steps, settings, progress, chunk)


# -- the time history of a step ------------------------------------------------------------


class StepTrajectory(NamedTuple):
    """The time history of one step on ``2 * samples + 1`` points: the stance on
    ``samples + 1`` equally spaced times from touch-down (just after the impact) to
    lift-off, then the flight on ``samples`` equally spaced times after lift-off up to
    touch-down (just before the impact). SI units: s, rad, m, N.
    """

    t: jax.Array  # (N,) time [s], from the step's start time t0
    q: jax.Array  # (N, 5) [th1, th2, l1, x1, z1]; x1 from the step's foot point x0
    qdot: jax.Array  # (N, 5)
    F_z: jax.Array  # (N,) normal ground force on the foot, eq (13) [N]; 0 in flight
    hip_height: jax.Array  # (N,) hip height above the ground (along the normal) [m]
    stance: jax.Array  # (N,) True in stance, False in flight
    status: jax.Array  # the step's status (after the first sample NaN unless Result.OK)


def _sample(f, y0, t1, samples, args):
    h = t1 / samples

    def body(y, _):
        y = rk_step(f, y, h, args)
        return y, y

    _, ys = jax.lax.scan(body, y0, None, length=samples)
    return ys


def _trajectory(z, p, x0, t0, info, settings, samples):
    if info is None:
        info = step_map(z, p, settings)[1]
    dtype = z.dtype
    stance = jnp.concatenate([z[None], _sample(stance_field, z, info.stance_time, samples, p)])
    y_lo = stance[-1]
    zero2 = jnp.zeros(2, dtype)
    y_f0 = jnp.concatenate([y_lo[:3], zero2, y_lo[3:], zero2])
    flight = _sample(flight_field, y_f0, info.flight_time, samples, (p, info.alpha))

    zeros = jnp.zeros((samples + 1, 2), dtype)
    q = jnp.concatenate([jnp.concatenate([stance[:, :3], zeros], axis=1), flight[:, :5]])
    qdot = jnp.concatenate([jnp.concatenate([stance[:, 3:], zeros], axis=1), flight[:, 5:]])
    q = q.at[:, 3].add(x0)
    F_z = jnp.concatenate(
        [jax.vmap(ground_force, (0, None))(stance, p)[:, 1], jnp.zeros(samples, dtype)]
    )
    frac = jnp.arange(samples + 1, dtype=dtype) / samples
    t = t0 + jnp.concatenate(
        [frac * info.stance_time, info.stance_time + frac[1:] * info.flight_time]
    )
    in_stance = jnp.arange(2 * samples + 1) <= samples
    return StepTrajectory(
        t=t,
        q=q,
        qdot=qdot,
        F_z=F_z,
        hip_height=jax.vmap(hip_position)(q)[:, 1],
        stance=in_stance,
        status=info.status,
    )


_step_trajectory = jax.jit(_trajectory, static_argnames=("settings", "samples"))


def _trajectories(zs, p, x0s, t0s, infos, settings, samples):
    one = lambda z, x0, t0, info: _trajectory(z, p, x0, t0, info, settings, samples)
    return jax.vmap(one)(zs, x0s, t0s, infos)


_rollout_trajectories = jax.jit(_trajectories, static_argnames=("settings", "samples"))


def step_trajectory(
    z: jax.Array,
    params: Params,
    settings: Settings = Settings(),
    samples: int = 200,
    *,
    x0: float | jax.Array = 0.0,
    t0: float | jax.Array = 0.0,
    info: StepInfo | None = None,
) -> StepTrajectory:
    """The time history of the step from the post-impact state ``z``, for figures.

    The step map gives the stance time, the flight time and the leg target alpha
    (eq 21); the stance (foot fixed at the foot point ``x0`` on the slope) and the
    flight are then integrated again with ``samples`` equal Runge-Kutta steps each.
    Times start at ``t0``. If the step failed, the arrays are NaN after their first
    sample (``z`` itself; ``t`` is NaN throughout) and ``status`` says why.

    Args:
        z: the post-impact state (6,) [rad, m, rad/s, m/s].
        params: the design (scalar leaves, SI units).
        settings: the step map's integration settings.
        samples: the Runge-Kutta steps of each phase, an integer >= 1 (static:
            changing it recompiles).
        x0: the foot point along the slope [m], added to ``x1``.
        t0: the step's start time [s].
        info: the step's :class:`StepInfo` from a :class:`Rollout`; it saves running
            the step map again.

    Returns:
        The :class:`StepTrajectory` on ``2 * samples + 1`` points (SI units: s, rad,
        m, N).

    Raises:
        ValueError: for a bad ``samples``.
    """
    require_float64()
    if not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
    dtype = jnp.result_type(float)
    x0, t0 = jnp.asarray(x0, dtype), jnp.asarray(t0, dtype)
    return _step_trajectory(
        jnp.asarray(z, dtype), params, x0, t0, info, settings=settings, samples=samples
    )


def rollout_trajectory(
    rollout: Rollout,
    params: Params,
    first: int = 0,
    count: int | None = None,
    settings: Settings = Settings(),
    samples: int = 200,
) -> StepTrajectory:
    """The time histories of steps ``first, ..., first + count - 1`` (0-based, default
    all from ``first``) of a rollout with ``params``, stacked: each field has a leading
    axis of length ``count``. Times run from the start of the rollout and the foot
    position x1 from the rollout's first foot point (the sums of the earlier steps'
    step times and step lengths). One vmapped, jitted integration of all the steps.

    Args:
        rollout: the :class:`Rollout` (from :func:`simulate`).
        params: the design it was run with (scalar leaves, SI units).
        first: the first step drawn (0-based).
        count: how many steps, >= 1; by default all from ``first``.
        settings: the step map's integration settings.
        samples: the Runge-Kutta steps of each phase, an integer >= 1.

    Returns:
        The :class:`StepTrajectory` of the steps, each field with a leading axis of
        length ``count`` (SI units: s, rad, m, N).

    Raises:
        ValueError: where the steps are not all in the rollout, or for a bad
            ``samples``.
    """
    require_float64()
    n = rollout.info.status.shape[0]
    count = n - first if count is None else count
    if not (0 <= first and count >= 1 and first + count <= n):
        raise ValueError(f"steps {first}..{first + count - 1} are not in a {n}-step rollout")
    if not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
    info = rollout.info
    zero = jnp.zeros(1, info.step_time.dtype)
    t_start = jnp.concatenate([zero, jnp.cumsum(info.step_time)])[first : first + count]
    x_start = jnp.concatenate([zero, jnp.cumsum(info.step_length)])[first : first + count]
    picked = jax.tree.map(lambda a: a[first : first + count], info)
    zs = rollout.states[first : first + count]
    return _rollout_trajectories(
        zs, params, x_start, t_start, picked, settings=settings, samples=samples
    )


# -- steps.csv: one row a step ----------------------------------------------------------------

#: Columns of steps.csv: the StepInfo fields written per step, SI units.
STEP_COLUMNS = {
    "speed": "m/s",
    "step_length": "m",
    "step_time": "s",
    "stance_time": "s",
    "flight_time": "s",
    "theta_td": "rad",
    "theta_lo": "rad",
    "l_td": "m",
    "l_lo": "m",
    "alpha": "rad",
    "max_compression": "m",
    "foot_clearance": "m",
    "dip_depth": "m",
    "impact_loss": "J",
}


def step_rows(info, count: int) -> list[dict[str, Any]]:
    """The first ``count`` steps of a rollout's StepInfo as records (NaN where unknown).

    Args:
        info: a :class:`Rollout`'s :class:`StepInfo` (each field stacked over the steps).
        count: how many steps, at most the rollout's.

    Returns:
        One dict a step: ``step`` (1-based), ``status`` (the :class:`Result`'s message)
        and the ``STEP_COLUMNS`` as floats, in their SI units.
    """
    status = np.asarray(info.status)
    columns = {name: np.asarray(getattr(info, name), float) for name in STEP_COLUMNS}
    return [
        {
            "step": k + 1,
            "status": Result.message_of(status[k]),
            **{name: float(values[k]) for name, values in columns.items()},
        }
        for k in range(count)
    ]


def steps_table(rows: list[dict[str, Any]]):
    """steps.csv: the header and the rows (one a step; repr keeps every digit).

    Args:
        rows: the records of :func:`step_rows`.

    Returns:
        ``(header, rows)``: the column names (``step``, ``status``, the
        ``STEP_COLUMNS``) and a generator of one list a step (the numbers as strings).
    """
    header = ["step", "status", *STEP_COLUMNS]
    cells = lambda r: (runs.csv_cell(float(r[c])) for c in STEP_COLUMNS)  # NaN: empty
    return header, ([r["step"], r["status"], *cells(r)] for r in rows)
