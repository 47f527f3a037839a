"""Sweeps over (K, B): rows against find_gait, implicit derivatives against central
differences, the stability boundary against a bisection on floquet_max, the fold that
ends a branch, resume after a kill, refused folders and grids, a grid where every
design fails and sharding over two devices (the notebook: test_notebooks.py).

Compilation dominates: every solve goes through the gait engine's one compiled program
(:mod:`inerjax.gait`, shared with the other modules through the persistent cache),
and each sweep runs once per module (module-scoped fixtures). The two-device check
runs in a subprocess (its own compilation) and is marked slow.
"""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from conftest import MAIN_K, assert_columns_described, assert_figure, assert_notebook_is_fresh
from inerjax import cli, gait, sweep
from inerjax.cli import sweep as sweep_cli
from inerjax.results import Result
from inerjax.robot._params import Params
from inerjax.sweep._spec import spec_from_record

# The main sweep (conftest.main_sweep, shared with the sweep notebook's test).
# A small sweep for resuming and sharding: three K lines near the anchor, four B.
SMALL_K = ["1500", "1510", "1520"]
SMALL_B = "0:0.0006:4"
SMALL = sweep.SweepSpec(K=tuple(float(k) for k in SMALL_K), B=tuple(sweep.parse_grid(SMALL_B)))

FLOAT_COLUMNS = [c for c, u in sweep.SWEEP_COLUMNS.items() if u not in ("text", "bool", "complex")]


@pytest.fixture(scope="module")
def main_run(main_sweep):
    return main_sweep


@pytest.fixture(scope="module")
def main_result(main_run):
    return sweep.load_sweep(main_run)


@pytest.fixture(scope="module")
def small_result():
    return sweep.run_sweep(SMALL)


def _row(rows, K, B):
    (row,) = [r for r in rows if float(r["K"]) == K and abs(float(r["B"]) - B) < 1e-12]
    return row


def _z(row):
    return np.array(
        [float(row[c]) for c in ("z_th1", "z_th2", "z_l1", "z_th1dot", "z_th2dot", "z_l1dot")]
    )


@pytest.mark.slow  # the main sweep's command run (~35 s)
def test_run_folder_holds_config_csvs_and_figures(main_run):
    config = json.loads((main_run / "config.json").read_text())
    assert config["command"] == "sweep" and config["jax_enable_x64"] is True
    assert_columns_described(main_run, ["sweep.csv", "boundary.csv"])
    assert config["jax_version"] == jax.__version__ and config["dtype"] == "float64"
    assert config["sweep"]["K"] == [1500.0, 1525.0, 1550.0]
    assert config["sweep"]["B"] == pytest.approx([0.0, 0.0012, 0.0024, 0.0036])
    rows = sweep.read_csv(main_run / "sweep.csv")
    assert list(rows[0]) == list(sweep.SWEEP_COLUMNS)
    assert len(rows) == 12
    boundary = sweep.read_csv(main_run / "boundary.csv")
    assert [float(r["K"]) for r in boundary] == [1500.0, 1525.0, 1550.0]
    assert list(boundary[0]) == list(sweep.BOUNDARY_COLUMNS)
    # The multipliers are float columns: the fold's is near +1, the period doubling's -1.
    fold, doubling = (boundary[0], boundary[1])
    assert abs(float(fold["end_multiplier_nearest_1_re"]) - 1.0) < 0.02
    assert float(doubling["boundary_multiplier_re"]) < -0.9
    assert abs(float(doubling["boundary_multiplier_im"])) < 1e-9
    for name in ("speed", "step_length", "step_time", "floquet_max"):
        assert_figure(main_run / f"{name}.png")
    assert not (main_run / "speed_map.png").exists()  # three K values: curves, no map


@pytest.mark.slow  # the main sweep's command run
def test_rows_equal_find_gait(main_run):
    rows = sweep.read_csv(main_run / "sweep.csv")
    rng = np.random.default_rng(0)
    for K, B in ((1500.0, 0.0), (1500.0, 0.0012), (1525.0, 0.0024), (1550.0, 0.0036)):
        row = _row(rows, K, B)
        assert row["status"] == "converged"
        # From a perturbed guess Newton returns to the same fixed point.
        guess = _z(row) + 1e-3 * rng.standard_normal(6)
        g = gait.find_gait(Params(K=K, B=B), guess)
        assert int(g.status) == Result.CONVERGED
        np.testing.assert_allclose(np.asarray(g.z), _z(row), rtol=0, atol=1e-9)
        for name in gait.GAIT_OUTPUTS + ("floquet_max",):
            np.testing.assert_allclose(float(getattr(g, name)), float(row[name]), rtol=1e-9)
        assert row["stable"] == ("true" if bool(g.stable) else "false")
        # The dominant multiplier as two full-precision floats: |lambda| is floquet_max.
        dominant = complex(float(row["floquet_dominant_re"]), float(row["floquet_dominant_im"]))
        assert abs(abs(dominant) - float(row["floquet_max"])) < 1e-12
        # The implicit derivatives against central differences of find_gait.
        z = np.asarray(g.z)

        def speed(dK=0.0, dB=0.0, K=K, B=B, z=z):
            return float(gait.find_gait(Params(K=K + dK, B=B + dB), z).speed)

        h = 0.01  # N/m
        np.testing.assert_allclose(
            float(row["dspeed_dK"]), (speed(dK=h) - speed(dK=-h)) / (2 * h), rtol=1e-5
        )
        h = 2e-7  # kg; one-sided (second order) at B = 0, where B - h is not a design
        fd = (
            (speed(dB=h) - speed(dB=-h)) / (2 * h)
            if B > 0
            else (-3 * speed() + 4 * speed(dB=h) - speed(dB=2 * h)) / (2 * h)
        )
        np.testing.assert_allclose(float(row["dspeed_dB"]), fd, rtol=1e-5)


@pytest.mark.slow  # the main sweep's command run
def test_speed_rises_with_B_and_branch_fold_is_reported(main_result):
    r = main_result
    on = r.status == "converged"
    # Figs 7, 10, 13: speed increases monotonically with B along every branch.
    for i in range(3):
        v = r.values["speed"][i][on[i]]
        assert v.size >= 2 and np.all(np.diff(v) > 0)
    # K = 1500: the branch ends at a fold between 1.2 and 2.4 g, located to 1e-6 kg;
    # the designs beyond are rows that say so, not silent NaNs.
    fold = r.boundary[0]
    assert fold["boundary_kind"].startswith("fold")
    assert fold["branch_end_reason"].startswith("fold")
    assert 0.0012 < fold["branch_end_B"] < fold["branch_failed_B"]
    assert fold["branch_failed_B"] - fold["branch_end_B"] <= 1e-6 * (1 + 1e-9)
    assert fold["B_boundary"] == fold["branch_end_B"]
    assert abs(complex(fold["end_multiplier_nearest_1"]) - 1.0) < 0.02
    assert list(r.status[0]) == ["converged", "converged"] + 2 * [r.status[0, 2]]
    assert r.status[0, 2].startswith("branch ended: ")
    assert np.all(np.isnan(r.values["speed"][0, 2:]))
    # The fold's last gait: stable, a multiplier near +1, the speed very sensitive to B.
    g = gait.find_gait(Params(K=1500.0, B=fold["branch_end_B"]), np.array(fold["z_at_boundary"]))
    assert int(g.status) == Result.CONVERGED and bool(g.stable)
    assert np.min(np.abs(np.asarray(g.floquet) - 1.0)) < 0.02
    # K = 1550 stays stable over the grid.
    assert r.boundary[2]["boundary_kind"] == "none in the grid"
    assert np.all(r.values["stable"][2])


@pytest.mark.slow  # the main sweep's command run
def test_boundary_matches_bisection_on_floquet_max(main_result):
    row = main_result.boundary[1]  # K = 1525
    assert row["boundary_kind"] == "period doubling (multiplier -1)"
    assert row["boundary_change"] == "loses stability"
    b_star = row["B_boundary"]
    assert 0.0024 < b_star < 0.0036 and row["B_boundary_error"] <= 1e-6
    assert list(main_result.values["stable"][1]) == [True, True, True, False]
    z = np.array(row["z_at_boundary"])

    def f(B):
        g = gait.find_gait(Params(K=1525.0, B=B), z)
        assert int(g.status) == Result.CONVERGED
        return float(g.floquet_max) - 1.0

    lo, hi = b_star - 2e-5, b_star + 2e-5
    f_lo, f_hi = f(lo), f(hi)
    assert f_lo < 0 < f_hi
    while hi - lo > 1e-9:
        mid = 0.5 * (lo + hi)
        if f(mid) < 0:
            lo = mid
        else:
            hi = mid
    assert abs(0.5 * (lo + hi) - b_star) <= 1e-6


def test_resume_after_kill_recomputes_nothing_and_loses_nothing(tmp_path, small_result):
    out = tmp_path / "small"
    reports = []

    def kill_after_two_columns(info):
        reports.append(info)
        if info["message"].endswith("B column 2/4"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(SMALL, out=out, progress=kill_after_two_columns)
    # What finished before the kill is on disk.
    rows = sweep.read_csv(out / "sweep.csv")
    assert len(rows) == 6
    assert sorted({float(r["B"]) for r in rows}) == pytest.approx([0.0, 0.0002], abs=1e-15)
    assert not (out / "boundary.csv").exists()
    resumed = sweep.run_sweep(SMALL, out=out, progress=reports.append)
    assert resumed.stats["designs_computed_this_run"] == 6
    assert resumed.stats["solver_calls"] == 2  # one batch per remaining column
    assert reports[-1]["done"] == reports[-1]["total"] == 12
    assert np.isfinite(reports[-1]["rate"]) and reports[-1]["eta"] == 0
    # The same results as a sweep that was never interrupted.
    np.testing.assert_array_equal(resumed.status, small_result.status)
    for name in ("speed", "floquet_max", "dspeed_dB", "z"):
        np.testing.assert_allclose(resumed.values[name], small_result.values[name], rtol=1e-12)
    first = (out / "sweep.csv").read_text()
    # A finished sweep rerun computes nothing and rewrites the same files.
    again = sweep.run_sweep(SMALL, out=out)
    assert again.stats["solver_calls"] == 0
    assert (out / "sweep.csv").read_text() == first
    # A torn write (a temporary file left by a kill) is ignored.
    (out / "state" / "chunk_0000.npz.tmp.npz").write_bytes(b"torn")
    assert sweep.run_sweep(SMALL, out=out).stats["solver_calls"] == 0


def test_other_arguments_into_the_same_folder_are_refused(tmp_path, capsys):
    out = tmp_path / "refuse"
    # Uphill, the anchor has no gait: the sweep is over after one solve.
    uphill = (("slope", -0.3),)
    sweep.run_sweep(sweep.SweepSpec(K=SMALL.K, B=(0.0,), params=uphill), out=out)
    with pytest.raises(ValueError, match="other arguments"):
        sweep.run_sweep(sweep.SweepSpec(K=SMALL.K, B=(0.0, 1e-4), params=uphill), out=out)
    argv = ["sweep", "--K", *SMALL_K, "--B", "0", "--slope", "0.01", "--out", str(out)]
    status = cli.main(argv)
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "holds a sweep with other arguments (they differ in: params)" in err[-1]
    other = tmp_path / "simulate_run"
    other.mkdir()
    (other / "config.json").write_text(json.dumps({"command": "simulate"}))
    assert cli.main(["sweep", "--K", "1500", "--B", "0", "--out", str(other)]) == 2
    assert "holds a 'simulate' run" in capsys.readouterr().err


def test_grid_where_every_design_fails_gives_statuses(tmp_path, capsys):
    out = tmp_path / "uphill"
    args = ["sweep", "--K", *MAIN_K, "--B", "0:0.001:3", "--slope", "-0.3"]
    assert cli.main([*args, "--out", str(out)]) == 0
    rows = sweep.read_csv(out / "sweep.csv")
    assert len(rows) == 9
    assert all(r["status"].startswith("no branch: the anchor design") for r in rows)
    assert all(r["speed"] == "" and r["stable"] == "false" for r in rows)  # not available
    boundary = sweep.read_csv(out / "boundary.csv")
    assert [r["boundary_kind"] for r in boundary] == 3 * ["no branch"]
    assert (out / "speed.png").exists()
    assert "0 of 9 designs on the branch" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--B", "0:0.004:0"], "N must be >= 1, got 0"),
        (["--B", "0.004:0:3"], "STOP (0) < START (0.004)"),
        (["--B", "-0.001"], "B must be >= 0"),
        (["--B", "0:0.001"], "must be START:STOP:N"),
        (["--B", "0.002", "0.001"], "strictly increasing"),
        (["--B", "0:0.001:x"], "N must be an integer"),
        (["--B", "0", "--K", "1500", "1500"], "K values must be distinct"),
        (["--B", "0", "--K", "-5"], "K must be finite and > 0"),
    ],
)
def test_bad_grids_are_refused(tmp_path, capsys, args, message):
    argv = ["sweep", "--K", "1500", *args, "--out", str(tmp_path / "bad")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "bad").exists()


def test_parse_grid_and_spec_record_round_trip():
    np.testing.assert_allclose(sweep.parse_grid("0:0.004:41")[[0, 1, -1]], [0, 1e-4, 4e-3])
    np.testing.assert_array_equal(
        sweep.parse_grid(["1500", "1510:1530:3"]), [1500, 1510, 1520, 1530]
    )
    assert sweep.parse_grid("0.002:0.002:1").tolist() == [0.002]
    spec = sweep.SweepSpec(K=(1525.0, 1500.0), B=(0.0, 0.001), params=(("slope", 0.01),))
    assert spec_from_record(spec.record()).record() == spec.record()
    with pytest.raises(ValueError, match="give K and B as the grid"):
        sweep.SweepSpec(K=(1500.0,), B=(0.0,), params=(("K", 1.0),))


def test_progress_line_format(capsys):
    sweep_cli.progress(
        {
            "done": 30,
            "total": 123,
            "rate": 2.5,
            "eta": 37.2,
            "elapsed": 80.0,
            "message": "chunk 1/1, B column 10/41",
        }
    )
    err = capsys.readouterr().err
    assert (
        err == "sweep: 30/123 designs (chunk 1/1, B column 10/41), 2.5 designs/s, about 37 s left\n"
    )


@pytest.mark.slow  # a notebook kernel
def test_the_sweep_notebook_is_fresh(main_run, tmp_path):
    """The sweep notebook computes the main sweep (its folder ../runs/notebook_sweep):
    executed with that folder seeded by this session's run, it reads the sweep back and
    must print what it is stored with (conftest.assert_notebook_is_fresh)."""
    assert_notebook_is_fresh("sweep", tmp_path, {"runs/notebook_sweep": main_run})


def _assert_holds_the_small_sweep(out, small_result):
    """The run folder ``out`` holds the one-process sweep of the small grid: the same
    statuses, the numbers to 1e-9 relative."""
    rows = sweep.read_csv(out / "sweep.csv")
    assert [r["status"] for r in rows] == list(small_result.status.ravel())
    for column in ("speed", "step_length", "floquet_max", "dspeed_dK", "dspeed_dB"):
        np.testing.assert_allclose(
            [float(r[column] or "nan") for r in rows],
            small_result.values[column].ravel(),
            rtol=1e-9,
        )


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.multihost  # two processes compiling at once: about 2 minutes, not in CI
def test_two_processes_give_the_same_results_as_one(tmp_path, small_result):
    """The multi-host path, run: two processes on this machine (``jax.distributed`` on
    localhost, one device each) sweep the small grid together; the engine's batch is
    sharded over both processes' devices, process 0 writes the run folder, and it holds
    the one-process results."""
    out, port = tmp_path / "distributed", _free_port()
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}

    def process(i):
        argv = ["sweep", "--K", *SMALL_K, "--B", SMALL_B, "--out", str(out), "--no-figures"]
        argv += ["--distributed", "--coordinator", f"localhost:{port}"]
        argv += ["--num-processes", "2", "--process-id", str(i)]
        return subprocess.Popen(
            [sys.executable, "-m", "inerjax", *argv],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    procs = [process(i) for i in (0, 1)]
    try:
        outputs = [p.communicate(timeout=900) for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outputs]
    config = json.loads((out / "config.json").read_text())
    assert config["devices"]["count"] == 2 and config["devices"]["processes"] == 2
    assert config["result"]["stats"]["batch_size"] == 2 * gait.DEFAULT_BATCH
    _assert_holds_the_small_sweep(out, small_result)


@pytest.mark.slow
def test_two_devices_give_the_same_results_as_one(tmp_path, small_result):
    out = tmp_path / "sharded"
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    cmd = [
        sys.executable,
        "-m",
        "inerjax",
        "sweep",
        "--K",
        *SMALL_K,
        "--B",
        SMALL_B,
        "--out",
        str(out),
        "--no-figures",
    ]
    subprocess.run(cmd, env=env, check=True, capture_output=True, timeout=1200)
    config = json.loads((out / "config.json").read_text())
    # The engine's batch: DEFAULT_BATCH designs a device, sharded over the two devices.
    assert config["devices"]["count"] == 2
    assert config["result"]["stats"]["batch_size"] == 2 * gait.DEFAULT_BATCH
    _assert_holds_the_small_sweep(out, small_result)
