"""The paper's controllers, eqs (17)-(21)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._params import Params


def stance_torque(q: jax.Array, qd: jax.Array, p: Params) -> jax.Array:
    """Hip torque u1 in stance, eq (17): holds the body upright [N m]."""
    return -p.KP1 * q[1] - p.KD1 * qd[1]


def flight_torque(q: jax.Array, qd: jax.Array, alpha: jax.Array, p: Params) -> jax.Array:
    """Hip torque u1 in flight, eq (18): swings the leg to the angle alpha [N m]."""
    return -p.KP2 * (q[0] - alpha) - p.KD2 * qd[0]


def stance_chord(theta_td, l_td, theta_lo, l_lo) -> jax.Array:
    """c of eq (20): the distance along the slope travelled by the hip over a stance [m]."""
    return l_td * jnp.sin(-theta_td) + l_lo * jnp.sin(theta_lo)


def desired_leg_angle(theta_td, l_td, theta_lo, l_lo, p: Params) -> tuple[jax.Array, jax.Array]:
    """alpha of eq (21) with L = l0, and whether |c / 2L| <= 1 (the arcsine's domain).

    Out of the domain the returned alpha is that of the clipped argument, so that
    no NaN is produced; the caller turns ``ok = False`` into a failure status.
    """
    ratio = stance_chord(theta_td, l_td, theta_lo, l_lo) / (2.0 * p.l0)
    ok = jnp.abs(ratio) <= 1.0
    # Clip strictly inside the domain: arcsin's derivative is infinite at +-1.
    safe = jnp.where(ok, ratio, 0.0)
    return -jnp.arcsin(safe), ok
