"""The running robot's equations of motion (eqs 1-12, 14-16): the inertia matrix and
bias forces against a second derivation from the Lagrangian, energy conservation
without input, the momentum laws of flight, the contact force of eqs (6)-(8), the
impact map and the validation of ``Params``."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from inerjax.robot import _hybrid as hybrid
from inerjax.robot import _model as model
from inerjax.robot._integrate import integrate
from inerjax.robot._params import PARAM_FIELDS, Params, Settings, batch_params

RNG_SEED = 20240603
N_STATES = 8

#: Designs exercised throughout: no inerter, a small one and a large one, level and
#: sloped ground, foot masses from the paper's to a heavy one.
DESIGNS = [
    {"B": 0.0, "slope": 0.0, "m1": 0.05},
    {"B": 0.0, "slope": 0.05, "m1": 0.05},
    {"B": 0.002, "slope": 0.0, "m1": 0.3},
    {"B": 0.002, "slope": 0.05, "m1": 0.05},
    {"B": 0.5, "slope": 0.0, "m1": 0.05},
    {"B": 0.5, "slope": 0.05, "m1": 0.3},
]


def design_batch(base=None, repeat=1):
    """The DESIGNS as one batched Params, each repeated ``repeat`` times."""
    fields = {k: np.repeat([d[k] for d in DESIGNS], repeat) for k in DESIGNS[0]}
    return batch_params(base, **fields)


def random_states(rng, n):
    """Generic configurations near running postures and generic velocities."""
    q = np.stack(
        [
            rng.uniform(-0.6, 0.6, n),  # th1
            rng.uniform(-1.0, 1.0, n),  # th2
            rng.uniform(0.4, 1.0, n),  # l1
            rng.uniform(-1.0, 1.0, n),  # x1
            rng.uniform(0.0, 0.3, n),  # z1
        ],
        axis=1,
    )
    qd = rng.normal(0.0, 1.5, (n, 5))
    return jnp.asarray(q), jnp.asarray(qd)


def gravity_vector(p):
    """g (sin phi, -cos phi) in the slope frame."""
    return p.g * jnp.stack([jnp.sin(p.slope), -jnp.cos(p.slope)])


# -- a second derivation: the Lagrangian by automatic differentiation -------------------


def foot_point(q):
    return q[3:5]


def hip_point(q):
    th1, _, l1, x1, z1 = q
    return jnp.stack([x1 + l1 * jnp.sin(th1), z1 + l1 * jnp.cos(th1)])


def lagrangian_kinetic(q, qd, p, with_inerter):
    """T from the kinematics: point masses at the foot and the hip, the body's rotation
    th2 with inertia I, and (optionally) the inerter's 1/2 B l1dot^2."""
    v_foot = jax.jvp(foot_point, (q,), (qd,))[1]
    v_hip = jax.jvp(hip_point, (q,), (qd,))[1]
    t = 0.5 * p.m1 * v_foot @ v_foot + 0.5 * p.m2 * v_hip @ v_hip + 0.5 * p.I * qd[1] ** 2
    if with_inerter:
        t = t + 0.5 * p.B * qd[2] ** 2
    return t


def lagrangian_gravity(q, p):
    """V_grav = -sum_i m_i g_vec . r_i."""
    g_vec = gravity_vector(p)
    return -(p.m1 * g_vec @ foot_point(q) + p.m2 * g_vec @ hip_point(q))


def lagrangian_terms(q, qd, p, with_inerter):
    """(M, H): M the Hessian of T in qdot, H the Euler-Lagrange terms without qddot,
    d/dt(dT/dqdot) - M qddot - dT/dq + dV_grav/dq."""
    t_qd = lambda q_, qd_: jax.grad(lagrangian_kinetic, 1)(q_, qd_, p, with_inerter)
    m = jax.hessian(lagrangian_kinetic, 1)(q, qd, p, with_inerter)
    dtqd_dq = jax.jacfwd(t_qd, 0)(q, qd)
    h = (
        dtqd_dq @ qd
        - jax.grad(lagrangian_kinetic, 0)(q, qd, p, with_inerter)
        + jax.grad(lagrangian_gravity)(q, p)
    )
    return m, h


@pytest.fixture(scope="module")
def states():
    rng = np.random.default_rng(RNG_SEED)
    return random_states(rng, N_STATES)


def test_mass_matrix_and_bias_forces_match_lagrangian(states):
    q, qd = states
    n = len(DESIGNS)
    p = design_batch(repeat=N_STATES)
    qb, qdb = jnp.tile(q, (n, 1)), jnp.tile(qd, (n, 1))

    def compare(q, qd, p):
        m_ref, h_ref = lagrangian_terms(q, qd, p, with_inerter=False)
        mb_ref, hb_ref = lagrangian_terms(q, qd, p, with_inerter=True)
        return (
            model.mass_matrix(q, p) - m_ref,
            model.mass_matrix_B(q, p) - mb_ref,
            model.bias_forces(q, qd, p) - h_ref,
            model.bias_forces(q, qd, p) - hb_ref,
            model.kinetic_energy(q, qd, p) - lagrangian_kinetic(q, qd, p, True),
            jnp.abs(m_ref).max() + jnp.abs(h_ref).max(),
        )

    dm, dmb, dh, dhb, dt, scale = jax.jit(jax.vmap(compare))(qb, qdb, p)
    assert float(scale.min()) > 1.0  # the comparison is not between zeros
    assert np.abs(dm).max() < 1e-12
    assert np.abs(dmb).max() < 1e-12
    assert np.abs(dh).max() < 1e-11
    # The inerter is a pure inertia: it leaves H unchanged (eq 5).
    assert np.abs(dhb).max() < 1e-11
    assert np.abs(dt).max() < 1e-12
    # And it enters M_B only at the leg-length entry, by B.
    mb_minus_m = jax.vmap(lambda q, p: model.mass_matrix_B(q, p) - model.mass_matrix(q, p))(qb, p)
    expected = np.zeros((len(qb), 5, 5))
    expected[:, 2, 2] = np.asarray(p.B)
    np.testing.assert_allclose(mb_minus_m, expected, rtol=0, atol=1e-15)


def test_mass_matrix_symmetric_positive_definite(states):
    q, _ = states
    p = design_batch(repeat=N_STATES)
    qb = jnp.tile(q, (len(DESIGNS), 1))
    mb = np.asarray(jax.vmap(model.mass_matrix_B)(qb, p))
    np.testing.assert_array_equal(mb, np.swapaxes(mb, 1, 2))
    eig = np.linalg.eigvalsh(mb)
    assert eig.min() > 0
    # Positive definite with margin: the smallest eigenvalue is of the order of the
    # foot mass (the leg is massless), not a rounding residue.
    assert eig.min() > 1e-3


def test_gravity_and_spring_are_gradients_of_potential_energy(states):
    """H(q, 0) - S tau_K = dV/dq: the potential used for the energy is the one of the
    equations of motion."""
    q, _ = states
    p = design_batch(repeat=N_STATES)
    qb = jnp.tile(q, (len(DESIGNS), 1))

    def residual(q, p):
        static = model.bias_forces(q, jnp.zeros(5), p) - model.generalized_input(q, 0.0, p)
        return static - jax.grad(model.potential_energy)(q, p)

    assert np.abs(jax.vmap(residual)(qb, p)).max() < 1e-11


def test_solve_spd(states):
    q, qd = states
    p = Params(B=0.3)
    a = jax.vmap(model.mass_matrix_B, (0, None))(q, p)
    x = jax.vmap(model.solve_spd)(a, qd)
    np.testing.assert_allclose(
        x, np.linalg.solve(np.asarray(a), np.asarray(qd)[..., None])[..., 0], rtol=1e-11
    )


# -- energy conservation without input --------------------------------------------------

ENERGY_T = 0.3  # [s]
ENERGY_STEPS = round(ENERGY_T / Settings().h)  # the step the hybrid simulation uses
ENERGY_CHUNKS = 3
#: Tolerance on |E(t) - E(0)| / max(1 J, |E(0)|) over 0.3 s of RK8 at the default h.
#: Measured at h = 2 ms: 3.2e-15 in stance and 5.1e-11 in flight, where the leg spring
#: between the foot and the body, at sqrt(K (m1 + m2) / (m1 m2)) ~ 174 rad/s with B = 0,
#: is the stiffest mode (h omega ~ 0.35); at h = 1 ms the flight drift was 1.2e-13.
ENERGY_RTOL = 2e-10


def _zero_gain_params():
    return Params(KP1=0.0, KD1=0.0, KP2=0.0, KD2=0.0)


def _energy_history(field, y0, args, energy_fn):
    def run(y0, args):
        energies = [energy_fn(y0, args)]
        y = y0
        for _ in range(ENERGY_CHUNKS):
            y = integrate(field, y, ENERGY_T / ENERGY_CHUNKS, ENERGY_STEPS // ENERGY_CHUNKS, args)
            energies.append(energy_fn(y, args))
        return jnp.stack(energies), y

    return jax.jit(jax.vmap(run))(y0, args)


def _stance_energy(y, p):
    zero = jnp.zeros(2, y.dtype)
    q = jnp.concatenate([y[:3], zero])
    qd = jnp.concatenate([y[3:], zero])
    return model.energy(q, qd, p)


def _flight_energy(y, args):
    return model.energy(y[:5], y[5:], args[0])


def _check_conserved(energies, final_state):
    assert np.all(np.isfinite(final_state))
    e = np.asarray(energies)
    scale = np.maximum(1.0, np.abs(e[:, :1]))
    drift = np.abs(e - e[:, :1]) / scale
    assert drift.max() < ENERGY_RTOL, drift.max()
    return drift.max()


def test_energy_conserved_in_stance_without_input(states):
    q, qd = states
    p = design_batch(_zero_gain_params(), repeat=N_STATES)
    n = len(DESIGNS) * N_STATES
    y0 = jnp.concatenate([q[:, :3], qd[:, :3]], axis=1)
    # Keep the leg from folding up over 0.3 s: near the spring's rest length and upright.
    y0 = y0.at[:, 0].multiply(0.5).at[:, 2].set(jnp.linspace(0.7, 0.85, N_STATES))
    y0 = jnp.tile(y0, (len(DESIGNS), 1))
    assert y0.shape == (n, 6)
    energies, y1 = _energy_history(hybrid.stance_field, y0, p, _stance_energy)
    # The motion is not trivial: the energy moves between its forms.
    assert np.abs(jax.vmap(lambda y, p: y[:3])(y1, p) - y0[:, :3]).max() > 0.05
    _check_conserved(energies, y1)


def test_energy_conserved_in_flight_without_input(states):
    q, qd = states
    p = design_batch(_zero_gain_params(), repeat=N_STATES)
    y0 = jnp.tile(jnp.concatenate([q, qd], axis=1), (len(DESIGNS), 1))
    y0 = y0.at[:, 2].set(jnp.tile(jnp.linspace(0.65, 0.85, N_STATES), len(DESIGNS)))
    alpha = jnp.full(len(y0), 0.2)  # irrelevant with KP2 = KD2 = 0
    energies, y1 = _energy_history(hybrid.flight_field, y0, (p, alpha), _flight_energy)
    assert np.abs(y1[:, 2] - y0[:, 2]).max() > 0.01
    _check_conserved(energies, y1)


def test_energy_changes_with_input():
    """The control test above can fail: with the paper's gains the hip torque does work."""
    p = Params()
    y0 = jnp.asarray([0.2, 0.3, 0.75, -1.0, 0.5, 0.0])
    e0 = _stance_energy(y0, p)
    e1 = _stance_energy(integrate(hybrid.stance_field, y0, 0.1, 100, p), p)
    assert abs(float(e1 - e0)) > 1e-3


# -- flight: momentum laws --------------------------------------------------------------


def _hip_acceleration(q, qd, qdd):
    """d/dt of the hip velocity, from the hip kinematics by automatic differentiation."""
    velocity = lambda q_, qd_: jax.jvp(hip_point, (q_,), (qd_,))[1]
    return jax.jvp(velocity, (q, qd), (qd, qdd))[1]


def _angular_momentum(q, qd, p):
    """Total angular momentum about the centre of mass [kg m^2/s] (the y component)."""
    r1, r2 = foot_point(q), hip_point(q)
    v1 = jax.jvp(foot_point, (q,), (qd,))[1]
    v2 = jax.jvp(hip_point, (q,), (qd,))[1]
    mt = p.m1 + p.m2
    rc = (p.m1 * r1 + p.m2 * r2) / mt
    vc = (p.m1 * v1 + p.m2 * v2) / mt
    cross = lambda a, b: a[0] * b[1] - a[1] * b[0]
    return p.m1 * cross(r1 - rc, v1 - vc) + p.m2 * cross(r2 - rc, v2 - vc) - p.I * qd[1]


def test_flight_momentum_laws(states):
    """In flight the hip torque, the spring and the inerter are internal (the inerter's
    generalised force on l1 alone is a pair of opposite forces along the leg): the
    total linear momentum changes at (m1 + m2) g and the angular momentum about the
    centre of mass is constant, with or without input and for any B."""
    q, qd = states
    n = len(DESIGNS) * N_STATES
    p = design_batch(repeat=N_STATES)
    qb, qdb = jnp.tile(q, (len(DESIGNS), 1)), jnp.tile(qd, (len(DESIGNS), 1))
    u1 = jnp.asarray(np.random.default_rng(RNG_SEED + 1).normal(0.0, 20.0, n)).at[:N_STATES].set(0)

    def residuals(q, qd, u1, p):
        qdd = model.flight_acceleration(q, qd, u1, p)
        momentum_rate = p.m1 * qdd[3:5] + p.m2 * _hip_acceleration(q, qd, qdd)
        linear = momentum_rate - (p.m1 + p.m2) * gravity_vector(p)
        angular = jax.jvp(lambda q_, qd_: _angular_momentum(q_, qd_, p), (q, qd), (qd, qdd))[1]
        # Eq (1) with the inerter as the force f_B = -B l1ddot of eq (3), against eq (4).
        eq1 = (
            model.mass_matrix(q, p) @ qdd
            + model.bias_forces(q, qd, p)
            - model.generalized_input(q, u1, p)
            - jnp.zeros(5).at[2].set(-p.B * qdd[2])
        )
        scale = jnp.abs(qdd).max()
        return linear, angular, eq1, scale

    linear, angular, eq1, scale = jax.jit(jax.vmap(residuals))(qb, qdb, u1, p)
    assert float(scale.min()) > 1.0
    assert np.abs(linear).max() < 1e-10
    assert np.abs(angular).max() < 1e-10
    assert np.abs(eq1).max() < 1e-10


def test_momentum_law_detects_external_torque(states):
    """The angular-momentum check can fail: a torque on th1 alone (not an internal
    pair) changes the angular momentum."""
    q, qd = states
    p = Params()
    tau = jnp.zeros(5).at[0].set(5.0)
    qdd = model.solve_spd(
        model.mass_matrix_B(q[0], p),
        model.generalized_input(q[0], 0.0, p) - model.bias_forces(q[0], qd[0], p) + tau,
    )
    rate = jax.jvp(lambda a, b: _angular_momentum(a, b, p), (q[0], qd[0]), (qd[0], qdd))[1]
    assert abs(float(rate)) > 1.0


# -- stance: the contact force of eqs (6)-(8) -------------------------------------------


def test_stance_contact_force_matches_eqs_6_to_8_and_kkt(states):
    q, qd = states
    qd = qd.at[:, 3:].set(0.0)  # the foot at rest, eqs (9)-(10)
    jc = np.zeros((2, 5))
    jc[0, 3] = jc[1, 4] = 1.0
    for d in DESIGNS:
        p = Params(**d)
        for qi, qdi in zip(np.asarray(q), np.asarray(qd)):
            u1 = -p.KP1 * qi[1] - p.KD1 * qdi[1]
            qdd, lam = model.stance_acceleration(jnp.asarray(qi), jnp.asarray(qdi), u1, p)
            mb = np.asarray(model.mass_matrix_B(qi, p))
            gamma = np.asarray(model.generalized_input(qi, u1, p) - model.bias_forces(qi, qdi, p))
            mb_inv = np.linalg.inv(mb)
            x = jc @ mb_inv @ jc.T  # eq (7); Jc_dot = 0, eq (12)
            lam_ref = -np.linalg.solve(x, jc @ mb_inv @ gamma)  # eq (6)
            qdd_ref = mb_inv @ (gamma + jc.T @ lam_ref)  # eq (4)
            kkt = np.block([[mb, -jc.T], [jc, np.zeros((2, 2))]])
            sol = np.linalg.solve(kkt, np.concatenate([gamma, np.zeros(2)]))
            scale = max(1.0, np.abs(lam_ref).max())
            np.testing.assert_allclose(lam, lam_ref, rtol=0, atol=1e-10 * scale)
            np.testing.assert_allclose(lam, sol[5:], rtol=0, atol=1e-10 * scale)
            np.testing.assert_allclose(qdd, qdd_ref, rtol=0, atol=1e-10 * scale)
            np.testing.assert_allclose(qdd, sol[:5], rtol=0, atol=1e-10 * scale)
            assert np.abs(qdd[3:]).max() == 0.0


@pytest.mark.parametrize("slope", [0.0, 0.05])
def test_static_stance_carries_the_weight(slope):
    """Standing at rest with the hip straight above the foot (th1 = -phi), the spring
    at its static compression: the ground carries the weight, lambda = -(m1+m2) g_vec,
    and nothing accelerates."""
    p = Params(slope=slope, B=0.3)
    mt = float(p.m1 + p.m2)
    l1 = float(p.l0) - float(p.m2 * p.g) / float(p.K)
    q = jnp.asarray([-slope, 0.0, l1, 0.3, 0.0])
    qdd, lam = model.stance_acceleration(q, jnp.zeros(5), 0.0, p)
    np.testing.assert_allclose(qdd, 0.0, atol=1e-12)
    np.testing.assert_allclose(lam, -mt * np.asarray(gravity_vector(p)), rtol=1e-13)
    assert float(lam[1]) > 0  # F_z is the normal force, positive when pressing


# -- the impact map, eqs (14)-(16) ------------------------------------------------------


def test_impact_map_momentum_and_energy():
    rng = np.random.default_rng(RNG_SEED + 2)
    n_states = 40
    q, qd = random_states(rng, n_states)
    qd = qd.at[:, 4].set(-jnp.abs(qd[:, 4]) - 0.1)  # the foot moving into the ground
    p = design_batch(repeat=n_states)
    qb, qdb = jnp.tile(q, (len(DESIGNS), 1)), jnp.tile(qd, (len(DESIGNS), 1))

    def impact(q, qd_minus, p):
        qd_plus, impulse = hybrid.impact_map(q, qd_minus, p)
        mb = model.mass_matrix_B(q, p)
        jump = qd_plus - qd_minus
        loss = model.kinetic_energy(q, qd_minus, p) - model.kinetic_energy(q, qd_plus, p)
        return qd_plus, impulse, mb @ jump, loss, 0.5 * jump @ mb @ jump, mb

    qd_plus, impulse, mb_jump, loss, carnot, mb = jax.jit(jax.vmap(impact))(qb, qdb, p)
    # Eq (14): the foot stops.
    assert np.abs(qd_plus[:, 3:]).max() < 1e-12
    # The impulse acts on the foot rows only: M_B (qd+ - qd-) = J_I^T lambda_I.
    assert np.abs(mb_jump[:, :3]).max() < 1e-12
    np.testing.assert_allclose(mb_jump[:, 3:], impulse, rtol=0, atol=1e-12)
    # An inelastic impact: it never adds kinetic energy, and (Carnot) it loses exactly
    # the kinetic energy of the velocity jump.
    assert np.all(loss > -1e-12)
    np.testing.assert_allclose(loss, carnot, rtol=1e-10, atol=1e-13)
    assert loss.max() > 0.01
    # Eqs (15)-(16) written out with explicit inverses.
    jc = np.zeros((2, 5))
    jc[0, 3] = jc[1, 4] = 1.0
    for k in range(0, len(qb), 7):
        mb_inv = np.linalg.inv(np.asarray(mb[k]))
        x_i = jc @ mb_inv @ jc.T
        lam_ref = -np.linalg.solve(x_i, jc @ np.asarray(qdb[k]))
        qd_ref = (np.eye(5) - mb_inv @ jc.T @ np.linalg.solve(x_i, jc)) @ np.asarray(qdb[k])
        np.testing.assert_allclose(impulse[k], lam_ref, rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(qd_plus[k], qd_ref, rtol=1e-11, atol=1e-12)


def test_impact_with_foot_at_rest_is_identity(states):
    q, qd = states
    qd = qd.at[:, 3:].set(0.0)
    p = Params(B=0.5)
    qd_plus, impulse = jax.vmap(hybrid.impact_map, (0, 0, None))(q, qd, p)
    np.testing.assert_allclose(qd_plus, qd, atol=1e-14)
    np.testing.assert_allclose(impulse, 0.0, atol=1e-14)


# -- Params: validation and no recompilation ---------------------------------------------

INVALID_VALUES = {
    **{name: [0.0, -1.0] for name in ("m1", "m2", "l0", "K", "I", "g")},
    "B": [-1e-3],
    "slope": [0.5, -0.5, 1.0],
}


@pytest.mark.parametrize("name", PARAM_FIELDS)
def test_params_validation_names_the_field(name):
    bad = [*INVALID_VALUES.get(name, []), math.nan, math.inf, -math.inf]
    pattern = rf"^\|?{name}\|? must"
    for value in bad:
        with pytest.raises(ValueError, match=pattern):
            Params(**{name: value})
        with pytest.raises(ValueError, match=pattern):
            Params().replace(**{name: value})
        with pytest.raises(ValueError, match=pattern):
            batch_params(**{name: np.array([float(getattr(Params(), name)), value])})


def test_params_accept_valid_edge_values():
    p = Params(B=0.0, slope=-0.49, KP1=0.0, KD2=3.0)
    assert float(p.slope) == -0.49 and float(p.B) == 0.0
    assert jnp.asarray(p.K).dtype == jnp.float64


def test_params_changes_do_not_recompile():
    traces = []

    def f(q, qd, p):
        traces.append(None)  # a Python side effect: runs only when tracing
        return model.energy(q, qd, p)

    f_jit = jax.jit(f)
    q, qd = jnp.asarray([0.1, 0.0, 0.7, 0.0, 0.2]), jnp.ones(5)
    values = [f_jit(q, qd, Params(K=k, B=b, slope=s)) for k, b, s in [(1500, 0, 0), (900, 2, 0.1)]]
    assert len(traces) == 1
    assert float(values[0]) != float(values[1])

    batched = jax.jit(jax.vmap(f, (None, None, 0)))
    batched(q, qd, batch_params(K=[1000.0, 2000.0], B=[0.0, 0.1]))
    batched(q, qd, batch_params(K=[500.0, 700.0], m2=[3.0, 4.0]))
    assert len(traces) == 2


def test_params_is_a_pytree_of_float_leaves():
    p = Params()
    leaves, treedef = jax.tree_util.tree_flatten(p)
    assert len(leaves) == len(PARAM_FIELDS)
    assert all(jnp.asarray(x).dtype == jnp.float64 for x in leaves)
    p2 = jax.tree_util.tree_unflatten(treedef, [x * 2 for x in leaves])
    assert float(p2.K) == 2 * float(p.K)
    g = jax.grad(lambda p: model.energy(jnp.asarray([0.1, 0, 0.7, 0, 0]), jnp.ones(5), p))(p)
    assert isinstance(g, Params) and float(g.B) == pytest.approx(0.5)  # dE/dB = l1dot^2 / 2
