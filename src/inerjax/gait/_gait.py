"""Periodic gaits: fixed points of the Poincare map, their stability and their
implicit gradients.

The Poincare section is just after the touch-down impact; its coordinates are the
step state ``z = [th1, th2, l1, th1dot, th2dot, l1dot]`` and the Poincare map ``P`` is
:func:`inerjax.robot.step_map`. A 1-periodic gait is a root of ``P(z) - z``, solved
by Newton's method with the exact Jacobian ``dP/dz`` (``_engine`` says how).

- :func:`find_gait` and :func:`gait_gradients` take concrete ``Params`` (one design, or
  a batch: leaves of shape ``(n,)``) and go through the engine's one compiled program,
  shared with ``inerjax gait``, ``sweep`` and ``optimise``;
- :func:`solve_gait` is the traceable solve, for use inside a user's own ``jit``,
  ``vmap`` or ``grad`` (``find_gait`` falls back on it when its arguments are traced).

Gradients of the gait's outputs with respect to any ``Params`` leaf come from the
implicit function theorem at the fixed point, ``dz*/dp = (I - P_z)^-1 P_p``, never
from the Newton iterations: ``solve_gait`` carries a ``custom_jvp`` that computes only
the columns for the leaves whose tangents are not symbolically zero, so ``jax.jvp``,
``jax.jacfwd`` and ``jax.grad`` all work (also under ``jit`` and ``vmap``). The
derivative of ``floquet_max`` uses the dominant eigenpair (``_floquet.floquet_derivative``).
The individual ``floquet`` multipliers are returned without gradient (they are not
differentiable where they collide).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from inerjax import robot
from inerjax.results import Result
from inerjax.robot import PARAM_FIELDS, Params, Settings, require_float64

from . import _engine as engine
from . import _fixed_point as fixed_point
from ._fixed_point import (
    GAIT_OUTPUTS,
    Gait,
    NewtonOptions,
    leaves_vector,
)
from ._floquet import check_method

#: The gait outputs whose gradients ``gait_gradients`` and ``inerjax gait`` report.
GRADIENT_OUTPUTS = ("speed", "step_length", "step_time", "floquet_max")


# -- the traceable solve, with its implicit derivative ---------------------------------


#: The Gait fields that carry the implicit derivative, in this order.
_DIFFERENTIABLE = ("z", *GAIT_OUTPUTS, "floquet_max")


def _floquet_differences(g: Gait, jac, dz, p: Params, names, settings: Settings):
    """``d floquet_max / dtheta`` by central differences of the exact Jacobian along
    the implicit tangents (``_floquet.floquet_from_differences``): one
    vmapped evaluation of the map's z-Jacobian at the ``2 n`` points."""
    theta = leaves_vector(p, names, g.z.dtype)
    zs, thetas, h = engine.difference_points(g.z, dz, theta, names)
    jacs = jax.vmap(
        lambda z, th: (
            fixed_point.evaluate(z, fixed_point.with_leaves(p, names, th), (), settings).jac
        )
    )(zs, thetas)
    return engine.floquet_from_differences(jnp.nan_to_num(jac), jnp.nan_to_num(jacs), h)


def _make_values_fn(settings: Settings, floquet_method: str):
    @jax.custom_jvp
    def values(p: Params, g: Gait, jac):
        return tuple(getattr(g, n) for n in _DIFFERENTIABLE)

    def values_jvp(primals, tangents):
        p, g, jac = primals
        dp = tangents[0]
        out = values(p, g, jac)
        names = [n for n in PARAM_FIELDS if not isinstance(getattr(dp, n), SymbolicZero)]
        if not names:
            return out, jax.tree_util.tree_map(jnp.zeros_like, out)
        # One more evaluation at the fixed point, with the tangents in these leaves.
        ev = fixed_point.evaluate(g.z, p, names, settings)
        dz, dout = fixed_point.implicit_tangents(jac, ev.jp, ev.jout, ev.joutp)
        if floquet_method == "exact":
            drho = engine.floquet_derivative(g.z, jac, dz, p, names, settings)
        else:
            drho = _floquet_differences(g, jac, dz, p, names, settings)
        # NaN coefficients where there is no gait: the tangent (jvp) and the cotangent
        # (grad, the transpose) are then both NaN, "not available", for that design.
        nan_mask = jnp.where(g.status == Result.CONVERGED, 1.0, jnp.nan)
        t = jnp.stack([jnp.asarray(getattr(dp, n), g.z.dtype) for n in names]) * nan_mask
        tout = dout @ t
        return out, (dz @ t, *[tout[i] for i in range(len(GAIT_OUTPUTS))], drho @ t)

    values.defjvp(values_jvp, symbolic_zeros=True)
    return values


def solve_gait(
    p: Params,
    guess: jax.Array | None = None,
    settings: Settings = Settings(),
    options: NewtonOptions = NewtonOptions(),
    floquet_method: str = "differences",
) -> Gait:
    """The gait of one design, traceable (for use inside a user's own jit, vmap or
    grad). Differentiable in ``p`` by the implicit rule.

    Args:
        p: one design (scalar leaves, SI units: K in N/m, B in kg, ...).
        guess: a post-impact state ``z`` (6,) [rad, m, rad/s, m/s]; by default the
            rollout of the paper's initial state.
        settings: the step map's integration settings.
        options: Newton's settings.
        floquet_method: how ``floquet_max`` is differentiated: ``"differences"``
            (central differences of the exact Jacobian) or ``"exact"`` (forward over
            forward).

    Returns:
        The :class:`Gait` (speed in m/s, lengths in m, times in s), its float fields
        differentiable in ``p``; NaN where it did not converge.
    """
    check_method(floquet_method)
    fresh = guess is None
    dtype = jnp.result_type(float)
    z0 = robot.initial_state(dtype) if fresh else jnp.asarray(guess, dtype)
    sol = engine.solve_design(p, z0, fresh, (), settings, options)
    g = jax.lax.stop_gradient(sol.gait)
    vals = _make_values_fn(settings, floquet_method)(p, g, jax.lax.stop_gradient(sol.jac))
    return g._replace(**dict(zip(_DIFFERENTIABLE, vals)))


_solve_gait_jit = jax.jit(solve_gait, static_argnames=("settings", "options", "floquet_method"))


# -- the public entry points (the engine's program) -----------------------------------


def _traced(*trees) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(trees))


def _batched(p: Params) -> bool:
    return any(np.ndim(getattr(p, n)) > 0 for n in PARAM_FIELDS)


def _as_jax(a, batched: bool) -> jax.Array:
    """A host array of the engine (leading batch axis) as the caller gave the design."""
    return jnp.asarray(a if batched else a[0])


def find_gait(
    p: Params,
    guess: jax.Array | None = None,
    settings: Settings = Settings(),
    options: NewtonOptions = NewtonOptions(),
) -> Gait:
    """The 1-periodic gait of design ``p`` (or of each design of a batch): a fixed
    point of the Poincare map.

    Concrete arguments go through the engine's compiled program; traced ones (inside
    ``jit``, ``vmap`` or ``grad``) through :func:`solve_gait`, so ``jax.vmap(find_gait)``
    and ``jax.grad`` of any function of its float outputs work too.

    Args:
        p: the design (SI units: K in N/m, B in kg, ...), scalar leaves or leaves of
            shape ``(n,)`` for a batch (:func:`inerjax.batch_params`).
        guess: a post-impact state ``z`` (6,) or ``(n, 6)`` [rad, m, rad/s, m/s]; by
            default the state after ``options.warmup_steps`` steps from the paper's
            initial state.
        settings: the step map's integration settings.
        options: Newton's settings.

    Returns:
        The :class:`Gait`: ``status`` (:func:`status_name` says it), the fixed point
        ``z``, speed [m/s], step length [m], step and phase times [s], maximum
        compression [m], the Floquet multipliers and ``stable``; NaN numbers where it
        did not converge.
    """
    require_float64()
    if _traced(p, guess):
        return _solve_gait_jit(p, guess, settings=settings, options=options)
    sol = engine.solve(p, guess, settings=settings, options=options, floquet=False)
    batched = _batched(p)
    return Gait(*[_as_jax(a, batched) for a in sol.gait])


def gait_gradients(
    p: Params,
    names: Sequence[str] = engine.DEFAULT_NAMES,
    guess: jax.Array | None = None,
    settings: Settings = Settings(),
    options: NewtonOptions = NewtonOptions(),
) -> tuple[Gait, dict[str, dict[str, jax.Array]]]:
    """The gait of ``p`` and the gradients of ``GRADIENT_OUTPUTS`` with respect to the
    Params leaves ``names``, by implicit differentiation at the fixed point.

    Args:
        p: the design, concrete: scalar leaves or a batch of shape ``(n,)`` (SI units).
        names: the Params leaves to differentiate in (default ``("K", "B")``).
        guess: a post-impact state (6,) or ``(n, 6)``; by default a rollout of the
            paper's initial state.
        settings: the step map's integration settings.
        options: Newton's settings.

    Returns:
        ``(gait, grads)``: the :class:`Gait` and ``grads[output][name]``, in SI units
        (``grads["speed"]["K"]`` is d(speed)/dK in (m/s)/(N/m)); NaN where the gait did
        not converge ("not available").
    """
    names = engine.check_names(names)
    sol = engine.solve(p, guess, names=names, settings=settings, options=options)
    batched = _batched(p)
    grads = {
        out: {n: _as_jax(sol.grad(out, n), batched) for n in names} for out in GRADIENT_OUTPUTS
    }
    return Gait(*[_as_jax(a, batched) for a in sol.gait]), grads
