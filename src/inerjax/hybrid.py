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
- the impact is inelastic, with the inerter's inertia in M_B.

Failures are status codes (``STATUS_NAMES``), never exceptions in traced code.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from inerjax import control, model
from inerjax.events import integrate_to_event, locate_crossing
from inerjax.integrate import rk_step
from inerjax.params import Params, Settings

OK, FALL, COLLAPSE, NO_LIFTOFF, NO_TOUCHDOWN, ALPHA_DOMAIN, SCUFF = range(7)
STATUS_NAMES = {
    OK: "ok",
    FALL: "fall",
    COLLAPSE: "leg collapse",
    NO_LIFTOFF: "no lift-off",
    NO_TOUCHDOWN: "no touch-down",
    ALPHA_DOMAIN: "alpha out of domain",
    SCUFF: "scuff",
}

#: The paper's initial state (Section V): at rest in stance, th1 = 0.30, l1 = 0.65.
PAPER_INITIAL_STATE = (0.30, 0.0, 0.65, 0.0, 0.0, 0.0)


def initial_state(dtype=None) -> jax.Array:
    """The paper's initial state as a post-impact step state z."""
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


# -- stance: the foot fixed at the origin, y = [th1, th2, l1, th1d, th2d, l1d] --------


def _stance_q(y):
    zero = jnp.zeros_like(y[0])
    return jnp.stack([y[0], y[1], y[2], zero, zero]), jnp.stack([y[3], y[4], y[5], zero, zero])


def stance_field(y: jax.Array, p: Params) -> jax.Array:
    q, qd = _stance_q(y)
    acc, _ = model.stance_acceleration(q, qd, control.stance_torque(q, qd, p), p)
    return jnp.concatenate([y[3:], acc[:3]])


def ground_force(y: jax.Array, p: Params) -> jax.Array:
    """[F_x, F_z], the ground force on the foot in stance (eq 6) [N]."""
    q, qd = _stance_q(y)
    return model.stance_acceleration(q, qd, control.stance_torque(q, qd, p), p)[1]


def liftoff_event(y: jax.Array, p: Params) -> jax.Array:
    """F_z, eq (13): lift-off where it crosses zero downward."""
    return ground_force(y, p)[1]


def _stance_failure(settings: Settings):
    def failure(y, _pre_arm_min, p):
        hip = y[2] * jnp.cos(y[0])
        return jnp.where(
            hip < settings.fall_height * p.l0,
            FALL,
            jnp.where(y[2] < settings.collapse_length * p.l0, COLLAPSE, OK),
        )

    return failure


# -- flight: y = [q, qdot], args = (params, alpha) -------------------------------------


def flight_field(y: jax.Array, args) -> jax.Array:
    p, alpha = args
    q, qd = y[:5], y[5:]
    u1 = control.flight_torque(q, qd, alpha, p)
    return jnp.concatenate([qd, model.flight_acceleration(q, qd, u1, p)])


def touchdown_event(y: jax.Array, args) -> jax.Array:
    """z1: touch-down where the foot reaches the ground moving down."""
    return y[4]


def _flight_failure(settings: Settings):
    def failure(y, pre_arm_min, args):
        p, _ = args
        hip = y[4] + y[2] * jnp.cos(y[0])
        code = jnp.where(pre_arm_min < -settings.scuff_depth, SCUFF, OK)
        code = jnp.where(y[2] < settings.collapse_length * p.l0, COLLAPSE, code)
        return jnp.where(hip < settings.fall_height * p.l0, FALL, code)

    return failure


def impact_map(q: jax.Array, qd_minus: jax.Array, p: Params) -> tuple[jax.Array, jax.Array]:
    """Post-impact velocity (eq 16) and impulse lambda_I (eq 15) with M_B.

    J_I selects the foot velocity (eq 14), so ``M_B^-1 J_I^T`` is two columns of
    M_B^-1 and ``X_I`` their foot rows.
    """
    mb = model.mass_matrix_B(q, p)
    eye = jnp.eye(5, dtype=qd_minus.dtype)
    minv_jt = jnp.stack([model.solve_spd(mb, eye[3]), model.solve_spd(mb, eye[4])], axis=1)
    x_i = minv_jt[3:, :]
    impulse = -model.solve_spd(x_i, qd_minus[3:])
    return qd_minus + minv_jt @ impulse, impulse


# -- the step map ---------------------------------------------------------------------


def _phase_time(result, tau, h):
    return result.steps.astype(tau.dtype) * h + tau


def step_map(
    z: jax.Array, p: Params, settings: Settings = Settings()
) -> tuple[jax.Array, StepInfo]:
    """One running step from a post-impact state ``z`` to the next one.

    Returns ``(z_next, info)``. Where ``info.status`` is not ``OK`` the numbers in
    ``z_next`` and ``info`` are NaN (the failure is reported by the status).
    Pure and jit-able; ``vmap`` over ``z`` and ``p`` and ``jacfwd`` work.
    """
    h, it = settings.h, settings.event_iterations
    dtype = z.dtype

    # Stance, eq (17), to lift-off, eq (13).
    stance = integrate_to_event(
        stance_field,
        z,
        p,
        event=liftoff_event,
        arm_threshold=0.0,
        failure=_stance_failure(settings),
        timeout_status=NO_LIFTOFF,
        h=h,
        max_steps=settings.max_steps,
        active=jnp.ones((), bool),
        extremum=(lambda y, _: y[2], lambda y, _: y[5]),
    )
    tau_s = locate_crossing(stance_field, liftoff_event, stance.y_before, h, p, it)
    y_lo = rk_step(stance_field, stance.y_before, tau_s, p)
    stance_time = _phase_time(stance, tau_s, h)

    # Maximum compression: the lowest interior minimum of l1 or an end of the stance.
    neg_l1dot = lambda y, _: -y[5]  # noqa: E731
    tau_c = locate_crossing(stance_field, neg_l1dot, stance.extremum_y, h, p, it)
    l_min_inner = rk_step(stance_field, stance.extremum_y, tau_c, p)[2]
    l_min = jnp.minimum(z[2], y_lo[2])
    l_min = jnp.where(stance.extremum_found, jnp.minimum(l_min, l_min_inner), l_min)

    # Eqs (20)-(21): alpha from this stance's touch-down and lift-off postures.
    alpha, alpha_ok = control.desired_leg_angle(z[0], z[2], y_lo[0], y_lo[2], p)
    stance_ok = stance.status == OK
    status = jnp.where(stance_ok, jnp.where(alpha_ok, OK, ALPHA_DOMAIN), stance.status)

    # Flight, eq (18), from lift-off (foot at rest on the ground) to touch-down.
    zero2 = jnp.zeros(2, dtype)
    y_f0 = jnp.concatenate([y_lo[:3], zero2, y_lo[3:], zero2])
    args = (p, alpha)
    flight = integrate_to_event(
        flight_field,
        y_f0,
        args,
        event=touchdown_event,
        arm_threshold=settings.arm_height,
        failure=_flight_failure(settings),
        timeout_status=NO_TOUCHDOWN,
        h=h,
        max_steps=settings.max_steps,
        active=status == OK,
        extremum=(lambda y, _: -y[4], lambda y, _: -y[9]),
    )
    tau_f = locate_crossing(flight_field, touchdown_event, flight.y_before, h, args, it)
    y_td = rk_step(flight_field, flight.y_before, tau_f, args)
    flight_time = _phase_time(flight, tau_f, h)
    status = jnp.where(status == OK, flight.status, status)

    tau_a = locate_crossing(
        flight_field, lambda y, _: y[9], flight.extremum_y, h, args, it
    )
    apex = rk_step(flight_field, flight.extremum_y, tau_a, args)[4]
    clearance = jnp.where(flight.extremum_found, jnp.maximum(apex, 0.0), 0.0)

    # Touch-down impact, eqs (14)-(16).
    q_td, qd_minus = y_td[:5], y_td[5:]
    qd_plus, _ = impact_map(q_td, qd_minus, p)
    loss = model.kinetic_energy(q_td, qd_minus, p) - model.kinetic_energy(q_td, qd_plus, p)
    z_next = jnp.concatenate([q_td[:3], qd_plus[:3]])

    step_time = stance_time + flight_time
    step_length = q_td[3]
    ok = status == OK
    nan = jnp.asarray(jnp.nan, dtype)
    mask = lambda x: jnp.where(ok, x, nan)  # noqa: E731
    info = StepInfo(
        status=status,
        stance_time=mask(stance_time),
        flight_time=mask(flight_time),
        step_time=mask(step_time),
        step_length=mask(step_length),
        speed=mask(step_length / step_time),
        theta_td=z[0],
        l_td=z[2],
        theta_lo=jnp.where(stance_ok, y_lo[0], nan),
        l_lo=jnp.where(stance_ok, y_lo[2], nan),
        alpha=jnp.where(stance_ok, alpha, nan),
        max_compression=jnp.where(stance_ok, p.l0 - l_min, nan),
        foot_clearance=mask(clearance),
        dip_depth=jnp.where(stance_ok & alpha_ok, 0.0 - flight.pre_arm_min, nan),
        impact_loss=mask(loss),
        liftoff_state=jnp.where(stance_ok, y_lo, nan),
        touchdown_state=mask(y_td),
    )
    return mask(z_next), info
