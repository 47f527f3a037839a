"""The running robot's equations of motion, eqs (1)-(12) of the paper.

Conventions (issue 3): coordinates are aligned with the slope, x along it (positive
downhill, the running direction) and z along its normal, the ground is z = 0 and
gravity is g (sin phi, -cos phi). The generalised coordinates are
``q = [th1, th2, l1, x1, z1]``: the leg angle th1 and the body angle th2, absolute
and measured from the slope normal, positive when the hip is ahead of the foot in
+x; the leg length l1; the foot (leg tip) (x1, z1). The foot is a point mass m1;
the body a mass m2 at the hip ``(x1 + l1 sin th1, z1 + l1 cos th1)`` with inertia
I about it; the leg is otherwise massless.

The inerter (eq 3) is folded into the inertia matrix, ``M_B = M + B e3 e3^T``
(eq 5), in every phase. The matrices here are derived by hand; the tests derive
them a second way, from the Lagrangian by automatic differentiation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._params import Params

#: Driving matrix S of eq (1): hip torque -u1 on th1 and +u1 on th2, leg force on l1.
S = ((-1.0, 0.0), (1.0, 0.0), (0.0, 1.0), (0.0, 0.0), (0.0, 0.0))


def hip_position(q: jax.Array) -> jax.Array:
    th1, _, l1, x1, z1 = q
    return jnp.stack([x1 + l1 * jnp.sin(th1), z1 + l1 * jnp.cos(th1)])


def hip_velocity(q: jax.Array, qd: jax.Array) -> jax.Array:
    th1, _, l1, _, _ = q
    th1d, _, l1d, x1d, z1d = qd
    s, c = jnp.sin(th1), jnp.cos(th1)
    return jnp.stack([x1d + l1d * s + l1 * c * th1d, z1d + l1d * c - l1 * s * th1d])


def mass_matrix(q: jax.Array, p: Params) -> jax.Array:
    """M(q) of eq (1), without the inerter [kg, kg m, kg m^2]."""
    th1, _, l1, _, _ = q
    s, c = jnp.sin(th1), jnp.cos(th1)
    m1, m2 = p.m1, p.m2
    mt = m1 + m2
    z = jnp.zeros_like(l1 * m2)
    return jnp.array(
        [
            [m2 * l1**2, z, z, m2 * l1 * c, -m2 * l1 * s],
            [z, p.I + z, z, z, z],
            [z, z, m2 + z, m2 * s, m2 * c],
            [m2 * l1 * c, z, m2 * s, mt + z, z],
            [-m2 * l1 * s, z, m2 * c, z, mt + z],
        ]
    )


def mass_matrix_B(q: jax.Array, p: Params) -> jax.Array:
    """M_B(q) of eq (4): M(q) with the inertance added to the leg-length entry, eq (5)."""
    return mass_matrix(q, p).at[2, 2].add(p.B)


def bias_forces(q: jax.Array, qd: jax.Array, p: Params) -> jax.Array:
    """H(q, qdot) of eq (1): Coriolis, centrifugal and gravitational terms [N, N m]."""
    th1, _, l1, _, _ = q
    th1d, _, l1d, _, _ = qd
    s, c = jnp.sin(th1), jnp.cos(th1)
    sp, cp = jnp.sin(p.slope), jnp.cos(p.slope)
    m2, mt, g = p.m2, p.m1 + p.m2, p.g
    # Velocity-product part of the hip acceleration (d/dt of its Jacobian times qdot).
    ax = 2 * l1d * th1d * c - l1 * th1d**2 * s
    az = -2 * l1d * th1d * s - l1 * th1d**2 * c
    zero = jnp.zeros_like(ax)
    return jnp.stack(
        [
            2 * m2 * l1 * l1d * th1d - m2 * g * l1 * jnp.sin(th1 + p.slope),
            zero,
            -m2 * l1 * th1d**2 + m2 * g * jnp.cos(th1 + p.slope),
            m2 * ax - mt * g * sp,
            m2 * az + mt * g * cp,
        ]
    )


def spring_force(q: jax.Array, p: Params) -> jax.Array:
    """f_K of eq (2) [N]."""
    return -p.K * (q[2] - p.l0)


def generalized_input(q: jax.Array, u1: jax.Array, p: Params) -> jax.Array:
    """S (u + tau_K) of eq (4), with u = [u1, 0] and tau_K = [0, f_K]."""
    fk = spring_force(q, p)
    zero = jnp.zeros_like(fk)
    return jnp.stack([-u1 + zero, u1 + zero, fk, zero, zero])


def solve_spd(a: jax.Array, b: jax.Array) -> jax.Array:
    """Solve ``a x = b`` for a small symmetric positive definite ``a`` by unrolled
    Gaussian elimination without pivoting: elementwise operations only, so it is
    cheap under ``vmap`` on a CPU and differentiable in every mode."""
    n = a.shape[0]
    rows = [a[i] for i in range(n)]
    rhs = [b[i] for i in range(n)]
    for k in range(n):
        for i in range(k + 1, n):
            f = rows[i][k] / rows[k][k]
            rows[i] = rows[i] - f * rows[k]
            rhs[i] = rhs[i] - f * rhs[k]
    x = [None] * n
    for i in reversed(range(n)):
        acc = rhs[i]
        for j in range(i + 1, n):
            acc = acc - rows[i][j] * x[j]
        x[i] = acc / rows[i][i]
    return jnp.stack(x)


def _solve2(a, b: jax.Array) -> jax.Array:
    """Solve the 2x2 system ``a x = b`` (``a`` a nested sequence of entries, ``b`` of
    shape (2,) or (2, k)) by its explicit inverse."""
    (a00, a01), (a10, a11) = a
    det = a00 * a11 - a01 * a10
    return jnp.stack([a11 * b[0] - a01 * b[1], a00 * b[1] - a10 * b[0]]) / det


def acceleration(
    q: jax.Array, qd: jax.Array, u1: jax.Array, p: Params, stance: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(qddot, lambda) from eq (4), in stance (``stance`` true) or in flight.

    In flight lambda = 0 and qddot solves ``M_B qddot = S(u + tau_K) - H``. In stance
    the foot is fixed (eqs 9-12): the first three rows of eq (4) give the
    accelerations of (th1, th2, l1) and the last two the constraint force, which is
    eqs (6)-(8) evaluated without forming X^-1 (the tests check that they agree).

    Both solves use the structure of M_B (``mass_matrix``): the body angle th2 is
    decoupled (its row is I alone), the (th1, l1) block ``A`` is 2x2 (diagonal here),
    and so is the foot block ``D`` (m1 + m2 times the identity). Stance solves ``A``
    alone; flight eliminates the foot by the Schur complement ``A - C D^-1 C^T``, with
    ``C`` the (th1, l1)-foot coupling. That is a few 2x2 inverses instead of a 5x5
    elimination, the cost that dominates every integration step. ``stance`` may be
    traced (both are evaluated and one selected), so one compiled vector field
    serves both phases. lambda = [F_x, F_z] is the ground force on the foot [N];
    F_z its normal part.
    """
    mb = mass_matrix_B(q, p)
    rhs = generalized_input(q, u1, p) - bias_forces(q, qd, p)
    a = ((mb[0, 0], mb[0, 2]), (mb[2, 0], mb[2, 2]))
    c = ((mb[0, 3], mb[0, 4]), (mb[2, 3], mb[2, 4]))
    d = ((mb[3, 3], mb[3, 4]), (mb[4, 3], mb[4, 4]))
    r_a, r_f = jnp.stack([rhs[0], rhs[2]]), rhs[3:]
    th2dd = rhs[1] / mb[1, 1]
    # Stance: the foot is held, (th1, l1) from A alone.
    qa_stance = _solve2(a, r_a)
    # Flight: eliminate the foot. D^-1 r_f and D^-1 C^T, then the Schur complement.
    d_rf = _solve2(d, r_f)
    d_ct = _solve2(d, jnp.array([[c[0][0], c[1][0]], [c[0][1], c[1][1]]]))  # D^-1 C^T
    schur = tuple(
        tuple(a[i][j] - (c[i][0] * d_ct[0, j] + c[i][1] * d_ct[1, j]) for j in range(2))
        for i in range(2)
    )
    qa_flight = _solve2(
        schur,
        r_a
        - jnp.stack([c[0][0] * d_rf[0] + c[0][1] * d_rf[1], c[1][0] * d_rf[0] + c[1][1] * d_rf[1]]),
    )
    qf_flight = d_rf - d_ct @ qa_flight
    qa = jnp.where(stance, qa_stance, qa_flight)
    qf = jnp.where(stance, 0.0, qf_flight)
    qdd = jnp.stack([qa[0], th2dd, qa[1], qf[0], qf[1]])
    lam = jnp.where(stance, mb[3:, :3] @ qdd[:3] - rhs[3:], 0.0)
    return qdd, lam


def flight_acceleration(q: jax.Array, qd: jax.Array, u1: jax.Array, p: Params) -> jax.Array:
    """qddot in flight: eq (4) with lambda = 0."""
    return acceleration(q, qd, u1, p, jnp.asarray(False))[0]


def stance_acceleration(
    q: jax.Array, qd: jax.Array, u1: jax.Array, p: Params
) -> tuple[jax.Array, jax.Array]:
    """(qddot, lambda) in stance, the foot fixed (eqs 6-12)."""
    return acceleration(q, qd, u1, p, jnp.asarray(True))


def kinetic_energy(q: jax.Array, qd: jax.Array, p: Params) -> jax.Array:
    """Kinetic energy including the inerter's 1/2 B l1dot^2 [J]."""
    return 0.5 * qd @ mass_matrix_B(q, p) @ qd


def potential_energy(q: jax.Array, p: Params) -> jax.Array:
    """Gravity (along the slope's frame) plus the leg spring [J]."""
    hip = hip_position(q)
    sp, cp = jnp.sin(p.slope), jnp.cos(p.slope)
    height = lambda x, z: cp * z - sp * x
    grav = p.g * (p.m1 * height(q[3], q[4]) + p.m2 * height(hip[0], hip[1]))
    return grav + 0.5 * p.K * (q[2] - p.l0) ** 2


def energy(q: jax.Array, qd: jax.Array, p: Params) -> jax.Array:
    """Total mechanical energy [J]; conserved when u1 = 0 in stance and in flight."""
    return kinetic_energy(q, qd, p) + potential_energy(q, p)
