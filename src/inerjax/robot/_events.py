"""Integration of one phase up to a zero crossing, with the crossing located exactly
and differentiably.

A phase is integrated with fixed steps of the 8th-order Runge-Kutta method until the
event function ``e(y)`` crosses zero downward (from > 0 to <= 0) after it has been
armed (risen above a threshold). The crossing inside the last step is then solved
for, ``e(rk_step(y_k, tau)) = 0``, by a safeguarded Newton iteration wrapped in
``jax.lax.custom_root``: its derivative with respect to the state and the parameters
is the implicit-function one, ``dtau = -(de/dy dy) / (de/dtau)``, never the
derivative of the iterations. The same locator finds interior extrema (a zero of a
velocity) for diagnostics such as the maximum leg compression.

Everything is a pure function of ``(y0, args)``; the phase loop is a
``lax.while_loop``, so forward-mode derivatives (``jvp``, ``jacfwd``) pass through it.
Under ``vmap`` a member that has finished is frozen by the loop's select.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from inerjax.results import Result

from ._integrate import VectorField, follow, rk_step

ScalarFn = Callable[[jax.Array, Any], jax.Array]


def locate_crossing(
    f: VectorField,
    e: ScalarFn,
    y: jax.Array,
    h: jax.Array,
    args: Any,
    iterations: int,
    bracket: tuple[jax.Array, jax.Array] | None = None,
) -> jax.Array:
    """The step ``tau`` in ``[0, h]`` at which ``e(rk_step(f, y, tau, args))`` is zero,
    given ``e > 0`` at ``tau = 0`` and ``e <= 0`` at ``tau = h``. ``bracket`` gives
    those two values where the caller has them already (the phase loop does).

    The root is differentiable in ``y``, ``args`` (and ``h``) by the implicit
    function theorem (``lax.custom_root``). Where the bracket does not hold (a member
    whose phase failed) the result is ``h``, finite, and must be masked by the caller.
    """

    def residual(tau):
        return e(rk_step(f, y, tau, args), args)

    def solve(fn, tau0):
        lo, hi = jnp.zeros_like(tau0), jnp.full_like(tau0, h)
        e_lo, e_hi = (fn(lo), fn(hi)) if bracket is None else jax.lax.stop_gradient(bracket)
        valid = (e_lo > 0) & (e_hi <= 0)
        # Start from the secant through the bracket (a regula-falsi guess).
        denom = jnp.where(valid, e_lo - e_hi, 1.0)
        tau = jnp.where(valid, lo + h * e_lo / denom, hi)

        def body(_, state):
            tau, lo, hi = state
            val, slope = jax.jvp(fn, (tau,), (jnp.ones_like(tau),))
            # Keep the bracket (e > 0 on lo, e < 0 on hi) and fall back to
            # bisection only when Newton would leave it or the slope vanishes;
            # a converged Newton step is zero and stays inside.
            lo = jnp.where(val >= 0, tau, lo)
            hi = jnp.where(val <= 0, tau, hi)
            safe_slope = jnp.where(slope == 0, 1.0, slope)
            newton = jnp.where(val == 0, tau, tau - val / safe_slope)
            inside = ((slope != 0) | (val == 0)) & (newton >= lo) & (newton <= hi)
            tau = jnp.where(inside, newton, 0.5 * (lo + hi))
            return tau, lo, hi

        tau, _, _ = jax.lax.fori_loop(0, iterations, body, (tau, follow(lo, tau), follow(hi, tau)))
        return jnp.where(valid, tau, hi)

    def tangent_solve(g, rhs):
        slope = g(jnp.ones_like(rhs))
        return rhs / jnp.where(slope == 0, 1.0, slope)

    h = jnp.asarray(h, dtype=y.dtype)
    tau0 = jax.lax.stop_gradient(h)
    return jax.lax.custom_root(residual, tau0, solve, tangent_solve)


class PhaseResult(NamedTuple):
    """A phase integrated to its event. ``y_before`` is the state at the last step
    before the crossing and ``steps`` the number of full steps to it; the event is at
    ``steps * h + tau``. ``status`` is 0 or the failure code that stopped the phase.
    ``bracket`` holds the event values at the two ends of the crossing step; the
    ``extremum_*`` fields the same for the tracked extremum."""

    y_before: jax.Array
    steps: jax.Array
    crossed: jax.Array
    status: jax.Array
    bracket: tuple[jax.Array, jax.Array]
    pre_arm_min: jax.Array  # the lowest event value before the guard was armed
    extremum_y: jax.Array  # the state at the step before the tracked extremum
    extremum_bracket: tuple[jax.Array, jax.Array]
    extremum_found: jax.Array


class _Carry(NamedTuple):
    y: jax.Array
    e: jax.Array
    d: jax.Array
    k: jax.Array
    armed: jax.Array
    done: jax.Array
    crossed: jax.Array
    status: jax.Array
    e_after: jax.Array
    pre_arm_min: jax.Array
    ext_y: jax.Array
    ext_val: jax.Array
    ext_bracket: tuple[jax.Array, jax.Array]
    ext_found: jax.Array


def integrate_to_event(
    f: VectorField,
    y0: jax.Array,
    args: Any,
    *,
    event: ScalarFn,
    arm_threshold: jax.Array,
    failure: Callable[[jax.Array, jax.Array, Any], jax.Array],
    timeout_status: jax.Array,
    h: float,
    max_steps: int,
    active: jax.Array,
    extremum: tuple[ScalarFn, ScalarFn],
) -> PhaseResult:
    """Integrate ``dy/dt = f(y, args)`` from ``y0`` until ``event`` crosses zero
    downward after having exceeded ``arm_threshold``.

    ``failure(y, pre_arm_min, args)`` returns 0 or a failure code, checked at every
    step; running past ``max_steps`` gives ``timeout_status``. A member with
    ``active = False`` does not integrate at all (its phase is skipped).
    ``extremum = (s, d)`` tracks the lowest interior minimum of ``s(y)``, where ``d``
    (minus its rate, or a positive multiple of that) crosses zero downward.
    """
    s_fn, d_fn = extremum
    e0 = event(y0, args)
    # Constant fields start as dependent on y0 (``follow``): one tracing pass of the body.
    carry = _Carry(
        y=y0,
        e=e0,
        d=d_fn(y0, args),
        k=follow(jnp.zeros((), jnp.int32), y0),
        armed=follow(e0 > arm_threshold, y0),
        done=follow(~active, y0),
        crossed=follow(jnp.zeros((), bool), y0),
        status=follow(jnp.zeros((), jnp.int32), y0),
        e_after=e0,
        pre_arm_min=jnp.minimum(e0, 0.0),
        ext_y=y0,
        ext_val=follow(jnp.asarray(jnp.inf, y0.dtype), y0),
        ext_bracket=(e0, e0),
        ext_found=follow(jnp.zeros((), bool), y0),
    )

    def cond(c: _Carry):
        return ~c.done

    def body(c: _Carry):
        y_new = rk_step(f, c.y, h, args)
        e_new, d_new = event(y_new, args), d_fn(y_new, args)
        crossed = c.armed & (e_new <= 0)
        pre_arm_min = jnp.where(c.armed, c.pre_arm_min, jnp.minimum(c.pre_arm_min, e_new))
        status = jnp.where(crossed, Result.OK, failure(y_new, pre_arm_min, args)).astype(jnp.int32)
        timeout = (status == Result.OK) & ~crossed & (c.k + 1 >= max_steps)
        status = jnp.where(timeout, timeout_status, status).astype(jnp.int32)
        turn = (c.d > 0) & (d_new <= 0) & ~crossed
        val = jnp.minimum(s_fn(c.y, args), s_fn(y_new, args))
        better = turn & (val < c.ext_val)
        keep_old = lambda old, new: jnp.where(crossed, old, new)
        return _Carry(
            # On a crossing keep the state before it: the event is located from there.
            y=keep_old(c.y, y_new),
            e=keep_old(c.e, e_new),
            d=keep_old(c.d, d_new),
            k=keep_old(c.k, c.k + 1),
            armed=c.armed | (e_new > arm_threshold),
            done=crossed | (status != Result.OK),
            crossed=crossed,
            status=status,
            e_after=e_new,
            pre_arm_min=pre_arm_min,
            ext_y=jnp.where(better, c.y, c.ext_y),
            ext_val=jnp.where(better, val, c.ext_val),
            ext_bracket=jax.tree_util.tree_map(
                lambda a, b: jnp.where(better, a, b), (c.d, d_new), c.ext_bracket
            ),
            ext_found=c.ext_found | better,
        )

    c = jax.lax.while_loop(cond, body, carry)
    return PhaseResult(
        y_before=c.y,
        steps=c.k,
        crossed=c.crossed,
        status=c.status,
        bracket=(c.e, c.e_after),
        pre_arm_min=c.pre_arm_min,
        extremum_y=c.ext_y,
        extremum_bracket=c.ext_bracket,
        extremum_found=c.ext_found,
    )
