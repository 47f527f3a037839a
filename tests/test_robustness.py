"""Disturbances of the step map and the robustness measures built on them.

- ``w = None`` is the undisturbed step map to the bit (values recorded before the
  disturbance existed) and ``w = 0`` the same to round-off;
- ``dP/dw`` against central differences of the step map in ``w``;
- the gait sensitivity norm's closed form (the Lyapunov equation) against the linear
  response summed to convergence, and against small nonlinear disturbances;
- its implicit gradients in K and B against central differences of the whole chain
  (the fixed point re-solved at K +- h, B +- h);
- the tolerance against independent single rollouts; the statuses.

Compilation dominates: the module compiles the two jitted step maps (with and without
``w``), the norm's program (which gives its gradients too, by central differences of
first-order passes), the exact gradient program for the comparison (forward over
forward, slow tier) and one rollout program of ``MEMBERS`` disturbances, shared by the
nonlinear check and the tolerance; the gaits come from the engine's shared program.
"""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import TraceCounter
from inerjax import gait
from inerjax import robot as hybrid
from inerjax.gait import _batches as batches
from inerjax.gait import _robustness as robustness
from inerjax.results import Result
from inerjax.robot._params import Params, batch_params

#: The paper's design and a stable one with an inerter (Floquet max 0.942 measured),
#: where central differences in B stay at B > 0; the gradients are checked there.
PAPER = Params()
GRAD_K, GRAD_B = 1611.062, 0.003
#: Central-difference steps for the gradients: measured relative errors (all six
#: outputs) 2e-8 in K and 4e-8 in B at these steps, 7.5e-7 and 4e-6 at ten times them
#: (the truncation error, ~eps^2); the floor is the fixed point's residual (~1e-13)
#: over the step.
EPS_K, EPS_B = 1e-2, 1e-6
#: An unstable gait (Floquet max 1.298 measured): its norm's series diverges.
UNSTABLE_K, UNSTABLE_B = 1500.0, 0.002

#: step_map(initial_state(), Params()) before ``w`` was added (jitted, recorded on an
#: Intel Xeon's XLA build): z_next, step length and step time (repr). Another CPU's
#: build rounds differently: one step is a few hundred Runge-Kutta stages and event
#: iterations, so the values agree to ``STEP_RTOL``, not to the bit.
RECORDED_Z_NEXT = [
    -0.03596310027859322,
    0.26823393301745635,
    0.8111743112994876,
    1.0690313279926038,
    -0.05707993317280926,
    -1.5035337358913607,
]
RECORDED_STEP_LENGTH = 0.5798841317192142
RECORDED_STEP_TIME = 0.4384694809647859
STEP_RTOL, STEP_ATOL = 1e-13, 1e-15
#: The paper's gait speed before ``w`` was added (find_gait(Params()).speed), and the
#: tolerance its solve justifies: Newton stops at a residual of 1e-10 or less (after
#: chord steps toward 1e-13), and with the dominant multiplier 0.963 the fixed point's
#: error is up to 27 times the residual, so two machines agree to about 1e-10 in the
#: speed, not to round-off (an AMD EPYC's build differs by 1.5e-12).
RECORDED_SPEED = 0.8813624120355238
SPEED_RTOL = 1e-10

#: Rollouts a call of the rollout program (shared by two tests: one compilation).
MEMBERS = 8
ROLLOUT_STEPS = 200
#: Size of the small disturbances of the nonlinear check [m, m/s].
SMALL = 1e-5
NONLINEAR_RTOL = 2e-6


@pytest.fixture(scope="module")
def gaits():
    """The paper's gait, the gradient design, the unstable design, and the gradient
    design at K +- EPS_K and B +- EPS_B: one batched solve of the engine."""
    K = [1500.0, GRAD_K, UNSTABLE_K, GRAD_K + EPS_K, GRAD_K - EPS_K, GRAD_K, GRAD_K]
    B = [0.0, GRAD_B, UNSTABLE_B, GRAD_B, GRAD_B, GRAD_B + EPS_B, GRAD_B - EPS_B]
    g = gait.find_gait(batch_params(K=np.array(K), B=np.array(B)))
    assert np.all(np.asarray(g.status) == Result.CONVERGED)
    return [(Params(K=k, B=b), np.asarray(g.z[i]), g, i) for i, (k, b) in enumerate(zip(K, B))]


@pytest.fixture(scope="module")
def step():
    return jax.jit(hybrid.step_map)


@pytest.fixture(scope="module")
def step_w():
    return jax.jit(lambda z, p, w: hybrid.step_map(z, p, w=w))


@pytest.fixture(scope="module")
def paper_sensitivity(gaits):
    p, z, _, _ = gaits[0]
    return robustness.gait_sensitivity(p, z)


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def test_w_none_is_the_undisturbed_map_and_w_zero_agrees(gaits, step, step_w):
    z0 = hybrid.initial_state()
    z_next, info = step(z0, PAPER)
    # To round-off: the default path is the program from before the disturbance.
    close = dict(rtol=STEP_RTOL, atol=STEP_ATOL)
    np.testing.assert_allclose(np.asarray(z_next), RECORDED_Z_NEXT, **close)
    np.testing.assert_allclose(float(info.step_length), RECORDED_STEP_LENGTH, **close)
    np.testing.assert_allclose(float(info.step_time), RECORDED_STEP_TIME, **close)
    g = gaits[0][2]
    np.testing.assert_allclose(float(g.speed[0]), RECORDED_SPEED, rtol=SPEED_RTOL)
    # w = 0 through the disturbed program: the same numbers to round-off, at the
    # initial state and at the fixed point.
    for z in (z0, jnp.asarray(gaits[0][1])):
        plain = _leaves(step(z, PAPER))
        zero = _leaves(step_w(z, PAPER, jnp.zeros(2)))
        for a, b in zip(plain, zero):
            np.testing.assert_allclose(b, a, rtol=STEP_RTOL, atol=STEP_ATOL)


def test_dP_dw_matches_finite_differences(gaits, step_w, paper_sensitivity):
    p, z, _, _ = gaits[0]
    lin = paper_sensitivity.linearisation
    # Central differences at eps = 1e-6: measured errors 7e-10 (dh) and 2e-10 (dv)
    # relative to each column's largest entry: rounding (~1e-13) over 2 eps, amplified
    # by the events; the truncation error is eps^2 times the curvature, 7e-6 at 1e-4.
    eps = 1e-6
    for j in range(2):
        e = np.zeros(2)
        e[j] = eps
        zp, ip = step_w(z, p, jnp.asarray(e))
        zm, im = step_w(z, p, jnp.asarray(-e))
        assert int(ip.status) == int(im.status) == Result.OK
        fd_p = (np.asarray(zp) - np.asarray(zm)) / (2 * eps)
        fd_y = np.array([ip.step_length - im.step_length, ip.step_time - im.step_time]) / (2 * eps)
        b, d = np.asarray(lin.b[:, j]), np.asarray(lin.D[:, j])
        assert np.max(np.abs(fd_p - b)) <= 1e-7 * np.max(np.abs(b))
        assert np.max(np.abs(fd_y - d)) <= 1e-7 * np.max(np.abs(d))
    # The push keeps th1dot and l1dot at lift-off and the flight's vertical motion
    # (x1 is cyclic in flight): the disturbed step's time does not change with dv.
    assert abs(float(lin.D[1, 1])) <= 1e-12


def test_closed_form_matches_the_linear_response_summed(paper_sensitivity):
    s = paper_sensitivity
    assert int(s.status) == Result.OK
    a, b, c, d = (np.asarray(x) for x in s.linearisation[2:])
    for j in range(2):
        x = b[:, j].copy()
        total = d[:, j] ** 2  # per indicator
        for _ in range(100_000):
            term = (c @ x) ** 2
            total = total + term
            x = a @ x
            if term.sum() <= 1e-18 * total.sum():
                break
        else:
            pytest.fail("the linear response did not converge")
        np.testing.assert_allclose(np.asarray(s.parts[j]) ** 2, total, rtol=1e-10)
        np.testing.assert_allclose(float(s.gsn[j]) ** 2, total.sum(), rtol=1e-10)


@pytest.mark.slow  # nonlinear rollouts (the rollout program and 200-step runs)
def test_rollouts_on_two_threads_are_one_thread_s_to_the_bit(gaits, monkeypatch):
    # Two calls of the rollout program (9 disturbances: 8 + 1) on one thread and on two.
    p, z, _, _ = gaits[0]
    ws = np.stack([np.linspace(0.0, 0.08, 9), np.zeros(9)], 1)
    runs = {}
    for threads in (1, 2):
        monkeypatch.setattr(batches, "THREADS", threads)
        runs[threads] = gait.rollouts(p, z, ws, steps=ROLLOUT_STEPS)
    for field in gait.Rollouts._fields:
        np.testing.assert_array_equal(getattr(runs[1], field), getattr(runs[2], field))
    assert np.asarray(runs[1].distance).shape == (9, ROLLOUT_STEPS + 1)


@pytest.mark.slow  # nonlinear rollouts (the rollout program and 200-step runs)
def test_closed_form_matches_small_nonlinear_disturbances(gaits, paper_sensitivity):
    # The disturbed step and 200 after it, from the nonlinear map: the indicators'
    # deviations from the undisturbed rollout (member 0, which cancels the fixed
    # point's own error) squared and summed over SMALL^2. Averaging +SMALL and -SMALL
    # cancels the first-order error of the square (2 L.Q SMALL, measured 1e-5 to 4e-4
    # one-sided), leaving O(SMALL^2); the truncation after 200 steps is -2.7e-7
    # (dh) and -2.5e-7 (dv) of the sum (the linear series cut there). Measured: at
    # most 2.4e-7 relative, the truncation; NONLINEAR_RTOL allows eight times that.
    p, z, _, _ = gaits[0]
    ws = np.zeros((MEMBERS, 2))
    ws[1:5] = [[SMALL, 0.0], [-SMALL, 0.0], [0.0, SMALL], [0.0, -SMALL]]
    r = gait.rollouts(p, z, ws, steps=ROLLOUT_STEPS)
    assert np.all(np.asarray(r.outcome[1:5]) != Result.STEP_FAILURE)
    y = np.asarray(r.indicators)
    sums = np.sum((y[1:5] - y[0]) ** 2, axis=1) / SMALL**2  # (4, indicators)
    s = paper_sensitivity
    for j, (plus, minus) in enumerate(((0, 1), (2, 3))):
        nonlinear = 0.5 * (sums[plus] + sums[minus])
        np.testing.assert_allclose(nonlinear, np.asarray(s.parts[j]) ** 2, rtol=NONLINEAR_RTOL)
        # One-sided the first-order error exceeds that: the average is what passes.
        assert np.max(np.abs(sums[plus] / np.asarray(s.parts[j]) ** 2 - 1)) > NONLINEAR_RTOL


def test_gradients_match_finite_differences(gaits):
    p, z, _, _ = gaits[1]
    sens, grads = robustness.sensitivity_gradients(p, z, ("K", "B"))
    assert int(sens.status) == Result.OK
    values = []
    for q, zq, _, _ in gaits[3:7]:
        s = robustness.gait_sensitivity(q, zq)
        assert int(s.status) == Result.OK
        values.append(np.concatenate([np.asarray(s.gsn), np.asarray(s.parts).reshape(-1)]))
    values = np.array(values)
    fd = {"K": (values[0] - values[1]) / (2 * EPS_K), "B": (values[2] - values[3]) / (2 * EPS_B)}
    for name in ("K", "B"):
        ad = np.array([float(grads[out][name]) for out in robustness.SENSITIVITY_OUTPUTS])
        np.testing.assert_allclose(ad, fd[name], rtol=1e-6)


def test_a_batch_of_sensitivity_gradients_is_each_design_s_own_call(gaits, monkeypatch):
    # Five designs on two threads (three rounds), the unstable one among them: each
    # result is that design's own sensitivity_gradients call, to the bit.
    monkeypatch.setattr(batches, "THREADS", 2)
    designs = [gaits[i][:2] for i in (0, 1, 2, 3, 5)]
    out = robustness.sensitivity_gradients_batch([p for p, _ in designs], [z for _, z in designs])
    assert len(out) == len(designs)
    for (p, z), (sens, grads) in zip(designs, out):
        own, own_grads = robustness.sensitivity_gradients(p, z, ("K", "B"))
        for a, b in zip(jax.tree.leaves(sens), jax.tree.leaves(own)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        table = lambda g: [
            [float(g[o][n]) for n in ("K", "B")] for o in robustness.SENSITIVITY_OUTPUTS
        ]
        np.testing.assert_array_equal(table(grads), table(own_grads))  # NaN where unstable
    assert [int(s.status) for s, _ in out].count(Result.NORM_DIVERGES) == 1
    with pytest.raises(ValueError, match="2 designs need 2 fixed points, got 1"):
        robustness.sensitivity_gradients_batch([designs[0][0]] * 2, [designs[0][1]])


def test_a_design_problem_skips_the_norm_of_an_unstable_trial(gaits, monkeypatch):
    # gsn_columns given the engine's floquet_max: the unstable design's norm is inf and
    # its gradient NaN without a call of the program, as the program gives them; the
    # stable designs' are the same to the bit, from one call of the two of them.
    from inerjax.design import _problem

    rows = [gaits[i] for i in (0, 1, 2)]
    theta = np.array([[float(p.K), float(p.B)] for p, *_ in rows])
    z = np.array([z for _, z, _, _ in rows])
    floquet = np.asarray(rows[0][2].floquet_max)[[i for *_, i in rows]]
    status = np.full(3, Result.CONVERGED)
    problem = _problem.DesignProblem()
    every = _problem.gsn_columns(problem, theta, status, z)
    calls, real = [], gait.sensitivity_gradients_batch

    def counted(designs, *args, **kwargs):
        calls.append(len(designs))
        return real(designs, *args, **kwargs)

    monkeypatch.setattr(gait, "sensitivity_gradients_batch", counted)
    skipped = _problem.gsn_columns(problem, theta, status, z, floquet)
    assert calls == [2] and floquet[2] >= 1.0 > max(floquet[:2])
    for a, b in zip(every, skipped):
        np.testing.assert_array_equal(a, b)
    assert skipped[0][2] == np.inf and np.all(np.isnan(skipped[1][2]))


_TWO_THREADS = """
import concurrent.futures, jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
from inerjax.gait import _robustness as rb
rng = np.random.default_rng(0)
n = 52
lins = rb.Linearisation(
    jnp.zeros((n, 6)), jnp.zeros(n, jnp.int32), jnp.asarray(0.3 * rng.standard_normal((n, 6, 6))),
    *(jnp.asarray(rng.standard_normal(s)) for s in ((n, 6, 2), (n, 2, 6), (n, 2, 2))))
norms = jax.jit(rb.point_norms)
first = np.asarray(norms(lins))
with concurrent.futures.ThreadPoolExecutor(2) as pool:
    outs = list(pool.map(lambda _: np.asarray(norms(lins)), range(100)))
print(all(np.array_equal(o, first) for o in outs))
"""


def test_point_norms_on_two_threads_do_not_wait_for_each_other():
    """The regression test of point_norms' lax.map: 52 points a call (a vmap of them is
    one batched LAPACK LU, and two such calls on two threads hang jaxlib 0.10.2 for
    ever, measured), 100 calls on two threads, in a subprocess that must finish."""
    run = subprocess.run(
        [sys.executable, "-c", _TWO_THREADS], capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip() == "True"


#: The central-difference gradients (the default) against the exact forward-over-forward
#: ones: measured 7.2e-8 relative at most (four designs, K 1500-1611 N/m, B 0-6 g, every
#: output in K and B); the bound leaves room for another CPU's rounding.
GSN_DIFFERENCE_RTOL = 5e-7


@pytest.mark.slow  # compiles the exact gradient program (forward over forward, ~45 s)
def test_gradients_by_differences_are_the_exact_ones_to_their_bound(gaits):
    for p, z, _, _ in gaits[:2]:
        _, default = robustness.sensitivity_gradients(p, z, ("K", "B"))
        sens, exact = robustness.sensitivity_gradients(p, z, ("K", "B"), method="exact")
        assert int(sens.status) == Result.OK
        for out in robustness.SENSITIVITY_OUTPUTS:
            for name in ("K", "B"):
                np.testing.assert_allclose(
                    float(default[out][name]),
                    float(exact[out][name]),
                    rtol=GSN_DIFFERENCE_RTOL,
                    err_msg=f"{out}/{name}",
                )
    with pytest.raises(ValueError, match="method"):
        robustness.sensitivity_gradients(p, z, ("K", "B"), method="adjoint")


@pytest.mark.slow  # nonlinear rollouts (the rollout program and 200-step runs)
def test_tolerance_agrees_with_independent_rollouts(gaits, step, step_w):
    # Steps up on a 6 mm grid: measured on a 2 mm grid, every size up to 36 mm is
    # survived and 38 mm is not (not recovered); here the grid has MEMBERS - 1 sizes.
    p, z, _, _ = gaits[0]
    t = gait.tolerance(p, z, "step_up", step=0.006, max_size=0.042, steps=ROLLOUT_STEPS)
    assert t.status == Result.OK
    assert len(t.sizes) == MEMBERS
    assert t.first_failure is not None and t.tolerance < t.first_failure
    assert t.tolerance > 0.0

    def survives(size):
        # One rollout, step by step, the undisturbed steps through the w = None map.
        z1, info = step_w(jnp.asarray(z), p, jnp.asarray([-size, 0.0]))
        if int(info.status) != Result.OK:
            return False
        zk = z1
        for _ in range(ROLLOUT_STEPS):
            zk, info = step(zk, p)
            if int(info.status) != Result.OK:
                return False
        return np.linalg.norm(np.asarray(zk) - z) < np.linalg.norm(np.asarray(z1) - z)

    for size in t.sizes[(t.sizes > 0) & (t.sizes <= t.tolerance + 1e-12)]:
        assert survives(float(size)), size
    assert not survives(t.first_failure)


@pytest.mark.slow  # 30 rollouts of 200 steps (the rollout program of the test above)
def test_tolerance_until_failure_is_the_full_grid_to_the_bit(gaits, monkeypatch):
    """``until_failure`` (the front's checks) stops after the slice of sizes with the
    first failure: the same tolerance, first failure and reason, and each rolled-out
    member the full grid's to the bit. One thread: slices of one batch (13 sizes), so the
    17-size grid (first failure at most 42 mm, size 7) stops after its first slice."""
    from inerjax.gait import _batches, _tolerance

    p, z, _, _ = gaits[0]
    grid = {"step": 0.006, "max_size": 0.096, "steps": ROLLOUT_STEPS}
    full = gait.tolerance(p, z, "step_up", **grid)
    monkeypatch.setattr(_batches, "THREADS", 1)
    short = gait.tolerance(p, z, "step_up", until_failure=True, **grid)
    keys = ("status", "tolerance", "first_failure", "failure_reason")
    assert [getattr(short, k) for k in keys] == [getattr(full, k) for k in keys]
    k = len(short.sizes)
    assert k == _tolerance.ROLLOUT_BATCH < len(full.sizes) and full.first_failure <= 0.042
    np.testing.assert_array_equal(short.sizes, full.sizes[:k])
    for a, b in zip(short.rollouts, full.rollouts):
        np.testing.assert_array_equal(a, np.asarray(b)[:k])


def test_statuses_instead_of_nan(gaits, paper_sensitivity):
    p, z, _, _ = gaits[2]
    with TraceCounter() as traces:
        s = robustness.gait_sensitivity(p, z)  # the paper's program, new values
    assert traces.names == []  # nothing traced: the same program, new values
    assert int(s.status) == Result.NORM_DIVERGES
    assert float(s.floquet_max) > 1.0 and np.all(np.isinf(np.asarray(s.gsn)))
    # Not a fixed point: the paper's z* for another design.
    s = robustness.gait_sensitivity(p, gaits[0][1])
    assert int(s.status) == Result.NOT_A_FIXED_POINT and np.all(np.isnan(np.asarray(s.gsn)))
    s = robustness.gait_sensitivity(p, np.full(6, np.nan))
    assert int(s.status) == Result.FAILS_AT_FIXED_POINT
    t = gait.tolerance(p, np.full(6, np.nan), "push")
    assert t.status == Result.NOT_A_FIXED_POINT and t.tolerance is None


@pytest.mark.slow
def test_gait_command_reports_the_robustness(gaits, paper_sensitivity, capsys, monkeypatch):
    """``inerjax gait --robustness --json``: the norms are the library's, and each
    tolerance is a size survived with the next grid size the first failure. The searched
    sizes are cut to 11 a kind (the default 51 cost minutes of rollouts on 2 cores; the
    same compiled rollout program as the front's checks in test_pareto.py)."""
    from inerjax.cli import main

    sizes = {"step_down": 0.02, "step_up": 0.02, "push": 0.2}
    monkeypatch.setattr(robustness, "REPORT_MAX_SIZES", sizes)
    assert main(["gait", "--robustness", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)["robustness"]
    assert {k: t["searched_to"] for k, t in r["tolerance"].items()} == sizes
    for j, d in enumerate(robustness.DISTURBANCES):
        assert r["gsn"][d]["norm"] == pytest.approx(float(paper_sensitivity.gsn[j]), rel=1e-9)
        parts = [r["gsn"][d][i] for i in robustness.INDICATORS]
        assert np.hypot(*parts) == pytest.approx(r["gsn"][d]["norm"], rel=1e-12)
    for t in r["tolerance"].values():
        assert t["tolerance"] is not None and 0.0 <= t["tolerance"] <= t["searched_to"] + 1e-12
        if t["first_failure"] is not None:
            assert t["first_failure"] == pytest.approx(t["tolerance"] + t["grid"], abs=1e-12)
