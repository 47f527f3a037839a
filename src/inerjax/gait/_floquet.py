"""The derivative of the largest Floquet multiplier's modulus, ``d floquet_max / dtheta``,
at a fixed point: ``d|lam| = Re(conj(lam) w^T dA v / (w^T v)) / |lam|`` for the dominant
eigenpair (``A v = lam v``, ``A^T w = lam w``) of ``A = P_z``, with ``dA`` the derivative
of ``P_z`` along each implicit tangent ``(dz*/dtheta_j, e_j)``. ``dA`` needs a second
derivative of the map; two ways to it (``FLOQUET_METHODS``):

- ``"differences"`` (the default): central differences of the exact first-order Jacobian
  ``P_z`` at ``(z* +- h_j dz*_j, theta +- h_j e_j)`` (:func:`difference_points`,
  :func:`floquet_from_differences`). The Jacobians come from the first-order evaluation
  that the fixed-point solve compiles anyway (the gait engine calls its solve program
  for them), so no second-order program is built;
- ``"exact"``: forward over forward mode of the map (:func:`floquet_derivative`), a
  program of its own, about two thirds of a cold start's compile time.

The two agree to about 3e-8 relative (tests/test_gait.py states the bound).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from inerjax import robot
from inerjax.robot import PAPER_VALUES, Params, Settings

from ._fixed_point import leaves_vector, with_leaves

#: How ``d floquet_max / dtheta`` is computed: ``"differences"`` (the default), central
#: differences of the exact Jacobian ``P_z`` along each implicit tangent, through the
#: first-order evaluation the solve compiles anyway; ``"exact"``, forward over forward
#: mode of the map (a second-order program, about two thirds of a cold start).
FLOQUET_METHODS = ("differences", "exact")

#: The central differences' relative step: ``h_j = FLOQUET_STEP * max(|theta_j|,
#: scale_j)``. Measured against the exact derivative at eight designs (K 1500-1611 N/m,
#: B 0-6 g): 1.4e-8 relative in K and 4e-8 in B at this step; the truncation error
#: (~h^2) is 100 times larger at ten times the step and the Jacobian's round-off over
#: ``h`` takes over below it (benchmarks/profile_engine.py --floquet-steps).
FLOQUET_STEP = 1e-6
#: The scale of a leaf below which its step no longer shrinks: its paper value, and for
#: the inertance (0 in the paper) the foot mass, the mass it adds to (B = 50 g is the
#: foot doubled).
STEP_SCALES = {
    **{n: abs(v) if v else 1.0 for n, v in PAPER_VALUES.items()},
    "B": PAPER_VALUES["m1"],
}


def check_method(method: str, argument: str = "floquet_method") -> str:
    """``method`` if it is one of ``FLOQUET_METHODS``; else a ``ValueError`` naming
    ``argument``."""
    if method not in FLOQUET_METHODS:
        raise ValueError(f"{argument} must be one of {FLOQUET_METHODS}, not {method!r}")
    return method


def difference_steps(theta, names) -> jax.Array:
    """The central-difference steps ``h_j`` (n,) for the leaves ``names`` at ``theta``."""
    scales = jnp.asarray([STEP_SCALES[n] for n in names], jnp.asarray(theta).dtype)
    return FLOQUET_STEP * jnp.maximum(jnp.abs(theta), scales)


def _dominant_pair(jac):
    """The dominant multiplier ``lam`` of ``A = P_z`` with its right (``v``) and left
    (``A^T w = lam w``) eigenvectors."""
    lams, vs = jnp.linalg.eig(jac)
    k = jnp.argmax(jnp.abs(lams))
    lam, v = lams[k], vs[:, k]
    mus, ws = jnp.linalg.eig(jac.T)
    return lam, v, ws[:, jnp.argmin(jnp.abs(mus - lam))]


def _modulus_derivative(lam, v, w, dav) -> jax.Array:
    """``d|lam|`` for the perturbations ``dav[j] = dA_j v`` (n, 6): the dominant
    eigenvalue's first-order perturbation ``w^T dA v / (w^T v)``."""
    dlam = (dav @ w) / (w @ v)
    return jnp.real(jnp.conj(lam) * dlam) / jnp.abs(lam)


def difference_points(z, dz, theta, names):
    """The points of the central differences: ``(z* +- h_j dz_j, theta +- h_j e_j)``
    for each leaf j, as ``(zs (2n, 6), thetas (2n, n))`` with the ``+`` points first,
    and the steps ``h`` (n,)."""
    h = difference_steps(theta, names)
    eye = jnp.eye(len(names), dtype=h.dtype)
    zs = jnp.concatenate([z + (dz * h).T, z - (dz * h).T])
    thetas = jnp.concatenate([theta + eye * h[:, None], theta - eye * h[:, None]])
    return zs, thetas, h


def floquet_from_differences(jac, jacs, h) -> jax.Array:
    """``d floquet_max / dtheta`` (n,) from the exact Jacobian ``jac`` at the fixed
    point and the Jacobians ``jacs`` (2n, 6, 6) at :func:`difference_points`:
    ``dA_j = (A(+h_j) - A(-h_j)) / (2 h_j)`` in the eigenvalue's perturbation."""
    n = h.shape[0]
    lam, v, w = _dominant_pair(jac)
    da = (jacs[:n] - jacs[n:]) / (2 * h[:, None, None])
    return _modulus_derivative(lam, v, w, da @ v)


def floquet_derivative(z, jac, dz, p: Params, names, settings: Settings) -> jax.Array:
    """``d floquet_max / dtheta`` (n,) at the fixed point ``z`` (``jac = P_z`` there,
    ``dz`` the implicit tangent), exactly: the dominant eigenpair's first-order
    perturbation, ``d|lam| = Re(conj(lam) w^T dA v / (w^T v)) / |lam|``, with ``dA v``
    the derivative of ``P_z v`` along each implicit tangent ``(dz_j, e_j)`` (forward
    over forward mode: the ``"exact"`` of ``FLOQUET_METHODS``)."""
    nz = z.shape[0]
    theta0 = leaves_vector(p, names, z.dtype)
    x0 = jnp.concatenate([z, theta0])

    def f(x):
        return robot.step_map(x[:nz], with_leaves(p, names, x[nz:]), settings)[0]

    lam, v, w = _dominant_pair(jac)
    basis = jnp.stack([v.real, v.imag])  # (2, 6)

    def a_times_basis(x):
        # A(x) [v.real, v.imag]: jvps of the map in z.
        jvp = lambda u: jax.jvp(lambda y: f(jnp.concatenate([y, x[nz:]])), (x[:nz],), (u,))[1]
        return jax.vmap(jvp)(basis)  # (2, 6)

    directions = jnp.concatenate([dz, jnp.eye(len(names), dtype=z.dtype)], axis=0).T
    dav = jax.vmap(lambda d: jax.jvp(a_times_basis, (x0,), (d,))[1])(directions)  # (n, 2, 6)
    return _modulus_derivative(lam, v, w, dav[:, 0] + 1j * dav[:, 1])


__all__ = [
    "FLOQUET_METHODS",
    "FLOQUET_STEP",
    "STEP_SCALES",
    "check_method",
    "difference_points",
    "difference_steps",
    "floquet_derivative",
    "floquet_from_differences",
]
