"""Hardening (issue 13): bad input, faults and huge jobs. Every path here stops before the
gait solver is compiled: argument errors, run folders that cannot be written, work
estimates, atomic writes, float64, Params validation, the compilation cache's repair.
The rollouts use the one compiled scan of tests/test_simulate.py."""

import importlib
import io
import json
import os
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import inerjax.design
from inerjax import Params, design, robot
from inerjax import gait as gait_mod
from inerjax import sweep as sweep_pkg
from inerjax.cli import main
from inerjax.design import _optimise as opt
from inerjax.gait import _xla_cache as xla_cache
from inerjax.results import Result
from inerjax.runs import _budget as budget
from inerjax.runs import _rundir as rundir
from inerjax.sweep import _files as sweep_files
from inerjax.sweep import _lines as sweep_lines
from inerjax.sweep import _spec as sweep_spec
from inerjax.sweep import _sweep as sweep

# The module: ``inerjax.robot`` is also the name of the function it re-exports.
simulate = importlib.import_module("inerjax.robot._simulate")

TRANSLATIONAL_FILES = [
    *("fig5.png", "fig6.png", "config.json", "results.json", "trajectories.csv"),
    "columns.csv",
]


def _one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]


def _listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# -- 1. one start ------------------------------------------------------------------------


def _bowl_probe(theta, guess, fresh):
    """speed = -((K - 1600)/100)^2 - ((B - 0.002)/0.001)^2 (optimum at (1600, 2 g)),
    floquet_max 0.5, compression 0.1: every design has a stable "gait"."""
    K, B = theta[:, 0], theta[:, 1]
    n = len(K)
    values = np.stack(
        [-(((K - 1600) / 100) ** 2) - ((B - 0.002) / 0.001) ** 2, np.full(n, 0.5), np.full(n, 0.1)],
        1,
    )
    jac = np.zeros((n, 3, 2))
    jac[:, 0, 0], jac[:, 0, 1] = -2 * (K - 1600) / 100**2, -2 * (B - 0.002) / 0.001**2
    z = np.zeros((n, 6))
    z[:, 0], z[:, 1] = K / 1000, B * 100
    dz = np.zeros((n, 6, 2))
    dz[:, 0, 0], dz[:, 1, 1] = 1e-3, 100.0
    status = np.full(n, Result.CONVERGED)
    return inerjax.design.Probe(
        status, [gait_mod.status_name(s) for s in status], values, jac, z, dz, {}
    )


def test_one_start_is_the_given_start_and_optimises():
    problem = opt.DesignProblem(ranges={"K": (1400.0, 1800.0), "B": (0.0, 0.006)})
    starts = inerjax.design.default_starts(problem, 1, start={"K": 1500.0, "B": 0.001})
    assert starts.shape == (1, 2) and tuple(starts[0]) == (1500.0, 0.001)
    result = opt.optimise(problem, starts, opt.OptimiserSettings(steps=60), probe=_bowl_probe)
    assert result.best.K == pytest.approx(1600.0, abs=0.5)
    assert result.best.B == pytest.approx(0.002, abs=5e-6)


# -- 2 and 3. run folders: checked first, written whole ----------------------------------


def test_a_folder_that_cannot_be_created_is_refused_before_computing(tmp_path, capsys, monkeypatch):
    def no_computing(*args, **kwargs):
        raise AssertionError("computed before the folder was checked")

    monkeypatch.setattr(robot, "analyse_translational", no_computing)
    monkeypatch.setattr(robot, "simulate", no_computing)
    blocker = tmp_path / "f"
    blocker.write_text("x\n")
    for argv in (
        ["translational", "--out", str(blocker)],
        ["translational", "--out", str(blocker / "sub")],
        ["simulate", "--steps", "2", "--out", str(blocker)],
    ):
        assert main(argv) == 2, argv
        captured = capsys.readouterr()
        line = _one_line(captured.err)
        assert line.startswith("inerjax: error: ") and str(blocker) in line
        assert captured.out == ""
    assert blocker.read_text() == "x\n"


def test_a_folder_where_a_file_should_be_is_refused_before_computing(tmp_path, capsys, monkeypatch):
    # The reproduction: mkdir -p D/steps.csv; inerjax simulate --steps 2 --out D
    monkeypatch.setattr(robot, "simulate", lambda *a, **k: pytest.fail("computed"))
    folder = tmp_path / "D"
    (folder / "steps.csv").mkdir(parents=True)
    assert main(["simulate", "--steps", "2", "--out", str(folder)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "steps.csv is a folder" in line and str(folder) in line
    assert _listing(folder) == ["steps.csv"]  # no config.json left behind


def test_optimise_checks_its_folder_before_computing(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(opt, "model_probe", lambda *a, **k: pytest.fail("computed"))
    blocker = tmp_path / "f"
    blocker.write_text("x\n")
    argv = ["optimise", "--starts", "2", "--iterations", "1", "--grid", "0", "--map", "0"]
    assert main([*argv, "--out", str(blocker)]) == 2
    assert str(blocker) in _one_line(capsys.readouterr().err)


def test_sweep_checks_its_folder_before_computing(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sweep_pkg, "run_sweep", lambda *a, **k: pytest.fail("computed"))
    folder = tmp_path / "S"
    (folder / "boundary.csv").mkdir(parents=True)
    assert main(["sweep", "--K", "1500", "--B", "0", "--out", str(folder)]) == 2
    assert "boundary.csv is a folder" in _one_line(capsys.readouterr().err)


def _fake_sweep(block: Path | None = None):
    """A stand-in for ``sweep.run_sweep`` that writes what it writes (config.json with
    the spec, state/, sweep.csv, boundary.csv) for a grid of pending designs, without
    solving; then puts a folder at ``block``."""

    def run_sweep(spec, out=None, progress=None, config=None):
        chunk = sweep_lines.Chunk(np.asarray(spec.K), len(spec.B))
        result = sweep_files.assemble(spec, [chunk], {}, True, {"elapsed_s": 0.0})
        if out is not None:
            (out / "state").mkdir(exist_ok=True)
            chunk.save(out / "state" / "chunk_0000.npz")
            cfg = {**(config or {}), "command": "sweep", "sweep": spec.record()}
            rundir.write_json(out / "config.json", cfg)
            sweep_files.write_sweep_csv(result, out / "sweep.csv")
            sweep_files.write_boundary_csv(result, out / "boundary.csv")
            sweep.record_result(out / "config.json", result)  # as run_sweep ends
        if block is not None:
            block.mkdir()
        return result

    return run_sweep


def test_sweep_writes_its_config_and_figures_through_the_run_folder(tmp_path, capsys, monkeypatch):
    out = tmp_path / "S"
    monkeypatch.setattr(sweep_pkg, "run_sweep", _fake_sweep())
    argv = ["sweep", "--K", "1500", "1510", "--B", "0", "0.001", "--out", str(out)]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert captured.out.splitlines()[-1] == (
        f"wrote {out}/: config.json sweep.csv boundary.csv speed.png step_length.png "
        "step_time.png floquet_max.png columns.csv"
    )
    config = json.loads((out / "config.json").read_text())
    assert config["sweep"]["K"] == [1500.0, 1510.0] and config["force"] is False
    assert config["result"]["designs"] == 4 and len(config["runs"]) == 1
    assert not [p for p in out.rglob(".*tmp*")]

    # The folder changes under the run: the summary is printed, the error says what.
    out = tmp_path / "S2"
    monkeypatch.setattr(sweep_pkg, "run_sweep", _fake_sweep(block=out / "step_time.png"))
    assert main([*argv[:-1], str(out), "--json"]) == 1
    captured = capsys.readouterr()
    assert json.loads(captured.out)["designs"] == 4
    line = _one_line(captured.err)
    assert "step_time.png is a folder" in line
    # run_sweep is config.json's one writer: it is written with the sweep's files.
    assert "written: config.json sweep.csv boundary.csv state/; not written: speed.png" in line


def _block_after_computing(monkeypatch, module, name, target: Path):
    """Run ``module.name`` and then put a folder where the run writes ``target``: the
    folder changed under the run, so writing at the end fails."""
    real = getattr(module, name)

    def computed_then_blocked(*args, **kwargs):
        value = real(*args, **kwargs)
        target.mkdir(parents=True)
        return value

    monkeypatch.setattr(module, name, computed_then_blocked)


def test_translational_prints_its_result_when_writing_fails(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    _block_after_computing(monkeypatch, robot, "analyse_translational", out / "results.json")
    assert main(["translational", "--json", "--out", str(out)]) == 1
    captured = capsys.readouterr()
    data = json.loads(captured.out)  # the result, computed, is not lost
    assert [c["name"] for c in data["conditions"]] == list(robot.PAPER_CONDITIONS)
    line = _one_line(captured.err)
    assert "results.json is a folder" in line and "written: none" in line
    assert "not written: " + " ".join(TRANSLATIONAL_FILES) in line
    assert _listing(out) == ["results.json"]  # no partial run folder, no temporary file


def test_simulate_prints_its_summary_when_writing_fails(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    _block_after_computing(monkeypatch, robot, "simulate", out / "speed.png")
    assert main(["simulate", "--steps", "2", "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert captured.out.startswith("simulate: 2 of 2 steps completed, status: ok")
    assert "wrote" not in captured.out
    line = _one_line(captured.err)
    assert "speed.png is a folder" in line and "written: none" in line
    assert "not written: config.json steps.csv trajectory.png speed.png animation.gif" in line
    assert _listing(out) == ["speed.png"]


def test_a_failure_while_staging_writes_nothing(tmp_path, capsys, monkeypatch):
    from inerjax import plots

    def disk_full(result, path):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(plots, "plot_translational_sweep", disk_full)
    out = tmp_path / "run"
    assert main(["translational", "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert "Normal" in captured.out and "wrote" not in captured.out
    line = _one_line(captured.err)
    assert "No space left on device" in line and "written: none" in line
    assert _listing(out) == []


def test_a_failure_while_renaming_names_what_was_written(tmp_path, monkeypatch):
    real = os.replace

    def replace(src, dst):
        if Path(dst).name == "b.csv":
            raise OSError(5, "Input/output error", str(dst))
        return real(src, dst)

    folder = rundir.RunFolder(tmp_path / "run", ["a.json", "b.csv", "c.txt"])
    monkeypatch.setattr(rundir.os, "replace", replace)

    def stage(run):
        run.json("a.json", {"x": 1})
        run.csv("b.csv", ["k", "v"], [[1, 2.5]])
        run.text("c.txt", "hello\n")

    with pytest.raises(rundir.WriteError) as info:
        folder.save(stage)
    err = info.value
    assert err.written == ["a.json", "c.txt"] and err.not_written == ["b.csv"]
    assert "written: a.json c.txt; not written: b.csv" in str(err)
    assert _listing(tmp_path / "run") == ["a.json", "c.txt"]  # no temporary file left


def test_atomic_writes_use_unique_temporary_names_in_the_folder(tmp_path):
    a, b = rundir.temporary_path(tmp_path / "x.npz"), rundir.temporary_path(tmp_path / "x.npz")
    assert a != b and a.parent == tmp_path and a.suffix == ".npz"
    assert f".{os.getpid()}." in a.name
    rundir.savez(tmp_path / "x.npz", v=np.arange(3))
    with np.load(tmp_path / "x.npz") as f:
        np.testing.assert_array_equal(f["v"], np.arange(3))
    rundir.write_csv(tmp_path / "t.csv", ["a", "b"], ([i, 2 * i] for i in range(3)))
    assert (tmp_path / "t.csv").read_bytes() == b"a,b\r\n0,0\r\n1,2\r\n2,4\r\n"
    assert _listing(tmp_path) == ["t.csv", "x.npz"]


def test_concurrent_writers_of_one_file_leave_it_whole(tmp_path):
    path = tmp_path / "config.json"
    texts = [json.dumps({"writer": w, "pad": "x" * 200_000}) for w in range(4)]
    seen, stop = set(), threading.Event()

    def write(text):
        for _ in range(20):
            rundir.write_text(path, text)

    def read():
        while not stop.is_set():
            if path.exists():
                seen.add(path.read_text())

    reader = threading.Thread(target=read)
    reader.start()
    writers = [threading.Thread(target=write, args=(t,)) for t in texts]
    for w in writers:
        w.start()
    for w in writers:
        w.join()
    stop.set()
    reader.join()
    assert seen <= set(texts) and path.read_text() in texts
    assert _listing(tmp_path) == ["config.json"]


def test_sweep_temporary_files_are_unique_per_process(tmp_path):
    # The fixed temporary names of before (another process's write in progress, here a
    # folder in the way) no longer collide with this process's writes.
    spec = sweep.SweepSpec(K=(1500.0, 1510.0), B=(0.0, 0.001))
    state = tmp_path / "state"
    (state / "chunk_0000.npz.tmp.npz").mkdir(parents=True)
    (tmp_path / "sweep.csv.tmp").mkdir()
    (tmp_path / "boundary.csv.tmp").mkdir()
    chunk = sweep_lines.Chunk(np.asarray(spec.K), len(spec.B))
    chunk.save(state / "chunk_0000.npz")
    again = sweep_lines.Chunk.load(state / "chunk_0000.npz", np.asarray(spec.K), len(spec.B))
    np.testing.assert_array_equal(again.a["line_K"], spec.K)
    result = sweep_files.assemble(spec, [chunk], {}, False, {})
    sweep_files.write_sweep_csv(result, tmp_path / "sweep.csv")
    sweep_files.write_boundary_csv(result, tmp_path / "boundary.csv")
    header = (tmp_path / "sweep.csv").read_text().splitlines()[0]
    assert header == ",".join(sweep_pkg.SWEEP_COLUMNS)
    assert not [p for p in tmp_path.rglob(".*tmp*")]


# -- 4. jobs that cannot finish ----------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "fragments"),
    [
        (
            ["sweep", "--K", "1:2000:3163", "--B", "0:0.004:3163"],
            ["10,004,569 designs", "more than the 24 h limit"],
        ),
        (
            ["sweep", "--K", "1:2000:100000000", "--B", "0:0.004:41"],
            ["4,100,000,000 designs", "more than the 24 h limit"],
        ),
        (
            ["sweep", "--K", "1500", "1525", "1550", "--B", "0:0.004:41", "--max-dK", "1e-6"],
            ["123 designs", "150,000,123 gait solves"],
        ),
        (["optimise", "--starts", "100000000"], ["100,000,000 starts"]),
        (["optimise", "--grid", "100000"], ["a 100,000 x 100,000 grid"]),
        (["optimise", "--map", "100000"], ["a 100,000 x 100,000 map"]),
        (
            ["pareto", "--iterations", "100000", "--points", "100000"],
            ["100,000 levels", "100,003 step-down checks", "more than the 24 h limit"],
        ),
        (["simulate", "--steps", "100000000"], ["100,000,000 steps", "more than the 24 h"]),
        (["translational", "--t-end", "1e7"], ["10,000,000,001 time samples"]),
    ],
)
def test_jobs_that_cannot_finish_are_refused_at_once(
    argv, fragments, tmp_path, capsys, monkeypatch
):
    def no_building(*args, **kwargs):
        raise AssertionError("built or computed before the estimate")

    # Refused before the grid (unless the step rule needs it), the starts or anything
    # else is built.
    if "--max-dK" not in argv:
        monkeypatch.setattr(sweep_spec, "parse_grid", no_building)  # SweepSpec's own
        monkeypatch.setattr(sweep_pkg, "parse_grid", no_building)
    monkeypatch.setattr(sweep_pkg, "run_sweep", no_building)
    monkeypatch.setattr(design, "default_starts", no_building)
    monkeypatch.setattr(robot, "simulate", no_building)
    monkeypatch.setattr(robot, "analyse_translational", no_building)
    monkeypatch.setattr(design, "pareto_front", no_building)
    out = tmp_path / "run"
    assert main([*argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    line = _one_line(captured.err)
    assert line.startswith(f"inerjax: error: {argv[0]}: ") and "on this machine" in line
    assert "--force" in line and all(f in line for f in fragments), line
    assert captured.out == "" and not out.exists()


def test_force_runs_a_job_over_the_limits_and_says_so(tmp_path, capsys, monkeypatch):
    class Ran(Exception):
        pass

    def ran(*args, **kwargs):
        raise Ran

    monkeypatch.setattr(robot, "simulate", ran)
    with pytest.raises(Ran):
        main(["simulate", "--steps", "100000000", "--force", "--no-write"])
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("simulate: estimate: 100,000,000 steps, about")
    assert "run because of --force" in line


def test_estimates_and_limits():
    # A long job prints its estimate; a short one nothing; memory is a limit too.
    stream = io.StringIO()
    budget.check("simulate", budget.simulate_estimate(100_000), stream=stream, memory=10**11)
    assert stream.getvalue().startswith("simulate: estimate: 100,000 steps, about 10 min on")
    stream = io.StringIO()
    budget.check("simulate", budget.simulate_estimate(150), stream=stream, memory=10**11)
    assert stream.getvalue() == ""
    with pytest.raises(budget.JobTooLarge, match="more memory than this machine's 100 MB"):
        budget.check("simulate", budget.simulate_estimate(150), memory=10**8)
    assert budget.machine_memory() > 10**8
    # The grid is counted from its tokens, by parse_grid's grammar (its checks, its errors).
    assert sweep_pkg.grid_count(["1:2:100000000", "5", "0:1:3"]) == 100_000_004
    with pytest.raises(ValueError, match="B range '0:1:x': N must be an integer"):
        sweep_pkg.grid_count(["5", "0:1:x"], "B")
    # The step rule: |K - anchor| / max_dK steps in K at B = 0, then one a B column, with
    # the spec's steps (here its defaults: anchor 1500 N/m, 10 N/m, the grid's spacing).
    spec = sweep_pkg.SweepSpec(K=(1500.0, 1525.0, 1550.0), B=tuple(np.linspace(0, 0.004, 41)))
    steps = (spec.anchor_K, spec.max_dK, spec.step_B, spec.chunk)
    est = budget.sweep_estimate(spec.K, spec.B, *steps)
    assert est.what.startswith("123 designs (3 K x 41 B), 138 gait solves")  # (1 + 5 + 40) x 3
    assert est.at_least and "at least" in est.describe()
    default = budget.optimise_estimate(4, 40, 7, 13)
    assert 60 < default.seconds < 600  # the default job: about 3 minutes after compiling
    # One step-down check: 0, 2 mm, ..., 0.1 m.
    checked = budget.optimise_estimate(4, 40, 7, 13, min_step_down=0.1)
    assert checked.seconds - default.seconds == pytest.approx(51 * budget.STEP_DOWN_SIZE_S)
    # The stored fronts' runs (docs/robust/kb: 231 s in all; docs/robust/coupled, the
    # co-design front over 6 variables: 534 s) are the measurements the costs come
    # from; the estimates are within a factor of two of them.
    front = budget.pareto_estimate(10, 4, 40, 0.1)
    assert 115 < front.seconds < 462 and "13 step-down checks of 51 sizes" in front.what
    co = budget.pareto_estimate(6, 4, 40, 0.1, seeds=10, variables=6)
    assert 267 < co.seconds < 1068
    # Seeded with a front of 10 designs: a level more a seed, each with one more start.
    seeded = budget.pareto_estimate(10, 4, 40, 0.1, seeds=10)
    assert seeded.what == "20 levels (58 starts x 41 calls, 23 step-down checks of 51 sizes)"
    assert seeded.seconds > front.seconds


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["optimise", "--min-step-down", "1000"], "--min-step-down must be in (0, 1] m"),
        (["pareto", "--step-down-max", "2"], "--step-down-max must be in [0.002, 1] m"),
        (["gait", "--animation-steps", "51"], "--animation-steps must be <= 50"),
    ],
)
def test_unbounded_work_is_refused_naming_the_option(argv, message, tmp_path, capsys, monkeypatch):
    def no_solving(*args, **kwargs):
        raise AssertionError("solved before the arguments were checked")

    monkeypatch.setattr(gait_mod, "gait_gradients", no_solving)
    monkeypatch.setattr(design, "run_optimisation", no_solving)
    monkeypatch.setattr(design, "pareto_front", no_solving)
    out = tmp_path / "run"
    assert main([*argv, "--out", str(out)]) == 2
    assert _one_line(capsys.readouterr().err).startswith(f"inerjax: error: {message}")
    assert not out.exists()


def test_progress_reports_a_long_rollout_without_changing_it():
    p = Params()
    n = 2 * simulate.SCAN_STEPS + 10
    for params in (p, p.replace(K=800.0)):  # one that runs, one that scuffs in step 3
        whole = simulate.simulate(params, steps=n)
        calls = []
        parts = simulate.simulate(
            params,
            steps=n,
            chunk=simulate.SCAN_STEPS,
            progress=lambda done, total, seen=calls: seen.append((done, total)),
        )
        s = simulate.SCAN_STEPS
        assert calls == [(s, n), (2 * s, n), (n, n)]
        assert parts.states.shape == whole.states.shape == (n + 1, 6)
        np.testing.assert_array_equal(parts.states, whole.states)
        for a, b in zip(jax.tree.leaves(parts.info), jax.tree.leaves(whole.info)):
            np.testing.assert_array_equal(a, b)
        assert int(parts.completed) == int(whole.completed)
        assert int(parts.status) == int(whole.status)
        # A shorter rollout is the same steps: its states are the longer one's first.
        short = simulate.simulate(params, steps=7)
        np.testing.assert_array_equal(short.states, whole.states[:8])
        assert int(short.completed) == min(7, int(whole.completed))


# -- 5. float64 ---------------------------------------------------------------------------


def test_without_float64_the_library_refuses_clearly():
    code = (
        "import jax, inerjax\n"
        "from inerjax import robot as tr, sweep\n"
        "assert not jax.config.jax_enable_x64\n"
        "calls = [lambda: inerjax.simulate(inerjax.Params(), steps=2),\n"
        "         lambda: tr.closed_form(tr.PAPER_CONDITIONS['Normal'], 0.1),\n"
        "         lambda: tr.analyse_translational(),\n"
        "         lambda: sweep.run_sweep(sweep.SweepSpec(K=(1500.0,), B=(0.0,))),\n"
        "         lambda: inerjax.find_gait(inerjax.Params(K=1500.0, B=0.0)),\n"
        "         lambda: inerjax.gait_gradients(inerjax.Params())]\n"
        "for call in calls:\n"
        "    try:\n"
        "        call()\n"
        "    except RuntimeError as err:\n"
        "        print(err)\n"
        "    else:\n"
        "        print('computed in float32')\n"
    )
    env = {**os.environ, "JAX_ENABLE_X64": "0"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 6 and all(line.startswith("inerjax needs float64") for line in lines)
    assert "jax.config.update('jax_enable_x64', True)" in lines[0]


# -- 6. Params.from_vector -------------------------------------------------------------------


def test_from_vector_validates_concrete_values_and_not_traced_ones():
    v = Params().as_vector()
    with pytest.raises(ValueError, match="K must be > 0"):
        Params.from_vector(v.at[3].set(-5.0))
    with pytest.raises(ValueError, match="m1 must be finite"):
        Params.from_vector(np.full(12, np.nan))
    p = Params.from_vector(v.at[3].set(1525.0))
    assert float(p.K) == 1525.0 and p.K.dtype == jnp.float64
    # Traced values cannot be validated: taken as they are (a solver marks them).
    K = jax.jit(lambda w: Params.from_vector(w).K)(v.at[3].set(-5.0))
    assert float(K) == -5.0


# -- 7. the compilation cache -------------------------------------------------------------

_CACHE_RUN = """
import json, warnings
import jax
from inerjax import cli
jax.config.update("jax_enable_x64", True)
from inerjax.gait import _xla_cache as xla_cache; xla_cache.enable_cache()
import jax.numpy as jnp
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    jax.jit(lambda x: jnp.sin(x) * 2.5 + jnp.cos(x) ** 3)(jnp.ones(5)).block_until_ready()
print(json.dumps([xla_cache.cache_hits(), [str(w.message) for w in caught]]))
"""


def test_a_damaged_compilation_cache_entry_is_repaired(tmp_path):
    env = {
        **os.environ,
        "JAX_COMPILATION_CACHE_DIR": str(tmp_path),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    }

    hits = []

    def run() -> list[str]:
        done = subprocess.run(
            [sys.executable, "-c", _CACHE_RUN], capture_output=True, text=True, env=env
        )
        assert done.returncode == 0, done.stderr
        loaded, warned = json.loads(done.stdout.strip().splitlines()[-1])
        hits.append(loaded)
        return warned

    assert run() == []
    (entry,) = tmp_path.glob("jit__lambda-*-cache")
    size = entry.stat().st_size
    with entry.open("r+b") as f:  # truncate -s 100
        f.truncate(100)
    warned = run()
    assert any("Error reading persistent compilation cache entry" in w for w in warned)
    assert any("removed the damaged compilation cache entry" in w for w in warned)
    assert entry.stat().st_size == size  # written again by that run's compilation
    assert run() == []  # and read back cleanly
    # What was loaded is counted by what happened: nothing in the first run; the
    # damaged program compiled in the second (JAX's small programs loaded), read back in
    # the third.
    assert hits[0] == 0 and hits[2] == hits[1] + 1, hits


def test_the_cache_repair_removes_only_what_fails_to_deserialise(tmp_path):
    """A read that fails (permission denied in a shared cache) removes nothing; an entry
    read and not deserialised is removed; the warning names only what was removed."""

    class Cache:
        path = tmp_path

    class Module:
        _cache = Cache()

    def failing(error):
        def original(key, *args):
            raise error

        return original

    entry = tmp_path / "k-cache"
    entry.write_bytes(b"x")
    read = xla_cache.repairing(failing(PermissionError("denied")), Module)
    with warnings.catch_warnings(record=True) as caught, pytest.raises(PermissionError):
        warnings.simplefilter("always")
        read("k")
    assert entry.exists() and not caught
    read = xla_cache.repairing(failing(ValueError("not an executable")), Module)
    with warnings.catch_warnings(record=True) as caught, pytest.raises(ValueError):
        warnings.simplefilter("always")
        read("k")
    assert not entry.exists()
    assert [str(w.message) for w in caught] == [
        f"inerjax: removed the damaged compilation cache entry {entry}; it is written again "
        "after this compilation"
    ]
    with warnings.catch_warnings(record=True) as caught, pytest.raises(ValueError):
        warnings.simplefilter("always")
        read("k")  # gone already: nothing removed, nothing said
    assert not caught


def test_the_build_line_says_what_happened(tmp_path):
    from inerjax.gait import _engine as engine

    assert engine._built(2, 2) == "loaded from the compilation cache"
    folder = jax.config.jax_compilation_cache_dir
    blocked = tmp_path / "file"
    blocked.write_text("")
    try:
        jax.config.update("jax_compilation_cache_dir", str(tmp_path))
        assert engine._built(2, 0) == f"compiled; kept in {tmp_path}"
        assert engine._built(2, 1) == f"1 of 2 compiled; kept in {tmp_path}"
        jax.config.update("jax_compilation_cache_dir", str(blocked / "jax"))
        assert engine._built(1, 0) == f"compiled; not kept ({blocked / 'jax'} cannot be written)"
    finally:
        jax.config.update("jax_compilation_cache_dir", folder)


# -- small: negative numbers as values ---------------------------------------------------------


def test_negative_numbers_parse_as_values():
    from inerjax.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(["gait", "--K", "-inf", "--B", "-1e-3", "--slope", "-NaN"])
    assert args.K == -np.inf and args.B == -1e-3 and np.isnan(args.slope)
    args = parser.parse_args(["sweep", "--K", "1500", "-inf", "-1e3", "--B", "0"])
    assert args.K == ["1500", "-inf", "-1e3"]
    args = parser.parse_args(["optimise", "--range", "K", "-inf", "-.5e2"])
    assert args.range == [["K", "-inf", "-.5e2"]]
    with pytest.raises(SystemExit):  # an option is still an option
        parser.parse_args(["gait", "--K", "--B"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["simulate", "--no-write", "--K", "-inf"], "K must be finite, got -inf"),
        (["simulate", "--no-write", "--B", "-1e-3"], "B must be >= 0, got -0.001"),
        (["sweep", "--no-write", "--K", "1500", "-inf", "--B", "0"], "K must be finite"),
        (["optimise", "--no-write", "--range", "K", "-inf", "1500"], "--range K must be finite"),
    ],
)
def test_negative_infinity_is_refused_as_a_bad_value(argv, message, capsys):
    assert main(argv) == 2
    captured = capsys.readouterr()
    line = _one_line(captured.err)
    assert message in line and "expected one argument" not in line
    assert captured.out == ""


def test_an_unknown_option_points_to_its_subcommands_help(capsys):
    assert main(["gait", "--k", "1500"]) == 2
    err = capsys.readouterr().err
    assert "inerjax gait: error: unrecognized arguments: --k 1500" in err
    assert "(see 'inerjax gait --help')" in err


# -- Ctrl-C and strict JSON ------------------------------------------------------------------


def _interrupt(*args, **kwargs):
    raise KeyboardInterrupt


@pytest.mark.parametrize("command", ["translational", "simulate", "gait", "optimise", "pareto"])
def test_ctrl_c_is_one_line_and_exit_130(command, tmp_path, capsys, monkeypatch):
    """Ctrl-C in any subcommand: exit status 130, one line, no traceback; the run folder
    it had created (checked before computing, still empty) is removed."""
    module = importlib.import_module(f"inerjax.cli.{command}")
    monkeypatch.setattr(module, "run", _interrupt)  # the handler main() registers
    out = tmp_path / "new"
    out.mkdir()
    assert main([command, "--out", str(out)]) == 130
    assert _one_line(capsys.readouterr().err) == "inerjax: interrupted"
    assert out.is_dir()  # it existed before the run: kept


def test_ctrl_c_removes_the_empty_folder_it_created_and_keeps_finished_files(
    tmp_path, capsys, monkeypatch
):

    monkeypatch.setattr(design, "pareto_front", _interrupt)
    out = tmp_path / "front"
    assert main(["pareto", "--out", str(out)]) == 130
    estimate, last = capsys.readouterr().err.strip().splitlines()
    assert estimate.startswith("pareto: estimate: 10 levels") and last == "inerjax: interrupted"
    assert not out.exists()
    # A folder that holds a finished file is not removed.
    monkeypatch.setattr(rundir.RunFolder, "__init__", lambda self, folder, *a, **k: _made(folder))
    assert main(["pareto", "--out", str(out)]) == 130
    assert (out / "done.txt").read_text() == "kept"


def _made(folder):
    Path(folder).mkdir()
    (Path(folder) / "done.txt").write_text("kept")
    raise KeyboardInterrupt


def _strict_json(text: str):
    def refuse(constant):
        raise AssertionError(f"{constant} is not JSON")

    return json.loads(text, parse_constant=refuse)


def test_json_is_strict_with_null_for_numbers_that_are_not_finite(tmp_path, capsys):
    record = {"a": [np.float64("nan"), np.inf, -np.inf, 1.5, np.int64(2)], "b": (np.zeros(1),)}
    assert rundir.strict(record) == {"a": [None, None, None, 1.5, 2], "b": [[0.0]]}
    assert _strict_json(rundir.json_text(record)) == rundir.strict(record)
    rundir.write_json(tmp_path / "x.json", record)
    assert _strict_json((tmp_path / "x.json").read_text()) == rundir.strict(record)
    # A design that fails in its first step: stdout and config.json are strict JSON (a
    # design with no gait, whose numbers are null: tests/test_gait.py).
    out = tmp_path / "failed"
    argv = ["simulate", "--steps", "2", "--K", "100", "--json", "--out", str(out)]
    assert main(argv) == 0
    printed = _strict_json(capsys.readouterr().out)
    assert printed["steps_completed"] == 0 and printed["last_step"] is None
    config = _strict_json((out / "config.json").read_text())
    assert config["command"] == "simulate"


def test_a_folder_that_holds_another_kind_of_run_is_refused(tmp_path, capsys):
    """One kind of run never overwrites another's: the folder's config.json says which
    command wrote it; the same command may write it again."""
    out = tmp_path / "run"
    assert main(["translational", "--out", str(out)]) == 0
    assert main(["translational", "--out", str(out)]) == 0  # the same kind: rewritten
    before = (out / "config.json").read_text()
    capsys.readouterr()
    assert main(["simulate", "--steps", "2", "--out", str(out)]) == 2
    assert _one_line(capsys.readouterr().err) == (
        f"inerjax: error: {out} holds a 'translational' run, not a 'simulate' run: "
        "use another --out"
    )
    assert (out / "config.json").read_text() == before
    (out / "config.json").write_text("[1, 2]")
    assert main(["translational", "--out", str(out)]) == 2
    assert "holds a config.json that is not a run's" in capsys.readouterr().err


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"steps": 0}, "steps .* must be >= 1"),
        ({"steps": 2.5}, "steps .* must be >= 1"),
        ({"max_size": float("nan")}, "must be finite"),
        ({"max_size": float("inf")}, "must be finite"),
        ({"step": float("nan")}, "must be finite"),
        ({"step": 0.0}, "need 0 < step <= max_size"),
    ],
)
def test_tolerance_refuses_a_grid_or_a_rollout_it_cannot_judge(kwargs, message):
    """Refused before anything is rolled out: no recovery can be seen in 0 steps, and a
    grid to NaN or infinity has no sizes."""
    from inerjax import gait

    with pytest.raises(ValueError, match=message):
        gait.tolerance(Params(), np.zeros(6), "step_down", **kwargs)


def test_library_entry_points_refuse_bad_arguments_naming_them():
    """Before any solve or optimiser run: the argument at fault is named."""
    from inerjax import design
    from inerjax import design as pareto
    from inerjax.gait import _engine as engine

    problem = design.DesignProblem()
    for kwargs, message in (
        ({"points": 0}, "points must be an integer >= 1"),
        ({"starts": 0}, "starts must be an integer >= 1"),
        ({"max_size": float("nan")}, "max_size must be a finite"),
        ({"lower": -1.0}, "lower must be a finite"),
    ):
        with pytest.raises(ValueError, match=message):
            pareto.pareto_front(problem, **kwargs)
    with pytest.raises(ValueError, match=r"guess must be a step state of shape \(6,\)"):
        engine.solve(Params(), guess=np.zeros(5))
    with pytest.raises(ValueError, match="the batch is empty"):
        engine.solve_vectors(np.zeros((0, 12)))
    with pytest.raises(ValueError, match="fresh must be one flag or 1 flags"):
        engine.solve(Params(), guess=np.zeros(6), fresh=[True, False])
    # Params takes what find_gait takes: scalars and 1-D fields of one length.
    with pytest.raises(ValueError, match=r"K must be a scalar or a 1-D array .* shape \(2, 2\)"):
        Params(K=np.full((2, 2), 1500.0))
    with pytest.raises(ValueError, match="one common length, got K: 2, B: 3"):
        Params(K=np.full(2, 1500.0), B=np.zeros(3))
    assert Params(K=np.full(2, 1500.0), B=np.zeros(1)).K.shape == (2,)
    # The robustness functions take one design and say so.
    from inerjax.gait import _robustness as robustness

    batch = Params(K=np.array([1500.0, 1510.0]))
    for call in (
        lambda: robustness.gait_sensitivity(batch, np.zeros(6)),
        lambda: robustness.sensitivity_gradients(batch, np.zeros(6)),
        lambda: inerjax.gait.tolerance(batch, np.zeros(6), "step_down"),
        lambda: inerjax.gait.rollouts(batch, np.zeros(6), np.zeros((1, 2))),
    ):
        with pytest.raises(ValueError, match=r"params must be one design .* K of shape \(2,\)"):
            call()


@pytest.mark.parametrize("command", ["optimise", "pareto"])
def test_iterations_are_iterations_and_steps_is_their_deprecated_spelling(command, capsys):
    from inerjax.cli import build_parser

    parser = build_parser()
    assert parser.parse_args([command]).steps == 40
    assert parser.parse_args([command, "--iterations", "7"]).steps == 7
    assert "deprecated" not in capsys.readouterr().err
    assert parser.parse_args([command, "--steps", "5"]).steps == 5
    assert f"inerjax {command}: --steps is deprecated, use --iterations" in capsys.readouterr().err
    help_text = parser._subparsers._group_actions[0].choices[command].format_help()
    assert "--iterations M" in help_text and "deprecated spelling of --iterations" in help_text


def test_every_subcommand_s_help_ends_with_examples():
    from inerjax.cli import SUBCOMMANDS, build_parser

    choices = build_parser()._subparsers._group_actions[0].choices
    for module in SUBCOMMANDS:
        name = module.__name__.rsplit(".", 1)[1]
        lines = choices[name].format_help().rstrip().split("\n")
        start = lines.index("examples:")
        assert start > 0 and all(
            line.startswith(f"  inerjax {name}") for line in lines[start + 1 :]
        )
        assert len(lines) - start - 1 >= 1, name


def test_progress_lines_say_how_long_is_left(capsys):
    from inerjax import runs
    from inerjax.cli import optimise as optimise_cli

    assert runs.time_left(10.0, 2, 6) == "20 s" and runs.time_left(5.0, 0, 3) == "unknown"
    assert runs.time_left(100.0, 1, 3) == "3 min"
    info = {"stage": "optimise", "message": "iteration 1/4: best", "elapsed": 10.0}
    optimise_cli._progress({**info, "iteration": 1, "steps": 4})  # 2 of 5 evaluations in 10 s
    optimise_cli._progress({"stage": "grid", "message": "solving the grid", "elapsed": 11.0})
    assert capsys.readouterr().err.splitlines() == [
        "optimise: iteration 1/4: best (at most about 15 s more)",
        "optimise: solving the grid",
    ]


def test_csv_booleans_are_one_spelling_and_read_back_in_both():
    import numpy as np

    from inerjax.design import _fronts as fronts
    from inerjax.runs import _rundir as rundir

    cells = [rundir.csv_cell(v) for v in (True, np.bool_(False), 0.1, 3, None, "x")]
    assert cells == ["true", "false", "0.1", 3, None, "x"]
    header, rows = rundir.records_table([{"ok": True, "v": 1.5}, {"ok": np.False_, "v": None}])
    assert header == ["ok", "v"] and list(rows) == [["true", "1.5"], ["false", None]]
    assert [fronts._value(t) for t in ("true", "false", "True", "False", "", "2")] == [
        True, False, True, False, None, 2,
    ]  # fmt: skip


def test_pareto_s_measure_and_its_deprecated_spelling(capsys):
    from inerjax.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["pareto"]).robustness == "gsn"
    assert parser.parse_args(["pareto", "--measure", "step-down"]).robustness == "step-down"
    assert "deprecated" not in capsys.readouterr().err
    assert parser.parse_args(["pareto", "--robustness", "step-down"]).robustness == "step-down"
    assert "--robustness is deprecated, use --measure" in capsys.readouterr().err


def test_a_run_records_the_source_of_the_whole_package():
    # config.json's "source": the digest of every module of inerjax (not of the runs
    # subpackage the recording code lives in), and "dirty" from the whole package's
    # checkout, so that an edit of the model or the optimiser is seen.
    import hashlib

    import inerjax

    root = Path(inerjax.__file__).resolve().parent
    assert rundir.PACKAGE_ROOT == root
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(path.read_bytes())
    assert rundir.source_sha256() == h.hexdigest()
    assert {"gait/_engine.py", "design/_pareto.py", "runs/_rundir.py"} <= {
        p.relative_to(root).as_posix() for p in root.rglob("*.py")
    }
