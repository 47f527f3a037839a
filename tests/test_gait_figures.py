"""The periodic gait made visible: ``inerjax gait --out`` writes the gait's one-step
trajectory, its animation and its Floquet multipliers with config.json; the drawn step
closes the gait (its end, through the impact map, is the fixed point it started from);
``inerjax optimise`` draws its optimum's gait and sets the paper design's beside it.

Compilation dominates: the gait solves go through the gait engine's one compiled program
(shared with the other modules through the persistent cache) and the trajectory through
``step_trajectory``'s; the command-line runs are module fixtures, run once.
"""

import contextlib
import io
import json

import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

import inerjax.design
from inerjax import gait, plots
from inerjax import robot as hybrid
from inerjax import runs as checkpoint
from inerjax.cli import main
from inerjax.design import _optimise as opt
from inerjax.results import Result
from inerjax.robot._params import PARAM_FIELDS, Params
from inerjax.robot._simulate import step_trajectory
from inerjax.runs import _budget as budget

GAIT_FILES = ["config.json", "trajectory.png", "animation.gif", "floquet.png"]
# The small box of tests/test_optimise.py (its optimum on the stability margin), a few
# steps, no grid and no map: the optimiser's part of the run stays short.
OPTIMISE_ARGS = [
    "optimise",
    "--range",
    "K",
    "1500",
    "1550",
    "--range",
    "B",
    "0.001",
    "0.004",
    "--K",
    "1500",
    "--B",
    "0.001",
    "--iterations",
    "6",
    "--grid",
    "0",
    "--map",
    "0",
]
GIF_SIZE = (800, 440)


def _run(argv):
    """``main(argv)``: the exit status and what it printed on stdout."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(argv)
    return status, out.getvalue()


@pytest.fixture(scope="module")
def paper_gait():
    return gait.find_gait(Params())


@pytest.fixture(scope="module")
def gait_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("gait") / "run"
    status, out = _run(["gait", "--out", str(folder), "--margin", "0.99", "--json"])
    assert status == 0
    return folder, json.loads(out)


@pytest.fixture(scope="module")
def optimise_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("optimise") / "run"
    status, out = _run([*OPTIMISE_ARGS, "--out", str(folder)])
    assert status == 0
    return folder, out, json.loads((folder / "result.json").read_text())


def _png(path):
    assert path.read_bytes().startswith(b"\x89PNG\r\n\x1a\n"), path
    with Image.open(path) as im:
        return im.format, im.size


def _gif(path):
    with Image.open(path) as im:
        return im.format, im.size, im.n_frames, im.info["duration"]


# -- inerjax gait --out -----------------------------------------------------------------


def test_gait_writes_its_run_folder(gait_run, paper_gait):
    folder, printed = gait_run
    assert sorted(p.name for p in folder.iterdir()) == sorted(GAIT_FILES)
    config = json.loads((folder / "config.json").read_text())
    assert list(printed)[0] == "schema_version" and printed["schema_version"] == 1
    result = {k: v for k, v in printed.items() if k != "schema_version"}
    assert config["command"] == "gait" and config["result"] == result
    assert config["params"] == {f: float(getattr(Params(), f)) for f in PARAM_FIELDS}
    assert config["jax_enable_x64"] is True and "source" in config
    # The numbers are find_gait's (the same engine program).
    rec, g = config["result"], paper_gait
    assert rec["status"] == "converged" and rec["stable"]
    for name in (*gait.GAIT_OUTPUTS, "floquet_max"):
        assert rec[name] == pytest.approx(float(getattr(g, name)), rel=1e-12), name
    np.testing.assert_allclose(rec["z"], np.asarray(g.z), rtol=0, atol=1e-12)
    floquet = np.array([complex(*f) for f in rec["floquet"]])
    np.testing.assert_allclose(
        np.sort_complex(floquet), np.sort_complex(np.asarray(g.floquet)), atol=1e-10
    )
    # The drawn step closes the gait (see test_the_drawn_step_closes_the_gait).
    assert config["trajectory"]["closure"] < 1e-9


def test_gait_with_no_write_prints_the_same_result_and_writes_nothing(gait_run, tmp_path, capsys):
    # The run-folder options of every subcommand: --no-write beats --out.
    out = tmp_path / "not_written"
    assert main(["gait", "--K", "1500", "--B", "0", "--json", "--out", str(out), "--no-write"]) == 0
    assert json.loads(capsys.readouterr().out) == gait_run[1] and not out.exists()
    # The estimate: measured costs, figures only when a folder is written.
    plain, drawn = budget.gait_estimate(False, False, 3), budget.gait_estimate(True, True, 20)
    assert plain.seconds == budget.GAIT_S and plain.what == "1 design"
    parts = budget.GAIT_S + budget.GAIT_ROBUSTNESS_S + budget.GAIT_FIGURES_S
    assert drawn.seconds == pytest.approx(parts + 20 * budget.GAIT_ANIMATION_STEP_S)
    assert drawn.what == "1 design, its robustness (3 tolerances), figures (20 animated steps)"


def test_gait_figures_are_images_of_the_expected_size(gait_run):
    folder, _ = gait_run
    fmt, (w, h) = _png(folder / "trajectory.png")
    assert fmt == "PNG" and 900 <= w <= 1400 and 1100 <= h <= 1500  # 7 x 8.6 in at 150 dpi
    fmt, (w, h) = _png(folder / "floquet.png")
    assert fmt == "PNG" and 1300 <= w <= 1700 and 700 <= h <= 1000  # 10 x 5.9 in
    fmt, size, frames, delay = _gif(folder / "animation.gif")
    assert fmt == "GIF" and size == GIF_SIZE and 100 <= frames <= 200
    assert delay % 10 == 0 and delay >= 20  # GIF's unit is 10 ms
    # a few hundred kB for three steps
    assert 20_000 < (folder / "animation.gif").stat().st_size < 600_000


def test_the_drawn_step_closes_the_gait(paper_gait):
    # One step from z*: its end (touch-down, just before the impact) through the impact
    # map (eqs 14-16) is z* again, as the fixed point says; its time and foot position
    # are the gait's step time and step length.
    p, g = Params(), paper_gait
    traj = step_trajectory(g.z, p)
    assert int(traj.status) == Result.OK and bool(traj.stance[0]) and not bool(traj.stance[-1])
    q, qd = traj.q[-1], traj.qdot[-1]
    qd_plus, _ = hybrid.impact_map(q, qd, p)
    end = jnp.concatenate([q[:3], qd_plus[:3]])
    np.testing.assert_allclose(np.asarray(end), np.asarray(g.z), rtol=0, atol=1e-9)
    assert float(q[4]) == pytest.approx(0.0, abs=1e-9)  # the foot on the ground
    assert float(traj.t[-1]) == pytest.approx(float(g.step_time), rel=1e-12)
    assert float(q[3]) == pytest.approx(float(g.step_length), rel=1e-9)
    # Repeated, the steps join: positions continuous from each step into the next.
    steps = plots.repeat_step(traj, 3, float(g.step_time), float(g.step_length))
    assert np.shape(steps.q) == (3, *np.shape(traj.q)) and np.shape(steps.t) == (3, 401)
    np.testing.assert_allclose(steps.q[:-1, -1, :4], steps.q[1:, 0, :4], rtol=0, atol=1e-9)
    np.testing.assert_allclose(steps.t[:-1, -1], steps.t[1:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(steps.q[2, 0, 3], 2 * float(g.step_length), rtol=1e-12)


def test_gait_without_out_writes_nothing(tmp_path, monkeypatch, paper_gait):
    monkeypatch.chdir(tmp_path)
    status, out = _run(["gait"])
    assert status == 0 and out.startswith("gait: converged") and "wrote" not in out
    assert list(tmp_path.iterdir()) == []


def test_gait_checks_its_folder_before_computing(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(gait, "gait_gradients", lambda *a, **k: pytest.fail("computed"))
    blocker = tmp_path / "f"
    blocker.write_text("x\n")
    assert main(["gait", "--out", str(blocker)]) == 2
    assert str(blocker) in capsys.readouterr().err
    assert main(["gait", "--out", str(tmp_path / "g"), "--margin", "1.5"]) == 2
    assert "--margin" in capsys.readouterr().err


def test_gait_prints_its_result_before_drawing(tmp_path, capsys, monkeypatch, paper_gait):
    """An interrupted drawing (Ctrl-C, a timeout's signal) loses no result: the JSON is
    out first, and no temporary file stays in the folder."""
    from inerjax.cli import gait as gait_cli

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(gait_cli, "_stage_figures", interrupt)
    out = tmp_path / "run"
    assert main(["gait", "--json", "--out", str(out)]) == 130
    captured = capsys.readouterr()
    assert json.loads(captured.out)["converged"] is True
    assert captured.err.strip().splitlines()[-1] == "inerjax: interrupted"
    assert not out.exists()  # created by this run and left empty: removed


# -- inerjax optimise: the optimum's gait beside the paper design's ----------------------


@pytest.mark.slow  # an end-to-end optimise run with its figures
def test_optimise_draws_the_optimum_gait_and_the_paper_design(optimise_run):
    folder, printed, summary = optimise_run
    files = {p.name for p in folder.iterdir()}
    expected = {"config.json", "result.json", "history.csv", *opt.FIGURES, *opt.GAIT_FIGURES}
    assert files == expected | {
        "state",
        "columns.csv",
    }  # state/: the kept calls a rerun resumes from
    assert any((folder / checkpoint.CALLS_FOLDER).glob("solve-*.pkl"))
    for name in ("gait_trajectory.png", "gait_floquet.png", "gait_comparison.png"):
        assert _png(folder / name)[0] == "PNG", name
    fmt, size, frames, _ = _gif(folder / "gait_animation.gif")
    assert fmt == "GIF" and size == GIF_SIZE and 100 <= frames <= 200
    assert (folder / "gait_animation.gif").stat().st_size < 600_000
    # The existing lines first, then the two gaits' rows, then what was written.
    lines = printed.splitlines()
    assert lines[0].startswith("optimise: best design K = ")
    assert lines[-1] == f"wrote {folder}/: " + " ".join(
        [
            "config.json",
            "result.json",
            "history.csv",
            *opt.FIGURES,
            *opt.GAIT_FIGURES,
            "columns.csv",
        ]
    )
    paper, best = summary["paper_design"], summary["optimum_gait"]
    row = next(line for line in lines if line.startswith("  paper design "))
    assert f"{paper['speed']:.5f}" in row and f"{paper['floquet_max']:.6f}" in row
    row = next(line for line in lines if line.startswith("  optimum "))
    assert f"{best['speed']:.5f}" in row and f"{best['step_length']:.4f}" in row


@pytest.mark.slow  # an end-to-end optimise run with its figures
def test_optimise_result_has_the_paper_design_gait(optimise_run, paper_gait):
    _, _, summary = optimise_run
    paper, g = summary["paper_design"], paper_gait
    assert (paper["K"], paper["B"]) == inerjax.design.PAPER_DESIGN == (1500.0, 0.0)
    assert paper["status"] == "converged" and paper["stable"]
    for name in ("speed", "step_length", "step_time", "floquet_max"):
        assert paper[name] == pytest.approx(float(getattr(g, name)), rel=1e-12), name
    # The optimum's gait drawn is the one the optimiser found (warm from its z*).
    best, drawn = summary["best"], summary["optimum_gait"]
    assert (drawn["K"], drawn["B"]) == (best["K"], best["B"])
    for name in ("speed", "step_length", "step_time", "floquet_max"):
        assert drawn[name] == pytest.approx(best[name], rel=1e-9), name
    assert max(abs(complex(*f)) for f in drawn["floquet"]) == pytest.approx(
        drawn["floquet_max"], rel=1e-12
    )
    gain = paper["optimum_minus_paper_design_speed"]
    assert gain == pytest.approx(drawn["speed"] - paper["speed"]) and gain > 0.3
    assert "gaits" in summary["timing_s"]
