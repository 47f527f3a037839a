"""Periodic gaits: fixed-point residuals, implicit gradients against central finite
differences of the whole solve, vmap/grad consistency, Floquet multipliers against a
finite-difference Jacobian of the Poincare map, statuses, and no recompilation.

Compilation dominates: each transformed solver is compiled once per module and
reused through module-scoped fixtures; the designs are solved in batches.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from inerjax import gait, hybrid
from inerjax.params import Params, batch_params

# Designs on the paper's branch, B > 0 among them (B at gram scale, see issue 4).
DESIGNS_K = np.array([1500.0, 1520.0, 1560.0])
DESIGNS_B = np.array([0.0, 0.002, 0.001])


def _speed(K, B):
    return gait.solve_gait(Params(K=K, B=B)).speed


@pytest.fixture(scope="module")
def batched_gait():
    return jax.jit(jax.vmap(lambda K, B: gait.solve_gait(Params(K=K, B=B))))


@pytest.fixture(scope="module")
def solved(batched_gait):
    return batched_gait(jnp.asarray(DESIGNS_K), jnp.asarray(DESIGNS_B))


@pytest.fixture(scope="module")
def vmap_grad():
    return jax.jit(jax.vmap(jax.grad(_speed, argnums=(0, 1))))


@pytest.fixture(scope="module")
def grads(vmap_grad):
    gk, gb = vmap_grad(jnp.asarray(DESIGNS_K), jnp.asarray(DESIGNS_B))
    return np.asarray(gk), np.asarray(gb)


def test_paper_gait_converges_and_is_stable(solved):
    assert np.all(np.asarray(solved.status) == gait.CONVERGED)
    assert np.all(np.asarray(solved.residual) <= 1e-10)
    assert bool(solved.stable[0])
    assert float(solved.floquet_max[0]) < 1.0
    # The fixed point is a fixed point of the step map itself, and the speed is
    # step length over step time of that step.
    z_next, info = jax.jit(jax.vmap(hybrid.step_map))(
        solved.z, batch_params(K=DESIGNS_K, B=DESIGNS_B)
    )
    np.testing.assert_allclose(np.asarray(z_next), np.asarray(solved.z), atol=1e-10)
    np.testing.assert_allclose(
        np.asarray(solved.speed), np.asarray(info.step_length / info.step_time), rtol=1e-12
    )


def test_speed_gradients_match_central_differences(batched_gait, grads):
    gk, gb = grads
    # Central differences of the whole solve (residual 1e-10 or better), with steps
    # where truncation (~eps^2) and solve noise (~1e-13 / eps) are both below 1e-7
    # relative. At B = 0 the trial B - eps is slightly negative: a traced value, not
    # validated, and the model is smooth through it (M_B33 = m2 + B stays > 0).
    eps_k, eps_b = 1e-2, 2e-6
    n = len(DESIGNS_K)
    K = np.concatenate([DESIGNS_K + eps_k, DESIGNS_K - eps_k, DESIGNS_K, DESIGNS_K])
    B = np.concatenate([DESIGNS_B, DESIGNS_B, DESIGNS_B + eps_b, DESIGNS_B - eps_b])
    g = batched_gait(jnp.asarray(K), jnp.asarray(B))
    assert np.all(np.asarray(g.status) == gait.CONVERGED)
    s = np.asarray(g.speed).reshape(4, n)
    np.testing.assert_allclose(gk, (s[0] - s[1]) / (2 * eps_k), rtol=1e-5)
    np.testing.assert_allclose(gb, (s[2] - s[3]) / (2 * eps_b), rtol=1e-5)


def test_vmap_of_grad_equals_grad_design_by_design(grads):
    gk, gb = grads
    # Design by design, in forward mode (the jitted gait_gradients, also what the CLI
    # uses), against the batched reverse-mode gradients.
    for i, (K, B) in enumerate(zip(DESIGNS_K, DESIGNS_B)):
        _, g = gait.gait_gradients(Params(K=K, B=B))
        np.testing.assert_allclose(float(g["speed"]["K"]), gk[i], rtol=1e-9)
        np.testing.assert_allclose(float(g["speed"]["B"]), gb[i], rtol=1e-9)
    # grad of a batched (vmapped) objective gives the same per-design gradients.
    total = jax.jit(jax.grad(lambda K, B: jnp.sum(jax.vmap(_speed)(K, B)), argnums=(0, 1)))
    tk, tb = total(jnp.asarray(DESIGNS_K), jnp.asarray(DESIGNS_B))
    np.testing.assert_allclose(np.asarray(tk), gk, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(tb), gb, rtol=1e-9)


def test_floquet_multipliers_match_finite_difference_jacobian(solved):
    z = np.asarray(solved.z[0])
    p = Params()
    eps = 1e-6
    eye = np.eye(6)
    states = np.concatenate([z + eps * eye, z - eps * eye])
    z_next, info = jax.jit(jax.vmap(hybrid.step_map, in_axes=(0, None)))(jnp.asarray(states), p)
    assert np.all(np.asarray(info.status) == hybrid.OK)
    zn = np.asarray(z_next)
    jac_fd = ((zn[:6] - zn[6:]) / (2 * eps)).T
    fd = np.sort_complex(np.linalg.eigvals(jac_fd))
    ours = np.sort_complex(np.asarray(solved.floquet[0]))
    np.testing.assert_allclose(ours, fd, atol=1e-6)
    assert abs(float(solved.floquet_max[0]) - np.max(np.abs(fd))) < 1e-6


def test_design_without_gait_reports_status_without_spoiling_neighbours(
    batched_gait, solved, vmap_grad
):
    # K = 100 N/m cannot carry the robot: the leg collapses or the body falls.
    K = jnp.asarray([DESIGNS_K[0], 100.0, DESIGNS_K[1]])
    B = jnp.asarray([DESIGNS_B[0], 0.0, DESIGNS_B[1]])
    g = batched_gait(K, B)
    status = np.asarray(g.status)
    assert status[1] != gait.CONVERGED
    name = gait.status_name(status[1], np.asarray(g.step_status)[1])
    assert name.startswith(("step failure", "no gait", "not converged"))
    assert np.isnan(float(g.speed[1]))
    assert not bool(g.stable[1])
    for i, j in ((0, 0), (2, 1)):
        assert status[i] == gait.CONVERGED
        np.testing.assert_allclose(float(g.speed[i]), float(solved.speed[j]), rtol=1e-12)
    # its gradient is "not available" (NaN), its neighbours' are finite
    gk, _ = vmap_grad(K, B)
    gk = np.asarray(gk)
    assert np.isnan(gk[1]) and np.all(np.isfinite(gk[[0, 2]]))


def test_gait_gradients_and_no_recompile(solved, grads):
    # gait_gradients was compiled by the test above; new values must not recompile.
    size = gait._gait_gradients_jit._cache_size()
    g2, gr2 = gait.gait_gradients(Params(K=1530.0, B=0.0015))
    assert gait._gait_gradients_jit._cache_size() == size
    assert int(g2.status) == gait.CONVERGED
    assert all(np.isfinite(float(v)) for per in gr2.values() for v in per.values())
    size = gait._find_gait._cache_size()
    gait.find_gait(Params(K=1510.0))
    gait.find_gait(Params(K=1520.0, B=0.001))
    assert gait._find_gait._cache_size() <= size + 1
    with pytest.raises(ValueError, match="unknown Params field"):
        gait.gait_gradients(Params(), names=("Q",))


def test_cli_gait_json(capsys, grads):
    import json

    from inerjax.cli import main

    assert main(["gait", "--K", str(DESIGNS_K[1]), "--B", str(DESIGNS_B[1]), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["status"] == "converged" and rec["converged"] and rec["stable"]
    assert rec["residual"] <= 1e-10
    assert len(rec["floquet"]) == 6 and all(len(f) == 2 for f in rec["floquet"])
    assert max(abs(complex(*f)) for f in rec["floquet"]) == pytest.approx(rec["floquet_max"])
    gk, gb = grads
    assert rec["grad"]["speed"]["K"] == pytest.approx(gk[1], rel=1e-9)
    assert rec["grad"]["speed"]["B"] == pytest.approx(gb[1], rel=1e-9)
    assert set(rec["grad"]) == {"speed", "step_length", "step_time", "floquet_max"}
    # a rerun reads the traced program back from the cache (inerjax.exported): same record
    assert main(["gait", "--K", str(DESIGNS_K[1]), "--B", str(DESIGNS_B[1]), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == rec
    # a bad value is one clear line on stderr and exit status 2
    assert main(["gait", "--K", "-3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "K must be > 0" in err[0]
