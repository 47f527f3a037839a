"""Fixed-step explicit Runge-Kutta integration.

The tableau is the 12-stage, 8th-order solution of Dormand and Prince's DOP853
(Hairer, Norsett and Wanner, *Solving ODEs I*, 2nd ed.): the coefficients that
scipy's ``DOP853`` uses. A fixed step makes the discrete flow a smooth function
of its inputs, so forward-mode derivatives of a phase, of an event time and of
the Poincare map are exact derivatives of the map that Newton solves, and
finite differences of it are clean.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

# Butcher tableau of DOP853's 8th-order solution (c, a, b), one row a line.
# fmt: off
C = (0.0, 0.05260015195876773, 0.0789002279381516, 0.1183503419072274, 0.2816496580927726, 0.3333333333333333, 0.25, 0.3076923076923077, 0.6512820512820513, 0.6, 0.8571428571428571, 1.0)
A = (
    (),
    (0.05260015195876773,),
    (0.0197250569845379, 0.0591751709536137),
    (0.02958758547680685, 0.0, 0.08876275643042054),
    (0.2413651341592667, 0.0, -0.8845494793282861, 0.924834003261792),
    (0.037037037037037035, 0.0, 0.0, 0.17082860872947386, 0.12546768756682242),
    (0.037109375, 0.0, 0.0, 0.17025221101954405, 0.06021653898045596, -0.017578125),
    (0.03709200011850479, 0.0, 0.0, 0.17038392571223998, 0.10726203044637328, -0.015319437748624402, 0.008273789163814023),
    (0.6241109587160757, 0.0, 0.0, -3.3608926294469414, -0.868219346841726, 27.59209969944671, 20.154067550477894, -43.48988418106996),
    (0.47766253643826434, 0.0, 0.0, -2.4881146199716677, -0.590290826836843, 21.230051448181193, 15.279233632882423, -33.28821096898486, -0.020331201708508627),
    (-0.9371424300859873, 0.0, 0.0, 5.186372428844064, 1.0914373489967295, -8.149787010746927, -18.52006565999696, 22.739487099350505, 2.4936055526796523, -3.0467644718982196),
    (2.273310147516538, 0.0, 0.0, -10.53449546673725, -2.0008720582248625, -17.9589318631188, 27.94888452941996, -2.8589982771350235, -8.87285693353063, 12.360567175794303, 0.6433927460157636),
)
B = (0.054293734116568765, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003, -5.801203960010585, 0.3111643669578199, -0.1521609496625161, 0.20136540080403034, 0.04471061572777259)
# fmt: on


VectorField = Callable[[jax.Array, Any], jax.Array]


def follow(x: jax.Array, ref: jax.Array) -> jax.Array:
    """``x`` unchanged, but made to depend on ``ref`` as far as transformations see.

    A loop carry that starts as a constant (zeros, say) and that the loop body fills
    with values derived from batched or differentiated inputs makes ``vmap`` and
    ``jvp`` trace the body twice: once to find that the carry becomes batched (or gets
    a tangent) and once more with it so. Nested loops multiply these passes. Starting
    such carries from ``follow(init, ref)`` makes the first pass the right one.

    Args:
        x: the array to return (any shape and dtype, any units).
        ref: the array to depend on, with at least one element (its first is used).

    Returns:
        An array equal to ``x`` (its shape and dtype) that depends on ``ref``.
    """
    dep = jnp.broadcast_to(jnp.ravel(ref)[0], x.shape).astype(x.dtype)
    return jnp.where(jnp.zeros((), bool), dep, x)


def _tableau_arrays(dtype):
    n = len(B)
    a = [[A[i][j] if j < len(A[i]) else 0.0 for j in range(n)] for i in range(n)]
    return jnp.asarray(a, dtype), jnp.asarray(B, dtype)


def rk_step(f: VectorField, y: jax.Array, h: jax.Array, args: Any) -> jax.Array:
    """One 8th-order Runge-Kutta step of size ``h`` for the autonomous ODE
    ``dy/dt = f(y, args)``. ``h`` may be traced (event location solves for it).

    The stages run in a ``lax.scan`` over the rows of the tableau, so the vector
    field is traced and compiled once per call site rather than twelve times.
    """
    a, b = _tableau_arrays(y.dtype)
    ks0 = follow(jnp.zeros((len(B),) + y.shape, y.dtype), y)

    def stage(ks, i):
        # Weighted sums as elementwise products and reductions, not dots: they fuse
        # with the stage update instead of becoming a small matrix product each.
        yi = y + h * jnp.sum(a[i][:, None] * ks, axis=0)
        return ks.at[i].set(f(yi, args)), None

    ks, _ = jax.lax.scan(stage, ks0, jnp.arange(len(B)))
    return y + h * jnp.sum(b[:, None] * ks, axis=0)


def integrate(f: VectorField, y0: jax.Array, t1: jax.Array, n: int, args: Any) -> jax.Array:
    """Integrate ``dy/dt = f(y, args)`` from 0 to ``t1`` in ``n`` equal steps; returns y(t1)."""
    h = t1 / n

    def body(y, _):
        return rk_step(f, y, h, args), None

    y, _ = jax.lax.scan(body, y0, None, length=n)
    return y
