"""The hybrid running cycle: stance, lift-off (eq 13), flight, touch-down and the
impact map (eqs 14-16), composed into the step map.

A step runs from one touch-down, just after its impact, to the next. Its state is
the post-impact ``z = [th1, th2, l1, th1dot, th2dot, l1dot]``: the foot is at rest
on the ground and its position along the slope drops out (each step measures from
its own foot point). Conventions (issue 3):

- stance: the foot is fixed; eq (17) holds the body; lift-off is the first time
  the normal ground force F_z (eq 13) crosses zero from positive to negative;
- flight: lambda = 0; eq (18) swings the leg to alpha, eqs (20)-(21) with L = l0,
  from the touch-down and lift-off postures of the stance just finished;
- touch-down: the foot reaches z1 = 0 moving down, once the guard has been armed
  by the foot rising ``Settings.arm_height`` above the ground. A dip below the
  ground before that deeper than ``Settings.scuff_depth`` is a scuff;
- the impact is inelastic, with the inerter's inertia in M_B;
- a disturbance ``w = [dh, dv]`` of one step (``step_map``'s argument, for the
  robustness measures of ``inerjax.gait``): a step down ``dh`` at touch-down
  and a push ``dv`` at lift-off; ``w = None`` is the undisturbed program.

Where the conventions leave a choice, this module reads them literally and says so:
lift-off needs F_z to have been positive first, so a stance that starts with the
ground pulling (F_z <= 0 just after an impact) is held until F_z has turned positive
and crosses zero again; the dip depth (the lowest foot height before the guard is
armed) is sampled at the integration steps, not located between them; the maximum
compression and the foot clearance are located exactly (zeros of l1dot and z1dot).

Integration: both phases run in one fixed-step 8th-order Runge-Kutta loop
(``Settings.h``, default 2 ms), and each event is located inside its last step by a
safeguarded Newton iteration with an implicit-function derivative (``events``).

Failures are status codes (:class:`inerjax.results.Result`), never exceptions in traced code.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from inerjax.results import Result

from . import _control as control
from . import _model as model
from ._events import integrate_to_event, locate_crossing
from ._integrate import follow, rk_step
from ._params import Params, Settings

#: The paper's initial state (Section V): at rest in stance, th1 = 0.30, l1 = 0.65.
PAPER_INITIAL_STATE = (0.30, 0.0, 0.65, 0.0, 0.0, 0.0)


def initial_state(dtype=None) -> jax.Array:
    """The paper's initial state as a post-impact step state z.

    Args:
        dtype: the array's dtype; by default JAX's default float (float64 with x64).

    Returns:
        ``z`` (6,) [th1, th2, l1, th1dot, th2dot, l1dot] = ``PAPER_INITIAL_STATE``
        (0.30 rad, 0 rad, 0.65 m, at rest) [rad, m, rad/s, m/s].
    """
    return jnp.asarray(PAPER_INITIAL_STATE, dtype=dtype or jnp.result_type(float))


class StepInfo(NamedTuple):
    """Diagnostics of one step (SI units: s, m, rad, J)."""

    status: jax.Array
    stance_time: jax.Array
    flight_time: jax.Array
    step_time: jax.Array
    step_length: jax.Array  # foot displacement along the slope
    speed: jax.Array  # step_length / step_time
    theta_td: jax.Array
    l_td: jax.Array
    theta_lo: jax.Array
    l_lo: jax.Array
    alpha: jax.Array
    max_compression: jax.Array  # l0 - min l1 over the stance
    foot_clearance: jax.Array  # max z1 over the flight
    dip_depth: jax.Array  # how far the foot dipped below the ground before arming
    impact_loss: jax.Array  # kinetic energy lost in the touch-down impact
    liftoff_state: jax.Array  # stance state [th1, th2, l1, rates] at lift-off
    touchdown_state: jax.Array  # flight state [q, qdot] just before impact


STANCE, FLIGHT = 0, 1


class PhaseArgs(NamedTuple):
    """What the vector field and the events of a phase see besides the state."""

    p: Params
    alpha: jax.Array  # flight's target leg angle, eq (21)
    phase: jax.Array  # STANCE or FLIGHT (traced: one compiled field serves both)


def phase_field(y: jax.Array, args: PhaseArgs) -> jax.Array:
    """d/dt [q, qdot] in either phase, with that phase's controller (eq 17 or 18)."""
    q, qd = y[:5], y[5:]
    stance = args.phase == STANCE
    u1 = jnp.where(
        stance,
        control.stance_torque(q, qd, args.p),
        control.flight_torque(q, qd, args.alpha, args.p),
    )
    qdd, _ = model.acceleration(q, qd, u1, args.p, stance)
    return jnp.concatenate([qd, qdd])


def _full_state(y6: jax.Array) -> jax.Array:
    """A stance state [th1, th2, l1, rates] as [q, qdot] with the foot at rest at 0."""
    zero2 = jnp.zeros(2, y6.dtype)
    return jnp.concatenate([y6[:3], zero2, y6[3:], zero2])


def stance_field(y: jax.Array, p: Params) -> jax.Array:
    """The stance vector field on [th1, th2, l1, th1dot, th2dot, l1dot] (foot fixed)."""
    f = phase_field(_full_state(y), PhaseArgs(p, jnp.zeros_like(y[0]), STANCE))
    return jnp.concatenate([f[:3], f[5:8]])


def flight_field(y: jax.Array, args) -> jax.Array:
    """The flight vector field on [q, qdot]; ``args = (params, alpha)``."""
    p, alpha = args
    return phase_field(y, PhaseArgs(p, alpha, FLIGHT))


def _normal_force(y: jax.Array, p: Params) -> jax.Array:
    q, qd = y[:5], y[5:]
    u1 = control.stance_torque(q, qd, p)
    return model.acceleration(q, qd, u1, p, jnp.asarray(True))[1]


def ground_force(y: jax.Array, p: Params) -> jax.Array:
    """[F_x, F_z], the ground force on the foot in stance (eq 6) [N], from a stance
    state [th1, th2, l1, rates]."""
    return _normal_force(_full_state(y), p)


def liftoff_event(y: jax.Array, p: Params) -> jax.Array:
    """F_z, eq (13): lift-off where it crosses zero downward."""
    return ground_force(y, p)[1]


def touchdown_event(y: jax.Array, args) -> jax.Array:
    """z1: touch-down where the foot reaches the ground moving down."""
    return y[4]


def _event(y: jax.Array, args: PhaseArgs) -> jax.Array:
    # Stance ends where F_z crosses zero downward, flight where z1 does.
    return jnp.where(args.phase == STANCE, _normal_force(y, args.p)[1], y[4])


def _extremum_value(y: jax.Array, args: PhaseArgs) -> jax.Array:
    # The tracked extremum: the shortest leg in stance, the highest foot in flight.
    return jnp.where(args.phase == STANCE, y[2], -y[4])


def _extremum_event(y: jax.Array, args: PhaseArgs) -> jax.Array:
    # Minus the rate of ``_extremum_value``: it crosses zero downward at a minimum.
    return jnp.where(args.phase == STANCE, -y[7], y[9])


def _disturbed_event(dh: jax.Array):
    # As ``_event``, but the flight ends on the new level, where z1 = -dh.
    def event(y: jax.Array, args: PhaseArgs) -> jax.Array:
        return jnp.where(args.phase == STANCE, _normal_force(y, args.p)[1], y[4] + dh)

    return event


def _failure(settings: Settings, dh: jax.Array | None = None):
    # ``dh`` (a disturbed step, see ``step_map``): the flight's event is z1 + dh, so
    # its pre-arm minimum starts at min(dh, 0); the scuff level and the fall check are
    # shifted to match. ``None`` is the undisturbed program, unchanged.
    scuff_level = (
        -settings.scuff_depth if dh is None else jnp.minimum(dh, 0.0) - settings.scuff_depth
    )

    def failure(y, pre_arm_min, args: PhaseArgs):
        hip = y[4] + y[2] * jnp.cos(y[0])
        if dh is not None:
            hip = hip + jnp.where(args.phase == FLIGHT, dh, 0.0)
        scuff = (args.phase == FLIGHT) & (pre_arm_min < scuff_level)
        code = jnp.where(scuff, Result.SCUFF, Result.OK)
        code = jnp.where(y[2] < settings.collapse_length * args.p.l0, Result.COLLAPSE, code)
        return jnp.where(hip < settings.fall_height * args.p.l0, Result.FALL, code)

    return failure


def impact_map(q: jax.Array, qd_minus: jax.Array, p: Params) -> tuple[jax.Array, jax.Array]:
    """Post-impact velocity (eq 16) and impulse lambda_I (eq 15) with M_B.

    J_I selects the foot velocity (eq 14), so ``M_B^-1 J_I^T`` is two columns of
    M_B^-1 and ``X_I`` their foot rows.

    Args:
        q: the configuration at touch-down ``[th1, th2, l1, x1, z1]`` (5,), in rad and m.
        qd_minus: the velocities just before the impact (5,) [rad/s, m/s].
        p: one design (scalar leaves, SI units).

    Returns:
        ``(qd_plus, impulse)``: the velocities just after the impact (5,) [rad/s, m/s]
        (the foot's, ``qd_plus[3:]``, zero) and the ground's impulse on the foot
        ``lambda_I`` (2,) [N s].
    """
    mb = model.mass_matrix_B(q, p)
    eye = jnp.eye(5, dtype=qd_minus.dtype)
    minv_jt = jnp.stack([model.solve_spd(mb, eye[3]), model.solve_spd(mb, eye[4])], axis=1)
    x_i = minv_jt[3:, :]
    impulse = -model.solve_spd(x_i, qd_minus[3:])
    return qd_minus + minv_jt @ impulse, impulse


# -- the step map ---------------------------------------------------------------------


class _Cycle(NamedTuple):
    y: jax.Array  # [q, qdot] at the end of the phases run so far
    status: jax.Array
    alpha: jax.Array
    times: jax.Array  # duration of each phase
    extremum: jax.Array  # the tracked extremum of each phase (NaN where none)
    pre_arm_min: jax.Array  # per phase
    events: jax.Array  # [q, qdot] at each phase's event
    phase_status: jax.Array  # status after each phase


def _run_phase(i, c: _Cycle, z, p: Params, settings: Settings, w=None) -> _Cycle:
    """Integrate phase ``i`` (STANCE or FLIGHT) from ``c.y`` to its event; ``w`` the
    disturbance ``[dh, dv]`` of ``step_map`` (``None``: the undisturbed program)."""
    h, it = settings.h, settings.event_iterations
    args = PhaseArgs(p, c.alpha, i)
    stance = i == STANCE
    # Python branches: with w = None the traced program is the undisturbed one.
    event = _event if w is None else _disturbed_event(w[0])
    # The push at lift-off: the flight starts with x1dot (y[8]) raised by dv.
    y0 = c.y if w is None else c.y.at[8].add(jnp.where(stance, 0.0, w[1]))
    res = integrate_to_event(
        phase_field,
        y0,
        args,
        event=event,
        arm_threshold=jnp.where(stance, 0.0, settings.arm_height),
        failure=_failure(settings, None if w is None else w[0]),
        timeout_status=jnp.where(stance, Result.NO_LIFTOFF, Result.NO_TOUCHDOWN),
        h=h,
        max_steps=settings.max_steps,
        active=c.status == Result.OK,
        extremum=(_extremum_value, _extremum_event),
    )

    # The event and the extremum are located together (one compiled locator).
    def locate(y, bracket, which):
        e = lambda yy, a: jnp.where(which == 0, event(yy, a), _extremum_event(yy, a))
        tau = locate_crossing(phase_field, e, y, h, args, it, bracket)
        return rk_step(phase_field, y, tau, args), tau

    ys = jnp.stack([res.y_before, res.extremum_y])
    brackets = jax.tree_util.tree_map(
        lambda a, b: jnp.stack([a, b]), res.bracket, res.extremum_bracket
    )
    y_at, taus = jax.vmap(locate)(ys, brackets, jnp.arange(2))
    y_event = y_at[0]
    extremum = jnp.where(res.extremum_found, _extremum_value(y_at[1], args), jnp.nan)

    status = jnp.where(c.status == Result.OK, res.status, c.status)
    phase_status = status  # before the alpha check: the phase itself completed or not
    # Eqs (20)-(21) at lift-off: alpha from this stance's touch-down and lift-off postures.
    alpha_new, alpha_ok = control.desired_leg_angle(z[0], z[2], y_event[0], y_event[2], p)
    alpha = jnp.where(stance, alpha_new, c.alpha)
    status = jnp.where(stance & (status == Result.OK) & ~alpha_ok, Result.ALPHA_DOMAIN, status)
    return _Cycle(
        y=y_event,
        status=status.astype(jnp.int32),
        alpha=alpha,
        times=c.times.at[i].set(res.steps.astype(y_event.dtype) * h + taus[0]),
        extremum=c.extremum.at[i].set(extremum),
        pre_arm_min=c.pre_arm_min.at[i].set(res.pre_arm_min),
        events=c.events.at[i].set(y_event),
        phase_status=c.phase_status.at[i].set(phase_status),
    )


def step_map(
    z: jax.Array, p: Params, settings: Settings = Settings(), w: jax.Array | None = None
) -> tuple[jax.Array, StepInfo]:
    """One running step from a post-impact state ``z`` to the next one.

    Pure and jit-able; ``vmap`` over ``z``, ``p`` and ``w`` and ``jacfwd`` work. The
    two phases run in one ``fori_loop`` over the same compiled phase integrator.

    ``w = [dh, dv]`` disturbs this step (``None``, the default, is the undisturbed
    program itself, not ``w = 0`` added in: its results are those of the map without
    ``w`` to the bit). Both enter where the phase changes, and the map is
    differentiable in them (``jacfwd`` in ``w``):

    - ``dh`` [m], a change of ground level at this step's touch-down (``dh > 0`` a
      step down), along the slope normal: the flight ends where the foot reaches
      ``z1 = -dh`` moving down, and the new level is the ground from then on. The
      flight's event is ``z1 + dh``, the foot's height above the new level, armed as
      the undisturbed one is (once it exceeds ``Settings.arm_height``). For a step
      down it starts at ``dh``, so the guard is armed from lift-off: the edge is at
      the lift-off point and the foot is over the new level throughout the flight.
      For a step up the foot must first rise ``arm_height`` above the new level;
      until then it is over the old ground, and a dip more than ``scuff_depth`` below
      that is a scuff (a foot that never clears the step trips). The fall check in
      that flight measures the hip above the new level.
      The impact map (eqs 14-16) sees only ``(th1, l1)`` through ``M_B``, not the foot
      position, and the post-impact state ``z_next`` has no absolute height, so the
      next stance is on the new ground with nothing else changed. The step's outputs
      are those of the actual touch-down (``step_length`` is the foot's displacement
      along the slope to it, ``step_time`` includes the longer or shorter flight);
      ``touchdown_state`` and ``foot_clearance`` keep z1 from the ground left at
      lift-off (``touchdown_state[4] = -dh``), and ``dip_depth`` is measured from it.
    - ``dv`` [m/s], a push of the hip along the slope (``dv > 0`` downhill, the running
      direction) at lift-off, added to the flight's initial velocity. With the hip at
      ``(x1 + l1 sin th1, z1 + l1 cos th1)`` its velocity is
      ``(x1dot + l1dot sin th1 + l1 cos th1 th1dot, z1dot + l1dot cos th1
      - l1 sin th1 th1dot)``. The push changes the first component by ``dv`` and keeps
      the second, the leg's angular rate ``th1dot``, the leg rate ``l1dot`` and the
      body rate ``th2dot``: the only solution is ``x1dot += dv`` (then ``z1dot`` is
      unchanged too). The whole robot is set moving along the slope by ``dv``, foot
      and hip alike: a generalised impulse ``M_B dv e_x1``, whose slope-parallel
      momentum is ``(m1 + m2) dv``. ``info.liftoff_state`` is the stance's lift-off
      state, before the push.

    Args:
        z: the post-impact state ``[th1, th2, l1, th1dot, th2dot, l1dot]`` (6,), in
            rad, m, rad/s, m/s; a non-finite one is not integrated
            (``Result.INVALID_STATE``).
        p: one design (scalar leaves, SI units).
        settings: the integration settings and failure thresholds.
        w: the disturbance ``[dh, dv]`` (2,) [m, m/s] of this step, or ``None``.

    Returns:
        ``(z_next, info)``: the next post-impact state (6,) and the :class:`StepInfo`
        (SI units: s, m, rad, J). Where ``info.status`` is not ``Result.OK`` the
        failure is reported by the status and ``z_next`` and the step's numbers are NaN,
        but for the stance's (``theta_lo``, ``l_lo``, ``alpha``, ``max_compression``,
        ``dip_depth``, ``liftoff_state``), kept where the stance itself ended well, and
        ``theta_td``, ``l_td``, which are ``z``'s own.

    Raises:
        ValueError: where ``w`` is not of shape (2,).
    """
    dtype = z.dtype
    if w is not None:
        w = jnp.asarray(w, dtype)
        if w.shape != (2,):
            raise ValueError(f"w must be [dh, dv] of shape (2,), got shape {w.shape}")
    # A non-finite state (a diverged Newton iterate, say) is not integrated at all:
    # it would otherwise run every phase to its time-out and hold a vmap batch.
    finite = jnp.all(jnp.isfinite(z))
    nan2 = jnp.full(2, jnp.nan, dtype)
    # Constant fields start as dependent on z (``follow``): one tracing pass of the loop.
    cycle0 = _Cycle(
        y=_full_state(z),
        status=jnp.where(finite, Result.OK, Result.INVALID_STATE).astype(jnp.int32),
        alpha=follow(jnp.zeros((), dtype), z),
        times=follow(jnp.zeros(2, dtype), z),
        extremum=follow(nan2, z),
        pre_arm_min=follow(jnp.zeros(2, dtype), z),
        events=follow(jnp.zeros((2, 10), dtype), z),
        phase_status=follow(jnp.zeros(2, jnp.int32), z),
    )
    # Stance then flight, in a loop so that the phase integrator is compiled once.
    # The lift-off state is the flight's initial state: the foot is at rest on the
    # ground at lift-off, as it was held in stance.
    c = jax.lax.fori_loop(
        STANCE, FLIGHT + 1, lambda i, c: _run_phase(i, c, z, p, settings, w), cycle0
    )
    y_lo, y_td = c.events[0], c.events[1]
    status = c.status

    # Touch-down impact, eqs (14)-(16).
    q_td, qd_minus = y_td[:5], y_td[5:]
    qd_plus, _ = impact_map(q_td, qd_minus, p)
    loss = model.kinetic_energy(q_td, qd_minus, p) - model.kinetic_energy(q_td, qd_plus, p)
    z_next = jnp.concatenate([q_td[:3], qd_plus[:3]])

    l_min = jnp.minimum(z[2], y_lo[2])
    l_min = jnp.where(jnp.isnan(c.extremum[0]), l_min, jnp.minimum(l_min, c.extremum[0]))
    clearance = jnp.where(jnp.isnan(c.extremum[1]), 0.0, jnp.maximum(-c.extremum[1], 0.0))
    stance_time, flight_time = c.times[0], c.times[1]
    step_time = stance_time + flight_time
    step_length = q_td[3]
    ok = status == Result.OK
    stance_ok = c.phase_status[0] == Result.OK
    nan = jnp.asarray(jnp.nan, dtype)
    # The ground left at lift-off, seen from the flight's event: the dip is measured from it.
    ground = 0.0 if w is None else jnp.minimum(w[0], 0.0)
    mask = lambda x: jnp.where(ok, x, nan)
    mask_stance = lambda x: jnp.where(stance_ok, x, nan)
    info = StepInfo(
        status=status,
        stance_time=mask(stance_time),
        flight_time=mask(flight_time),
        step_time=mask(step_time),
        step_length=mask(step_length),
        speed=mask(step_length / jnp.where(ok, step_time, 1.0)),
        theta_td=z[0],
        l_td=z[2],
        theta_lo=mask_stance(y_lo[0]),
        l_lo=mask_stance(y_lo[2]),
        alpha=mask_stance(c.alpha),
        max_compression=mask_stance(p.l0 - l_min),
        foot_clearance=mask(clearance),
        dip_depth=jnp.where(stance_ok, ground - c.pre_arm_min[1], nan),
        impact_loss=mask(loss),
        liftoff_state=mask_stance(jnp.concatenate([y_lo[:3], y_lo[5:8]])),
        touchdown_state=mask(y_td),
    )
    return mask(z_next), info
