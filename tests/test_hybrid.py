"""The hybrid running cycle (eqs 13-21): the step map's derivatives against central
finite differences, its batching, the implicit-function derivatives of the lift-off
and touch-down times, the exact location of the events, the energy balance of a
whole step, and the failure statuses.

Compilation dominates the run time, so the module uses two compiled functions: the
session's batched step map (``conftest.batched_step``, a fixed batch of ``BATCH``
members, padded; shared with test_gait.py) and its own forward-mode Jacobian with
respect to the state and every parameter.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import ROOT, TraceCounter, load_module, run_batch
from conftest import STEP_BATCH as BATCH
from inerjax.results import Result
from inerjax.robot import _control as control
from inerjax.robot import _hybrid as hybrid
from inerjax.robot import _model as model
from inerjax.robot._integrate import integrate
from inerjax.robot._params import PARAM_FIELDS, Params, Settings, batch_params

#: The design at which derivatives are checked: the paper's with a small inerter, so
#: that central differences in B stay at B > 0.
DESIGN = Params(B=0.05)
BURN_IN_STEPS = 20
H = Settings().h

#: Central-difference steps: absolute for the state and B, relative for K and slope.
FD_EPS = 1e-6
#: Column-wise tolerance max_i |FD - AD| / max_i |AD|. Measured with FD_EPS = 1e-6:
#: 1.0e-7 after the burn-in, 6.8e-8 from the paper's initial state. The floor is
#: set by rounding in the map (about 1e-13 relative, amplified by the events) over
#: 2 FD_EPS; at 1e-4 the truncation error (curvature in l1 and B) is 2e-4 to 1e-3.
FD_RTOL = 1e-6


def take(tree, i):
    """Member ``i`` of a batched pytree."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def step_outputs(z, p):
    """The step map's outputs that are smooth in (z, p): the next state, the stance and
    flight times and the step length; with the full result as auxiliary data."""
    z_next, info = hybrid.step_map(z, p)
    out = jnp.concatenate(
        [z_next, jnp.stack([info.stance_time, info.flight_time, info.step_length])]
    )
    return out, (out, z_next, info)


OUT_STANCE_TIME, OUT_FLIGHT_TIME = 6, 7


@pytest.fixture(scope="module")
def step_jacobian():
    """(z, p) -> ((d out/dz, d out/dp as Params), (out, z_next, info)), one design."""
    return jax.jit(jax.jacfwd(step_outputs, argnums=(0, 1), has_aux=True))


@pytest.fixture(scope="module")
def burned_in(batched_step):
    """DESIGN's post-impact state after BURN_IN_STEPS steps from the paper's initial
    state, near its periodic gait (the first steps are strongly transient)."""
    z = hybrid.initial_state()
    for _ in range(BURN_IN_STEPS):
        (z_next, info) = run_batch(batched_step, [z], [DESIGN])
        assert info.status[0] == Result.OK
        z = z_next[0]
    return jnp.asarray(z)


# -- derivatives of the step map ---------------------------------------------------------

Z_NAMES = ("th1", "th2", "l1", "th1dot", "th2dot", "l1dot")
FD_PARAMS = {"K": 1500.0, "B": 1.0, "slope": 1.0}  # scale of each parameter's FD step


def central_differences(batched_step, z, p):
    """Central differences of step_outputs along the state's unit vectors and the
    parameters in FD_PARAMS: a (6 + len(FD_PARAMS), 9) array, one row per direction."""
    z = np.asarray(z)
    steps, zs, ps = [], [], []
    for j in range(6):
        dz = np.zeros(6)
        dz[j] = FD_EPS
        steps.append(FD_EPS)
        zs += [z + dz, z - dz]
        ps += [p, p]
    for name, scale in FD_PARAMS.items():
        d = FD_EPS * scale
        value = float(getattr(p, name))
        steps.append(d)
        zs += [z, z]
        ps += [p.replace(**{name: value + d}), p.replace(**{name: value - d})]
    z_next, info = run_batch(batched_step, zs, ps)
    out = np.concatenate(
        [z_next, np.stack([info.stance_time, info.flight_time, info.step_length], 1)], 1
    )
    assert np.all(info.status == Result.OK)
    return (out[0::2] - out[1::2]) / (2.0 * np.asarray(steps)[:, None])


def forward_mode_rows(step_jacobian, z, p):
    (jz, jp), _ = step_jacobian(z, p)
    rows = [np.asarray(jz).T] + [np.asarray(getattr(jp, n))[None] for n in FD_PARAMS]
    return np.concatenate(rows)


@pytest.mark.parametrize("where", ["initial", "burned_in"])
def test_step_map_jacobian_matches_central_differences(
    where, batched_step, step_jacobian, burned_in
):
    z = hybrid.initial_state() if where == "initial" else burned_in
    fd = central_differences(batched_step, z, DESIGN)
    ad = forward_mode_rows(step_jacobian, z, DESIGN)
    assert np.all(np.isfinite(ad))
    scale = np.abs(ad).max(axis=1)
    assert scale.min() > 1e-5  # every direction moves the map
    err = np.abs(fd - ad).max(axis=1) / scale
    assert err.max() < FD_RTOL, dict(zip([*Z_NAMES, *FD_PARAMS], err))


def test_step_jacobian_wrt_every_parameter_is_finite(step_jacobian, burned_in):
    (_, jp), _ = step_jacobian(burned_in, DESIGN)
    for name in PARAM_FIELDS:
        assert np.all(np.isfinite(np.asarray(getattr(jp, name)))), name
    # The flight-phase gains act before the next touch-down; the stance gains too.
    for name in ("K", "B", "KP1", "KD1", "KP2", "KD2", "l0", "slope"):
        assert np.abs(np.asarray(getattr(jp, name))).max() > 1e-6, name


# -- batching ----------------------------------------------------------------------------

#: A 4 x 4 grid of designs in (K, B): one full batch.
BATCH_K = [1400.0, 1466.0, 1533.0, 1600.0]
BATCH_B = [0.0, 0.05, 0.2, 0.5]


def assert_same_step(batch_member, single, rtol=1e-11):
    """One member of a batched result against a single-design result: the same
    arithmetic up to the compiler's choices (fusion, vectorised reductions), so equal to
    round-off as the step amplifies it (measured 3.8e-12 at most)."""
    (z_b, info_b), (z_s, info_s) = batch_member, single
    assert int(info_b.status) == int(info_s.status)
    for name, a, b in [("z_next", z_b, z_s), *zip(hybrid.StepInfo._fields, info_b, info_s)]:
        a, b = np.asarray(a), np.asarray(b)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=name)
        np.testing.assert_allclose(a, b, rtol=rtol, atol=1e-13, equal_nan=True, err_msg=name)


@pytest.fixture(scope="module")
def design_sweep(batched_step, burned_in):
    """One step from the burned-in state for each design of the (K, B) grid, batched."""
    k, b = np.meshgrid(BATCH_K, BATCH_B, indexing="ij")
    designs = batch_params(DESIGN, K=k.ravel(), B=b.ravel())
    z_next, info = batched_step(jnp.tile(burned_in, (BATCH, 1)), designs)
    return designs, np.asarray(z_next), jax.tree_util.tree_map(np.asarray, info)


def test_vmap_over_designs_equals_single_designs(
    design_sweep, batched_step, step_jacobian, burned_in
):
    designs, z_next, info = design_sweep
    assert np.all(info.status == Result.OK)
    assert np.all(np.isfinite(z_next))
    # The designs differ: K and B change the step (the paper's Figs 7-15).
    assert np.ptp(info.stance_time) > 1e-3 and np.ptp(info.step_length) > 1e-3
    # New values in the same shapes reuse the compiled functions: after the first
    # design, nothing is traced again.
    step_jacobian(burned_in, take(designs, 0))
    with TraceCounter() as traces:
        for i in range(BATCH):
            _, (_, z_single, info_single) = step_jacobian(burned_in, take(designs, i))
            assert_same_step(take((z_next, info), i), (z_single, info_single))
    assert traces.names == []


@jax.jit
def _impact_and_loss(y_td, p):
    qd_plus, _ = hybrid.impact_map(y_td[:5], y_td[5:], p)
    ke = lambda qd: model.kinetic_energy(y_td[:5], qd, p)
    return qd_plus, ke(y_td[5:]) - ke(qd_plus)


def test_step_map_assembly(step_jacobian, burned_in):
    """The step's outputs are the pieces they claim to be: the next state is the
    impact map (eqs 14-16) applied to the touch-down state, the loss is its
    kinetic-energy drop, and the step's length and time add up."""
    _, (_, z_next, info) = step_jacobian(burned_in, DESIGN)
    y_td = info.touchdown_state
    qd_plus, loss = _impact_and_loss(y_td, DESIGN)
    np.testing.assert_allclose(z_next[:3], y_td[:3], rtol=1e-14)
    np.testing.assert_allclose(z_next[3:], qd_plus[:3], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(info.impact_loss, loss, rtol=1e-12)
    assert float(info.impact_loss) > 0
    np.testing.assert_allclose(info.step_time, info.stance_time + info.flight_time, rtol=1e-15)
    np.testing.assert_allclose(info.step_length, y_td[3], rtol=1e-15)
    np.testing.assert_allclose(info.speed, info.step_length / info.step_time, rtol=1e-15)
    # Eqs (20)-(21) from this stance's touch-down and lift-off postures, L = l0.
    c = info.l_td * np.sin(-info.theta_td) + info.l_lo * np.sin(info.theta_lo)
    np.testing.assert_allclose(info.alpha, -np.arcsin(c / (2 * float(DESIGN.l0))), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(info.liftoff_state)[[0, 2]], [info.theta_lo, info.l_lo])
    # Running forward: lift-off ahead of the foot, touch-down behind, foot clear.
    assert info.theta_lo > 0 > info.theta_td and info.step_length > 0
    assert info.foot_clearance > 0.01 and 0 < info.max_compression < 0.2


@jax.jit
def _step_energy(z, p):
    zero = jnp.zeros(2, z.dtype)
    return model.energy(jnp.concatenate([z[:3], zero]), jnp.concatenate([z[3:], zero]), p)


def test_step_energy_balance_without_input(batched_step, burned_in):
    """With every gain zero (u1 = 0) the energy is conserved in stance and in flight, so
    over one step it changes only by the impact loss and by the descent of the foot
    down the slope: E(z_next) = E(z) - impact_loss + (m1 + m2) g sin(phi) step_length,
    since each step measures from its own foot point."""
    designs = [
        DESIGN.replace(KP1=0.0, KD1=0.0, KP2=0.0, KD2=0.0, B=b, slope=s)
        for b in (0.0, 0.05, 0.5)
        for s in (0.0, 0.008, 0.05)
    ]
    z_next, info = run_batch(batched_step, [burned_in] * len(designs), designs)
    assert np.all(info.status == Result.OK)
    for i, p in enumerate(designs):
        e0, e1 = float(_step_energy(burned_in, p)), float(_step_energy(z_next[i], p))
        descent = float((p.m1 + p.m2) * p.g * jnp.sin(p.slope)) * info.step_length[i]
        assert info.impact_loss[i] > 1e-3
        # Measured: 1e-13 J on E ~ 44 J.
        np.testing.assert_allclose(e1, e0 - info.impact_loss[i] + descent, rtol=0, atol=1e-11)


def _scipy_reference():
    """benchmarks/scipy_reference.py: the model written again in NumPy/SciPy, without
    inerjax (solve_ivp DOP853 with event functions), loaded from its file under its
    own module name."""
    return load_module("inerjax_scipy_reference", ROOT / "benchmarks" / "scipy_reference.py")


def test_step_matches_independent_scipy_reference(batched_step, burned_in):
    """One step of the paper design and of DESIGN, from the burned-in state and from
    the paper's initial state, against the independent SciPy implementation at
    rtol 1e-12, atol 1e-14. Measured (h = 2 ms): state within 2.0e-11, step time,
    step length and stance time within 3.5e-12 relative."""
    ref = _scipy_reference()
    starts = [np.asarray(burned_in), np.asarray(hybrid.initial_state())]
    designs = [Params(), DESIGN]
    cases = [(z, p) for z in starts for p in designs]
    z_next, info = run_batch(batched_step, [z for z, _ in cases], [p for _, p in cases])
    assert np.all(info.status == Result.OK)
    for i, (z, p) in enumerate(cases):
        zr, ir = ref.step_map(z, ref.params(K=float(p.K), B=float(p.B)), rtol=1e-12, atol=1e-14)
        assert ir["status"] == "ok"
        np.testing.assert_allclose(z_next[i], zr, rtol=0, atol=2e-10)
        for name in ("step_time", "step_length", "stance_time"):
            np.testing.assert_allclose(getattr(info, name)[i], ir[name], rtol=3e-11)


# -- the events: located exactly, and their times' implicit derivatives -------------------

#: The independent re-integrations: a fixed number of steps over [0, t], h ~ 0.2 ms
#: over a stance or a flight (not the step map's 2 ms grid).
FINE_STEPS = 1000
#: Event times against bisection on the re-integration [s]; measured 3.6e-14 s for
#: lift-off and for touch-down.
EVENT_TIME_TOL = 1e-12
#: Forward-mode event-time derivatives against the implicit-function formula on the
#: re-integration; measured 6e-15 (lift-off) and 9e-13 (touch-down) relative with the
#: step map at h = 1 ms, 1.7e-10 (touch-down) at the default h = 2 ms: the two
#: integrations' own discretisation error, not the formula's.
IFT_RTOL = 1e-9


def _stance_flow(z, p, t):
    y = integrate(hybrid.stance_field, z, t, FINE_STEPS, p)
    return y, y


def _flight_flow(y0, alpha, p, t):
    y = integrate(hybrid.flight_field, y0, t, FINE_STEPS, (p, alpha))
    return y, y


# The flows at a fixed time t with their forward sensitivities (Jacobians), and the
# flows alone for the bisections.
_stance_flow_jac = jax.jit(jax.jacfwd(_stance_flow, argnums=(0, 1), has_aux=True))
_flight_flow_jac = jax.jit(jax.jacfwd(_flight_flow, argnums=(0, 1, 2), has_aux=True))
_stance_flow_jit = jax.jit(lambda z, p, t: _stance_flow(z, p, t)[0])
_flight_flow_jit = jax.jit(lambda y0, alpha, p, t: _flight_flow(y0, alpha, p, t)[0])
_liftoff_event = jax.jit(hybrid.liftoff_event)
_liftoff_event_grad = jax.jit(jax.grad(hybrid.liftoff_event, argnums=(0, 1)))
_stance_field = jax.jit(hybrid.stance_field)


def _flight_initial_state(y_lo):
    zero2 = jnp.zeros(2, y_lo.dtype)
    return jnp.concatenate([y_lo[:3], zero2, y_lo[3:], zero2])


def _bisect(fn, lo, hi, tol=1e-13):
    f_lo = fn(lo)
    assert f_lo * fn(hi) < 0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        f_mid = fn(mid)
        if (f_mid > 0) == (f_lo > 0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def liftoff_by_bisection(z, p, lo, hi):
    """The lift-off time by bisection on F_z(t) of the fine re-integration."""
    return _bisect(lambda t: float(_liftoff_event(_stance_flow_jit(z, p, t), p)), lo, hi)


@pytest.fixture(scope="module")
def event_case(step_jacobian, burned_in):
    (jz, jp), (_, _, info) = step_jacobian(burned_in, DESIGN)
    return {"jz": np.asarray(jz), "jk": np.asarray(jp.K), "info": info}


def test_events_are_located_exactly(event_case, design_sweep):
    info = event_case["info"]
    assert abs(float(_liftoff_event(info.liftoff_state, DESIGN))) < 1e-9  # [N]
    assert abs(float(info.touchdown_state[4])) < 1e-12  # [m]
    # Over the batch of designs too.
    designs, _, infos = design_sweep
    f_z = jax.jit(jax.vmap(hybrid.liftoff_event))(jnp.asarray(infos.liftoff_state), designs)
    assert np.abs(f_z).max() < 1e-9
    assert np.abs(infos.touchdown_state[:, 4]).max() < 1e-12
    assert np.all(infos.touchdown_state[:, 9] < 0)  # the foot lands moving down


def test_event_times_match_bisection_on_fine_integration(event_case, burned_in):
    """The event times against bisection on a re-integration with a different, finer
    step: lift-off where F_z(t) = 0, touch-down where z1(t) = 0."""
    info = event_case["info"]
    t_lo, t_f = float(info.stance_time), float(info.flight_time)
    t_lo_ref = liftoff_by_bisection(burned_in, DESIGN, t_lo - 5e-3, t_lo + 5e-3)
    assert abs(t_lo - t_lo_ref) < EVENT_TIME_TOL, t_lo - t_lo_ref

    y_f0 = _flight_initial_state(info.liftoff_state)

    def z1(t):
        return float(_flight_flow_jit(y_f0, info.alpha, DESIGN, t)[4])

    t_f_ref = _bisect(z1, t_f - 5e-3, t_f + 5e-3)
    assert abs(t_f - t_f_ref) < EVENT_TIME_TOL, t_f - t_f_ref


def test_liftoff_time_derivative_is_the_implicit_function_formula(event_case, burned_in):
    """d t_lo = -(dF_z/dy . dy + dF_z/dK dK) / (dF_z/dy . f(y_lo)), with dy the forward
    sensitivity of the stance flow at the fixed time t_lo, against the derivative of
    StepInfo.stance_time that forward mode gives through the event locator."""
    info, jz, jk = event_case["info"], event_case["jz"], event_case["jk"]
    (dy_dz, dy_dp), y_lo = _stance_flow_jac(burned_in, DESIGN, info.stance_time)
    np.testing.assert_allclose(y_lo, info.liftoff_state, rtol=0, atol=1e-12)
    df_dy, df_dp = _liftoff_event_grad(y_lo, DESIGN)
    rate = df_dy @ _stance_field(y_lo, DESIGN)
    assert rate < 0  # F_z crosses zero downward
    dt_dz = -(df_dy @ dy_dz) / rate
    dt_dk = -(df_dy @ dy_dp.K + df_dp.K) / rate
    np.testing.assert_allclose(jz[OUT_STANCE_TIME], dt_dz, rtol=IFT_RTOL, atol=1e-13)
    np.testing.assert_allclose(jk[OUT_STANCE_TIME], dt_dk, rtol=IFT_RTOL)
    assert np.abs(dt_dz).max() > 1e-3 and abs(float(dt_dk)) > 1e-6


def test_touchdown_time_derivative_is_the_implicit_function_formula(event_case, burned_in):
    """d t_f = -d z1(t_f) / z1dot(t_f), where d z1(t_f) is the sensitivity of the flight
    flow at fixed time to its initial state (the lift-off state, moved by the lift-off
    time's own derivative), to alpha (eqs 20-21) and to K."""
    info, jz, jk = event_case["info"], event_case["jz"], event_case["jk"]
    p = DESIGN

    # The lift-off state's total derivative: flow sensitivity plus f(y_lo) dt_lo.
    (dy_dz, dy_dp), y_lo = _stance_flow_jac(burned_in, p, info.stance_time)
    f_lo = np.asarray(_stance_field(y_lo, p))
    dylo_dz = np.asarray(dy_dz) + np.outer(f_lo, jz[OUT_STANCE_TIME])
    dylo_dk = np.asarray(dy_dp.K) + f_lo * jk[OUT_STANCE_TIME]

    # alpha of eqs (20)-(21) from the touch-down posture (z) and the lift-off one.
    def alpha_of(z, y_lo):
        return control.desired_leg_angle(z[0], z[2], y_lo[0], y_lo[2], p)[0]

    da_dz, da_dylo = jax.jit(jax.grad(alpha_of, argnums=(0, 1)))(burned_in, y_lo)
    dalpha_dz = np.asarray(da_dz) + np.asarray(da_dylo) @ dylo_dz
    dalpha_dk = np.asarray(da_dylo) @ dylo_dk
    alpha = alpha_of(burned_in, y_lo)
    np.testing.assert_allclose(alpha, info.alpha, rtol=1e-11)

    y_f0 = _flight_initial_state(y_lo)
    (jy, ja, jpf), y_td = _flight_flow_jac(y_f0, alpha, p, info.flight_time)
    # The step map's integration error at the default h = 2 ms: measured 4.2e-11.
    np.testing.assert_allclose(y_td, info.touchdown_state, rtol=0, atol=1e-10)
    embed = np.asarray(jax.jacfwd(_flight_initial_state)(y_lo))  # (10, 6)
    dytd_dz = np.asarray(jy) @ embed @ dylo_dz + np.outer(np.asarray(ja), dalpha_dz)
    dytd_dk = np.asarray(jy) @ embed @ dylo_dk + np.asarray(ja) * dalpha_dk + np.asarray(jpf.K)
    z1_rate = float(y_td[9])
    assert z1_rate < 0
    dtf_dz = -dytd_dz[4] / z1_rate
    dtf_dk = -dytd_dk[4] / z1_rate
    np.testing.assert_allclose(jz[OUT_FLIGHT_TIME], dtf_dz, rtol=IFT_RTOL, atol=1e-13)
    np.testing.assert_allclose(jk[OUT_FLIGHT_TIME], dtf_dk, rtol=IFT_RTOL)
    assert np.abs(dtf_dz).max() > 1e-3


# -- failures: a status per member, never an exception -----------------------------------

STANDING = [0.0, 0.0, 0.8 - 5.0 * 9.8 / 1500.0, 0.0, 0.0, 0.0]

#: (name, post-impact state, design changes, expected status)
FAILURES = [
    ("soft spring: the body sinks to the ground", None, {"K": 100.0}, Result.FALL),
    ("short natural length: the leg is pulled shut", None, {"l0": 0.2}, Result.COLLAPSE),
    ("soft spring: the foot drags below the ground", None, {"K": 400.0}, Result.SCUFF),
    ("long natural length: launched for over 3 s", None, {"l0": 2.0}, Result.NO_TOUCHDOWN),
    ("standing still at equilibrium", STANDING, {"slope": 0.0}, Result.NO_LIFTOFF),
    # A leg touching down stretched (0.8 m, l0 = 0.5 m) 1.3 rad behind the hip. The
    # ground first has to pull (F_z < 0, the guard is not armed), then carries the
    # body over the foot; c of eq (20) is 1.02 m > 2 l0. A random search over 2048
    # states and designs found no out-of-domain alpha that starts with F_z > 0.
    (
        "stretched leg far behind: c > 2 l0",
        [-1.3, 0.0, 0.8, 4.0, 0.0, -4.0],
        {"l0": 0.5},
        Result.ALPHA_DOMAIN,
    ),
]


@pytest.fixture(scope="module")
def failure_batch(batched_step, burned_in):
    """Failing designs interleaved with good ones in one batch."""
    zs, ps, expected = [], [], []
    good = [DESIGN.replace(K=k, B=b) for k, b in [(1500.0, 0.05), (1450.0, 0.3), (1550.0, 0.0)]]
    for i, (_, z, changes, status) in enumerate(FAILURES):
        zs.append(np.asarray(hybrid.initial_state() if z is None else z))
        ps.append(Params().replace(**changes))
        expected.append(status)
        zs.append(np.asarray(burned_in))
        ps.append(good[i % len(good)])
        expected.append(Result.OK)
    z_next, info = run_batch(batched_step, zs, ps)
    return zs, ps, np.asarray(expected), z_next, info


def test_failure_statuses(failure_batch):
    _, _, expected, z_next, info = failure_batch
    names = [Result.message_of(s) for s in info.status]
    assert list(info.status) == list(expected), names
    failed = expected != Result.OK
    # A failed step reports NaN, never a number that could be mistaken for a result.
    assert np.all(np.isnan(z_next[failed]))
    for field in ("stance_time", "flight_time", "step_time", "speed", "impact_loss"):
        values = getattr(info, field)
        assert np.all(np.isnan(values[failed])), field
        assert np.all(np.isfinite(values[~failed])), field
    assert np.all(np.isfinite(z_next[~failed]))


def test_failure_diagnostics_explain_the_status(failure_batch):
    zs, ps, expected, _, info = failure_batch
    settings = Settings()
    for i, status in enumerate(expected):
        p = ps[i]
        if status == Result.SCUFF:  # the stance ended; the foot dipped too deep
            assert info.dip_depth[i] > settings.scuff_depth
        if status == Result.ALPHA_DOMAIN:  # |c / 2L| > 1 in eq (21), re-derived
            z = jnp.asarray(zs[i])
            t_lo = liftoff_by_bisection(z, p, 0.1, 0.2)  # F_z > 0 at 0.1 s, < 0 at 0.2 s
            y_lo = np.asarray(_stance_flow_jit(z, p, t_lo))
            c = zs[i][2] * np.sin(-zs[i][0]) + y_lo[2] * np.sin(y_lo[0])
            assert abs(c) > 2 * float(p.l0)
        if status == Result.NO_TOUCHDOWN:  # a proper lift-off, then no landing
            assert np.isfinite(info.theta_lo[i]) and info.l_lo[i] > float(p.l0) - 0.01
        if status == Result.NO_LIFTOFF:  # it carries its weight, F_z = (m1 + m2) g
            f_z = _liftoff_event(jnp.asarray(zs[i]), p)
            np.testing.assert_allclose(f_z, float((p.m1 + p.m2) * p.g), rtol=1e-12)
        if status in (Result.FALL, Result.COLLAPSE, Result.NO_LIFTOFF):
            assert np.isnan(info.theta_lo[i])  # the stance never ended


def test_failed_members_do_not_spoil_their_neighbours(failure_batch, step_jacobian):
    zs, ps, _, z_next, info = failure_batch
    for i in range(len(zs)):
        _, (_, z_single, info_single) = step_jacobian(jnp.asarray(zs[i]), ps[i])
        member = take((z_next, info), i)
        assert_same_step(member, (z_single, info_single))


def test_desired_leg_angle_outside_domain_is_flagged_and_finite():
    p = Params()
    alpha, ok = control.desired_leg_angle(-1.3, 1.2, 1.3, 1.2, p)
    assert not bool(ok) and np.isfinite(float(alpha))
    grad = jax.grad(lambda t: control.desired_leg_angle(t, 1.2, 1.3, 1.2, p)[0])(-1.3)
    assert np.isfinite(float(grad))
    alpha, ok = control.desired_leg_angle(-0.2, 0.8, 0.3, 0.8, p)
    c = 0.8 * np.sin(0.2) + 0.8 * np.sin(0.3)
    assert bool(ok) and float(alpha) == pytest.approx(-np.arcsin(c / 1.6), rel=1e-14)
