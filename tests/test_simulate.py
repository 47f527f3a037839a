"""Rollouts (simulate.py) and the ``inerjax simulate`` command: a rollout is the step map
iterated, a failure ends it with the earlier steps kept, the re-integrated step
trajectory meets the step map's lift-off and touch-down states, and the command writes
its run folder and reports failures.

The compiled rollout is shared: every rollout here (and in the command) uses 20 steps
and the default Settings, so ``simulate`` compiles once for the module.
"""

import csv
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from conftest import TraceCounter, assert_columns_described
from inerjax import (
    Params,
    batch_params,
    initial_state,
    rollout_trajectory,
    simulate,
    step_map,
    step_trajectory,
)
from inerjax.cli import main
from inerjax.results import Result
from inerjax.robot._model import hip_position
from inerjax.robot._params import Settings
from inerjax.robot._simulate import SCAN_STEPS

STEPS = 20
#: With K = 800 N/m the robot scuffs (the foot dips more than Settings.scuff_depth below
#: the ground after lift-off) in step 3, after two good steps.
FAILING_K, FAILING_STEP = 800.0, 3
CSV_COLUMNS = [
    "step",
    "status",
    "speed",
    "step_length",
    "step_time",
    "stance_time",
    "flight_time",
    "theta_td",
    "theta_lo",
    "l_td",
    "l_lo",
    "alpha",
    "max_compression",
    "foot_clearance",
    "dip_depth",
    "impact_loss",
]


@pytest.fixture(scope="module")
def params():
    return Params()


@pytest.fixture(scope="module")
def rollout(params):
    return simulate(params, steps=STEPS)


@pytest.fixture(scope="module")
def failed(params):
    return simulate(params.replace(K=FAILING_K), steps=STEPS)


@pytest.fixture(scope="module")
def last_steps(rollout, params):
    """The time histories of the last 5 steps (as the command draws them)."""
    return rollout_trajectory(rollout, params, first=STEPS - 5, count=5)


def _read_csv(path):
    with path.open(newline="") as f:
        return list(csv.reader(f))


def _one_json(capsys):
    out = capsys.readouterr().out
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    return json.loads(lines[0])


# -- the rollout --------------------------------------------------------------------------


def test_rollout_equals_step_map_iterated(rollout, params):
    step = jax.jit(step_map)
    z = initial_state()
    np.testing.assert_array_equal(rollout.states[0], z)
    for k in range(4):
        z, info = step(z, params)
        np.testing.assert_allclose(rollout.states[k + 1], z, rtol=1e-12, atol=1e-12)
        for name, value in info._asdict().items():
            np.testing.assert_allclose(
                getattr(rollout.info, name)[k], value, rtol=1e-12, atol=1e-12, err_msg=name
            )


def test_rollout_of_the_paper_design_runs(rollout):
    assert rollout.states.shape == (STEPS + 1, 6)
    assert rollout.info.speed.shape == (STEPS,)
    assert int(rollout.completed) == STEPS and int(rollout.status) == Result.OK
    assert np.all(np.asarray(rollout.info.status) == Result.OK)
    assert np.all(np.isfinite(rollout.states))
    i = rollout.info
    np.testing.assert_allclose(i.speed, i.step_length / i.step_time, rtol=1e-14)
    np.testing.assert_allclose(i.step_time, i.stance_time + i.flight_time, rtol=1e-14)
    # Each step starts where the last ended: theta_td and l_td are the state's.
    np.testing.assert_array_equal(i.theta_td, rollout.states[:-1, 0])
    np.testing.assert_array_equal(i.l_td, rollout.states[:-1, 2])
    # Downhill running near the paper's 0.89 m/s (it settles over ~100 steps).
    assert 0.8 < float(i.speed[-1]) < 1.0


def test_a_failure_ends_the_rollout_and_keeps_the_steps_before(failed):
    k = FAILING_STEP - 1  # 0-based index of the failed step
    status = np.asarray(failed.info.status)
    assert int(failed.status) == Result.SCUFF and int(failed.completed) == k
    assert np.all(status[:k] == Result.OK) and status[k] == Result.SCUFF
    assert np.all(status[k + 1 :] == Result.NOT_RUN)
    assert np.all(np.isfinite(failed.states[: k + 1]))
    assert np.all(np.isnan(failed.states[k + 1 :]))
    assert np.all(np.isfinite(failed.info.speed[:k]))
    assert np.all(np.isnan(failed.info.speed[k:]))
    # The scuff is what the status says: the foot dipped deeper than the tolerance.
    assert float(failed.info.dip_depth[k]) > 1e-3


def test_new_values_do_not_recompile(rollout, params):
    with TraceCounter() as traces:
        r = simulate(params.replace(K=1510.0, B=0.0, slope=0.009), steps=STEPS)
        simulate(params, steps=STEPS, z0=rollout.states[-1])
    assert traces.names == []
    # Another length is more calls of the same compiled scan (and new shapes of the
    # small operations that join its chunks).
    with TraceCounter() as traces:
        longer = simulate(params, steps=2 * SCAN_STEPS + 3)
    assert traces.count("scan_steps") == 0 and traces.names
    np.testing.assert_array_equal(longer.states[: STEPS + 1], rollout.states)
    assert float(r.info.speed[0]) != float(rollout.info.speed[0])


def test_invalid_arguments_raise(params):
    with pytest.raises(ValueError, match="steps"):
        simulate(params, steps=0)
    with pytest.raises(ValueError, match="z0"):
        simulate(params, steps=STEPS, z0=jnp.zeros(5))


@pytest.mark.slow  # compiles the vmapped rollout (~15 s)
def test_rollout_under_vmap_matches_one_by_one(rollout, failed):
    batch = batch_params(K=np.array([1500.0, FAILING_K]))
    both = jax.vmap(lambda p: simulate(p, steps=STEPS))(batch)
    np.testing.assert_array_equal(both.completed, [STEPS, FAILING_STEP - 1])
    for i, one in enumerate((rollout, failed)):
        np.testing.assert_allclose(both.states[i], one.states, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(both.info.status[i], one.info.status)


# -- the time history of a step -------------------------------------------------------------


def test_step_trajectory_meets_the_step_maps_states(rollout, last_steps):
    tr, first = last_steps, STEPS - 5
    n = tr.t.shape[1]
    samples = (n - 1) // 2
    info = jax.tree.map(lambda a: a[first:], rollout.info)
    # Lift-off: the end of the re-integrated stance is the step map's lift-off state.
    lo = samples
    np.testing.assert_allclose(tr.q[:, lo, :3], info.liftoff_state[:, :3], atol=1e-9)
    np.testing.assert_allclose(tr.qdot[:, lo, :3], info.liftoff_state[:, 3:], atol=1e-8)
    # Touch-down: the end of the flight is the state just before the impact.
    x_start = np.concatenate([[0.0], np.cumsum(rollout.info.step_length)])[first:-1]
    td = np.asarray(info.touchdown_state)
    np.testing.assert_allclose(tr.q[:, -1, [0, 1, 2, 4]], td[:, [0, 1, 2, 4]], atol=1e-8)
    np.testing.assert_allclose(tr.q[:, -1, 3], x_start + td[:, 3], atol=1e-8)
    np.testing.assert_allclose(tr.qdot[:, -1], td[:, 5:], atol=1e-7)
    # The steps join: each starts where (and when) the last touched down.
    np.testing.assert_allclose(tr.q[1:, 0, :3], tr.q[:-1, -1, :3], atol=1e-8)
    np.testing.assert_allclose(tr.q[1:, 0, 3], tr.q[:-1, -1, 3], atol=1e-8)
    np.testing.assert_allclose(tr.t[1:, 0], tr.t[:-1, -1], atol=1e-12)
    np.testing.assert_allclose(tr.t[:, -1] - tr.t[:, 0], info.step_time, rtol=1e-13)


def test_step_trajectory_phases_and_ground_force(params, last_steps):
    tr = last_steps
    samples = (tr.t.shape[1] - 1) // 2
    stance = np.asarray(tr.stance)
    assert stance[:, : samples + 1].all() and not stance[:, samples + 1 :].any()
    assert np.all(np.diff(tr.t, axis=1) > 0)
    # Stance: the foot is held at its foot point, the ground pushes (F_z >= 0) and lets
    # go at lift-off (F_z = 0, eq 13); in flight F_z is zero and the foot is above ground.
    np.testing.assert_array_equal(tr.q[:, : samples + 1, 4], 0.0)
    assert np.all(tr.q[:, : samples + 1, 3] == tr.q[:, :1, 3])
    assert np.all(tr.F_z[:, : samples + 1] >= -1e-9)
    np.testing.assert_allclose(tr.F_z[:, samples], 0.0, atol=1e-8)
    assert float(tr.F_z.max()) > params.m2 * params.g  # the stance decelerates the fall
    np.testing.assert_array_equal(tr.F_z[:, samples + 1 :], 0.0)
    assert np.all(tr.q[:, samples + 1 : -1, 4] > -1e-3)
    hip = jax.vmap(jax.vmap(hip_position))(tr.q)
    np.testing.assert_allclose(tr.hip_height, hip[..., 1], rtol=1e-14)


@pytest.mark.slow  # compiles the step map once more (~10 s)
def test_step_trajectory_alone_runs_the_step_map(rollout, params, last_steps):
    z = rollout.states[STEPS - 1]
    x0, t0 = float(last_steps.q[-1, 0, 3]), float(last_steps.t[-1, 0])
    one = step_trajectory(z, params, samples=200, x0=x0, t0=t0)
    assert int(one.status) == Result.OK
    for name in ("t", "q", "qdot", "F_z", "hip_height"):
        np.testing.assert_allclose(
            getattr(one, name), getattr(last_steps, name)[-1], atol=1e-9, err_msg=name
        )


# -- the command line -----------------------------------------------------------------------


def test_simulate_command_writes_the_run_folder(tmp_path, capsys, rollout):
    out = tmp_path / "run"
    assert main(["simulate", "--steps", str(STEPS), "--out", str(out), "--json"]) == 0
    result = _one_json(capsys)
    assert result["status"] == "ok"
    assert result["steps_completed"] == STEPS and result["steps_requested"] == STEPS
    assert result["failed_at_step"] is None
    last = result["last_step"]
    assert set(last) >= {"speed", "step_length", "step_time", "stance_time", "flight_time"}
    assert last["speed"] == pytest.approx(float(rollout.info.speed[-1]), rel=1e-12)

    rows = _read_csv(out / "steps.csv")
    assert rows[0] == CSV_COLUMNS and len(rows) == STEPS + 1
    assert_columns_described(out, ["steps.csv"])
    assert [r[0] for r in rows[1:]] == [str(k) for k in range(1, STEPS + 1)]
    assert all(r[1] == "ok" for r in rows[1:])
    speeds = [float(r[CSV_COLUMNS.index("speed")]) for r in rows[1:]]
    np.testing.assert_allclose(speeds, rollout.info.speed, rtol=1e-15)

    config = json.loads((out / "config.json").read_text())
    assert config["command"] == "simulate" and config["steps"] == STEPS
    assert config["params"]["K"] == 1500.0 and config["params"]["slope"] == 0.008
    assert config["settings"]["h"] == Settings().h
    assert config["jax_enable_x64"] is True and config["dtype"] == "float64"
    assert config["jax_version"] == jax.__version__ and config["numpy_version"]

    for name in ("trajectory.png", "speed.png"):
        data = (out / name).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 10_000, name
    with Image.open(out / "animation.gif") as gif:
        assert gif.format == "GIF" and 100 <= gif.n_frames <= 200
    assert (out / "animation.gif").stat().st_size < 2_000_000


def test_a_failed_run_is_reported_with_the_steps_before(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["simulate", "--steps", str(STEPS), "--K", str(FAILING_K), "--out", str(out)]
    assert main([*argv, "--json"]) == 0  # a failed gait is a result, not an error
    result = _one_json(capsys)
    assert result["status"] == Result.SCUFF.message
    assert result["failed_at_step"] == FAILING_STEP
    assert result["steps_completed"] == FAILING_STEP - 1
    assert result["last_step"] is not None
    rows = _read_csv(out / "steps.csv")
    assert rows[0] == CSV_COLUMNS
    assert [r[1] for r in rows[1:]] == ["ok"] * (FAILING_STEP - 1) + ["scuff"]
    assert rows[-1][CSV_COLUMNS.index("speed")] == ""  # not available: empty
    assert (out / "trajectory.png").stat().st_size > 0

    assert main([*argv, "--no-write"]) == 0
    text = capsys.readouterr().out
    assert f"failed at step {FAILING_STEP}: scuff" in text


def test_a_design_failing_in_its_first_step(capsys):
    assert main(["simulate", "--steps", str(STEPS), "--K", "100", "--no-write", "--json"]) == 0
    result = _one_json(capsys)
    assert result["steps_completed"] == 0 and result["failed_at_step"] == 1
    assert result["status"] == "fall" and result["last_step"] is None


@pytest.mark.parametrize(
    "argv",
    [
        ["--K", "-5"],
        ["--m2", "0"],
        ["--steps", "0"],
        ["--steps", "many"],
        ["--last", "0"],
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, capsys):
    assert main(["simulate", "--no-write", *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert argv[0].lstrip("-") in lines[0]
