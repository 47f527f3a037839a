"""Periodic gaits: fixed-point residuals, implicit gradients against finite
differences of the whole solve, the traced path (vmap of grad) against the engine,
Floquet multipliers against a finite-difference Jacobian of the Poincare map,
statuses, and that new values reuse the engine's one program.

Compilation dominates: the concrete calls all go through the gait engine's one
program (compiled once, shared with the other modules through the persistent cache);
the traced path (solve_gait under jit/vmap/grad) compiles its own and is in the slow
tier.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import inerjax.gait
from conftest import run_batch
from inerjax.gait import _batches as batches
from inerjax.gait import _engine as engine
from inerjax.gait import _gait as gait
from inerjax.results import Result
from inerjax.robot._params import Params, batch_params

# Designs on the paper's branch, B > 0 among them (B at gram scale, see issue 4).
DESIGNS_K = np.array([1500.0, 1520.0, 1560.0])
DESIGNS_B = np.array([0.0, 0.002, 0.001])
#: The traced path's floquet_max derivative against the engine's (both central
#: differences of the Jacobian, from their own forward passes).
FLOQUET_PATHS_RTOL = 1e-7
# What K = 100 N/m gives (measured: the soft leg cannot hold the body up, the hip drops
# below the fall height in the first steps).
EXPECTED_K100 = "step failure: fall"


def _speed_and_floquet(K, B):
    g = gait.solve_gait(Params(K=K, B=B))
    return jnp.stack([g.speed, g.floquet_max])


@pytest.fixture(scope="module")
def solved():
    return gait.find_gait(batch_params(K=DESIGNS_K, B=DESIGNS_B))


@pytest.fixture(scope="module")
def gradients():
    return gait.gait_gradients(batch_params(K=DESIGNS_K, B=DESIGNS_B))[1]


@pytest.fixture(scope="module")
def grads(gradients):
    return np.asarray(gradients["speed"]["K"]), np.asarray(gradients["speed"]["B"])


def test_paper_gait_converges_and_is_stable(solved, batched_step):
    assert np.all(np.asarray(solved.status) == Result.CONVERGED)
    assert np.all(np.asarray(solved.residual) <= 1e-10)
    assert bool(solved.stable[0])
    assert float(solved.floquet_max[0]) < 1.0
    # The fixed point is a fixed point of the step map itself, and the speed is
    # step length over step time of that step.
    designs = [Params(K=k, B=b) for k, b in zip(DESIGNS_K, DESIGNS_B)]
    z_next, info = run_batch(batched_step, solved.z, designs)
    np.testing.assert_allclose(np.asarray(z_next), np.asarray(solved.z), atol=1e-10)
    np.testing.assert_allclose(
        np.asarray(solved.speed), np.asarray(info.step_length / info.step_time), rtol=1e-12
    )


def test_gradients_match_finite_differences(gradients):
    # Finite differences of the whole solve (residual 1e-10 or better), with steps
    # where truncation (~eps^2) and solve noise (~1e-13 / eps) are both below 1e-7
    # relative: central in K, second-order one-sided in B (B = 0 is a design, and a
    # concrete B < 0 is refused).
    eps_k, eps_b = 1e-2, 2e-6
    n = len(DESIGNS_K)
    K = np.concatenate([DESIGNS_K + eps_k, DESIGNS_K - eps_k, DESIGNS_K, DESIGNS_K])
    B = np.concatenate([DESIGNS_B, DESIGNS_B, DESIGNS_B + eps_b, DESIGNS_B + 2 * eps_b])
    g = gait.find_gait(batch_params(K=K, B=B))
    assert np.all(np.asarray(g.status) == Result.CONVERGED)
    base = gait.find_gait(batch_params(K=DESIGNS_K, B=DESIGNS_B))
    for out, rtol in (("speed", 1e-5), ("step_length", 1e-5), ("floquet_max", 1e-5)):
        s = np.asarray(getattr(g, out)).reshape(4, n)
        s0 = np.asarray(getattr(base, out))
        np.testing.assert_allclose(gradients[out]["K"], (s[0] - s[1]) / (2 * eps_k), rtol=rtol)
        fd_b = (-3 * s0 + 4 * s[2] - s[3]) / (2 * eps_b)
        np.testing.assert_allclose(gradients[out]["B"], fd_b, rtol=rtol)


@pytest.mark.slow  # compiles the traced solve with its custom_jvp (once: one batch size)
def test_vmap_of_grad_equals_the_engine(grads, gradients):
    gk, gb = grads
    fk, fb = (np.asarray(gradients["floquet_max"][n]) for n in ("K", "B"))
    # The traced path (solve_gait's implicit custom_jvp, reverse mode, under vmap) against
    # the engine's forward-mode implicit tangents, design by design: the speed to
    # round-off, floquet_max (central differences of the Jacobian in both, each from its
    # own forward pass, the round-off over the step) to FLOQUET_PATHS_RTOL.
    vmap_jac = jax.jit(jax.vmap(jax.jacrev(_speed_and_floquet, argnums=(0, 1))))
    tk, tb = (np.asarray(t) for t in vmap_jac(jnp.asarray(DESIGNS_K), jnp.asarray(DESIGNS_B)))
    np.testing.assert_allclose(tk[:, 0], gk, rtol=1e-9)
    np.testing.assert_allclose(tb[:, 0], gb, rtol=1e-9)
    np.testing.assert_allclose(tk[:, 1], fk, rtol=FLOQUET_PATHS_RTOL)
    np.testing.assert_allclose(tb[:, 1], fb, rtol=FLOQUET_PATHS_RTOL)
    # A design without a gait: its gradient is "not available" (NaN), not a number. The
    # same batch size as above, so that the program compiled there is called again.
    bad_k = jnp.asarray([DESIGNS_K[0], 100.0, DESIGNS_K[2]])
    nk = np.asarray(vmap_jac(bad_k, jnp.asarray(DESIGNS_B))[0])
    assert np.all(np.isfinite(nk[[0, 2]])) and np.all(np.isnan(nk[1]))
    np.testing.assert_allclose(nk[[0, 2], 0], gk[[0, 2]], rtol=1e-9)


#: The bound on the central-difference Floquet derivative (the default) against the
#: exact forward-over-forward one: measured 2.7e-8 relative at most over nine designs
#: (K 1500-1611 N/m, B 0-6 g), the truncation (~h^2) and the Jacobian's round-off over h
#: at FLOQUET_STEP; the bound leaves room for another CPU's rounding.
FLOQUET_DIFFERENCE_RTOL = 2e-7


@pytest.mark.slow  # compiles the exact Floquet program (forward over forward)
def test_floquet_derivative_by_differences_is_the_exact_one_to_its_bound(gradients):
    p = batch_params(K=DESIGNS_K, B=DESIGNS_B)
    exact = engine.solve(p, floquet_method="exact")
    for k, name in enumerate(("K", "B")):
        np.testing.assert_allclose(
            np.asarray(gradients["floquet_max"][name]),
            exact.doutputs[:, -1, k],
            rtol=FLOQUET_DIFFERENCE_RTOL,
        )
    # The other outputs' derivatives do not involve the Floquet pass: the same bits.
    default = engine.solve(p)
    np.testing.assert_array_equal(default.doutputs[:, :-1], exact.doutputs[:, :-1])
    with pytest.raises(ValueError, match="floquet_method"):
        engine.solve(p, floquet_method="adjoint")


def test_floquet_multipliers_match_finite_difference_jacobian(solved, batched_step):
    z = np.asarray(solved.z[0])
    p = Params()
    eps = 1e-6
    eye = np.eye(6)
    states = np.concatenate([z + eps * eye, z - eps * eye])
    z_next, info = run_batch(batched_step, states, [p] * len(states))
    assert np.all(np.asarray(info.status) == Result.OK)
    zn = np.asarray(z_next)
    jac_fd = ((zn[:6] - zn[6:]) / (2 * eps)).T
    fd = np.sort_complex(np.linalg.eigvals(jac_fd))
    ours = np.sort_complex(np.asarray(solved.floquet[0]))
    np.testing.assert_allclose(ours, fd, atol=1e-6)
    assert abs(float(solved.floquet_max[0]) - np.max(np.abs(fd))) < 1e-6


def test_design_without_gait_reports_status_without_spoiling_neighbours(solved, grads):
    # K = 100 N/m cannot carry the robot.
    K = np.asarray([DESIGNS_K[0], 100.0, DESIGNS_K[1]])
    B = np.asarray([DESIGNS_B[0], 0.0, DESIGNS_B[1]])
    g, gr = gait.gait_gradients(batch_params(K=K, B=B))
    status = np.asarray(g.status)
    assert inerjax.gait.status_name(status[1], np.asarray(g.step_status)[1]) == EXPECTED_K100
    assert np.isnan(float(g.speed[1]))
    assert not bool(g.stable[1])
    for i, j in ((0, 0), (2, 1)):
        assert status[i] == Result.CONVERGED
        np.testing.assert_allclose(float(g.speed[i]), float(solved.speed[j]), rtol=1e-12)
    # its gradient is "not available" (NaN), its neighbours' are finite and unchanged
    gk = np.asarray(gr["speed"]["K"])
    assert np.isnan(gk[1]) and np.all(np.isfinite(gk[[0, 2]]))
    np.testing.assert_allclose(gk[[0, 2]], grads[0][[0, 1]], rtol=1e-12)


def test_invalid_parameters_in_a_batch_have_their_own_status(solved):
    # Concrete Params refuse them; rows of a design matrix (traced in the program)
    # cannot be checked on the way in, and a NaN or a negative mass gets "invalid
    # parameter", not a physical failure, without spoiling its neighbour.
    rows = np.stack([np.asarray(Params().as_vector())] * 3)
    rows[1, 3] = np.nan  # K
    rows[2, 0] = -1.0  # m1
    sol = engine.solve_vectors(rows, floquet=False)
    status = np.asarray(sol.gait.status)
    assert status[0] == Result.CONVERGED
    assert float(sol.gait.speed[0]) == pytest.approx(float(solved.speed[0]), rel=1e-12)
    assert list(status[1:]) == [inerjax.Result.INVALID_PARAMETER, inerjax.Result.INVALID_PARAMETER]
    assert np.all(np.isnan(sol.gait.speed[1:])) and np.all(np.isnan(sol.dz[1:]))
    assert inerjax.gait.status_name(inerjax.Result.INVALID_PARAMETER) == "invalid parameter"


def test_new_values_reuse_the_one_program(solved, grads):
    # find_gait and gait_gradients built the engine's programs above; new values and
    # other entry points (the optimiser's probe) must not build them again.
    before = engine.builds()
    g2, gr2 = gait.gait_gradients(Params(K=1530.0, B=0.0015))
    gait.find_gait(Params(K=1510.0))
    gait.find_gait(Params(K=1520.0, B=0.001))
    assert engine.builds() == before
    assert int(g2.status) == Result.CONVERGED
    assert all(np.isfinite(float(v)) for per in gr2.values() for v in per.values())
    with pytest.raises(ValueError, match="unknown Params field"):
        gait.gait_gradients(Params(), names=("Q",))


@pytest.mark.parametrize(
    ("m", "size", "devices"),
    [(1, 4, 1), (3, 4, 1), (1, 8, 2), (3, 8, 2), (4, 8, 2), (8, 8, 2), (5, 12, 3)],
)
def test_a_chunk_is_spread_evenly_over_the_devices(m, size, devices):
    """Every design in exactly one slot, in order within its device; the designs of a
    chunk shared out as evenly as the devices allow; a spare slot solves a design of its
    own device (where it has one), so it adds no slower member."""
    src, slots = batches.layout(m, size, devices)
    per = size // devices
    assert src.shape == (size,) and sorted(src[slots]) == list(range(m))
    assert list(src[slots]) == list(range(m))
    counts = np.bincount(slots // per, minlength=devices)
    assert counts.max() - counts[counts > 0].min() <= 1 and counts.max() == -(-m // devices)
    for k in range(devices):
        mine = set(src[slots][slots // per == k])
        if mine:
            assert set(src[k * per : (k + 1) * per]) == mine


def test_chunks_are_the_fewest_of_even_sizes():
    assert [len(c) for c in batches.chunks(9, 4)] == [3, 3, 3]
    assert [len(c) for c in batches.chunks(5, 4)] == [3, 2]
    assert [len(c) for c in batches.chunks(4, 4)] == [4]
    assert np.concatenate(batches.chunks(9, 4)).tolist() == list(range(9))


def test_threads_change_no_result(solved, monkeypatch):
    """Chunks solved at once on two threads give the results of one thread, to the bit:
    every chunk is a call of the one compiled program, and a design's result does not
    depend on the chunk it is in."""
    K = np.linspace(1500.0, 1560.0, 9)
    p = batch_params(K=K, B=np.linspace(0.0, 0.002, 9))
    solutions = []
    for threads in (1, 2):
        monkeypatch.setattr(batches, "THREADS", threads)
        solutions.append(engine.solve(p, floquet=False))
    one, two = solutions
    assert np.all(one.gait.status == Result.CONVERGED)
    for a, b in zip(one.gait, two.gait):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(one.dz, two.dz)
    np.testing.assert_array_equal(one.doutputs, two.doutputs)
    # Design 4 alone (its chunk: four copies of it) as in the middle of the call.
    alone = engine.solve(batch_params(K=K[4:5], B=np.asarray(p.B)[4:5]), floquet=False)
    for a, b in zip(alone.gait, one.gait):
        np.testing.assert_array_equal(a[0], b[4])


def test_cli_gait_json(capsys, grads, tmp_path):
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
    # a rerun in this process uses the programs built above (held in memory; a new
    # process reads them from the caches, tests/test_exported.py): the same record
    builds = engine.builds()
    assert main(["gait", "--K", str(DESIGNS_K[1]), "--B", str(DESIGNS_B[1]), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == rec
    assert engine.builds() == builds
    # a design with no gait: its missing numbers are null, strict JSON (no NaN), on
    # stdout and in config.json
    out = tmp_path / "nogait"
    assert main(["gait", "--K", "1e-3", "--json", "--out", str(out)]) == 0
    strict = json.loads(capsys.readouterr().out, parse_constant=pytest.fail)
    assert strict["status"] != "converged" and strict["residual"] is None
    assert strict["speed"] is None and strict["grad"]["speed"]["K"] is None
    config = json.loads((out / "config.json").read_text(), parse_constant=pytest.fail)
    assert config["command"] == "gait"
    # a bad value is one clear line on stderr and exit status 2
    assert main(["gait", "--K", "-3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "K must be > 0" in err[0]
