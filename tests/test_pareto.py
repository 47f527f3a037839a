"""The robustness constraint (``DesignProblem(max_gsn=...)``), the min_step_down filter
and the speed-robustness front (``inerjax.design``, ``inerjax pareto``).

The default (K, B) box shared by the module's fixtures (a smaller box such as K in
1550..1700 N/m finds only unstable gaits from the paper's initial state at its Halton
starts), so the gait engine and the sensitivity programs compile once (and come from
the disk cache on a second run). The front is computed once, by the command line (the
one end-to-end run of ``inerjax pareto``): its files are checked, and the
``ParetoFront`` it computed (captured from ``pareto.pareto_front``) is what the library
checks read."""

import contextlib
import io
import json
import math
import re
import shutil
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import inerjax.design
from conftest import assert_columns_described
from inerjax import gait
from inerjax import runs as checkpoint
from inerjax.cli import main
from inerjax.design import _fronts as fronts
from inerjax.design import _pareto as pareto
from inerjax.design import _problem as design
from inerjax.design._active_set import plan_step
from inerjax.design._gradient_projection import final_result, finished, init, step
from inerjax.results import Result

RANGES = {"K": (1400.0, 1800.0), "B": (0.0, 0.006)}
#: The stored co-design front (a seed front that varies the gains).
COUPLED_FRONT = Path(__file__).resolve().parents[1] / "docs" / "robust" / "coupled" / "pareto.csv"
SETTINGS = design.OptimiserSettings(steps=12, reachable=True)  # as pareto_front's default
# A short step-down grid (2 mm up to 2 cm): the checks' rollouts stay cheap.
MAX_SIZE = 0.02


@pytest.fixture(scope="module")
def problem():
    return design.DesignProblem(ranges=RANGES)


@pytest.fixture(scope="module")
def interior(problem):
    """An interior design and its gait (fresh solve)."""
    theta = np.array([1600.0, 0.003])
    g = gait.find_gait(design.design_params(problem, theta))
    assert int(g.status) == Result.CONVERGED
    return theta, np.asarray(g.z, float)


#: The front's command: two levels (the two ends), the constrained run's 2 x 2 starts one
#: batch of the engine; the default box and SETTINGS (reachable trials, 12 steps).
FRONT_ARGS = ["pareto", "--points", "2", "--starts", "2", "--iterations", str(SETTINGS.steps)]
FRONT_ARGS += ["--range", "K", *map(str, RANGES["K"]), "--step-down-max", str(MAX_SIZE)]


@pytest.fixture(scope="module")
def front_run(tmp_path_factory):
    """``inerjax pareto`` run once: its folder, what it printed and the ParetoFront it
    computed."""
    out = tmp_path_factory.mktemp("pareto") / "run"
    computed = []

    def capture(*args, **kwargs):
        computed.append(pareto_front(*args, **kwargs))
        return computed[-1]

    pareto_front = pareto.pareto_front
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(io.StringIO()) as printed:
        mp.setattr(inerjax.design, "pareto_front", capture)
        assert main([*FRONT_ARGS, "--out", str(out)]) == 0
    (front,) = computed
    return out, printed.getvalue(), front


@pytest.fixture(scope="module")
def front(problem, front_run):
    front = front_run[2]
    assert front.problem.variables == problem.variables
    np.testing.assert_array_equal(
        [front.problem.lower, front.problem.upper], [problem.lower, problem.upper]
    )
    assert front.unconstrained.settings == SETTINGS
    return front


def test_default_problem_is_unchanged(problem):
    assert problem.max_gsn is None and problem.min_step_down is None
    assert problem.constraint_names == design.CONSTRAINTS
    assert problem.outputs == design.OBJECTIVE_OUTPUTS
    values = np.array([1.2, 0.995, 0.1])
    expected = (values[1:3] - np.array([0.99, 0.2])) / np.array(design.CONSTRAINT_SCALES)
    np.testing.assert_array_equal(problem.constraints(values), expected)


def test_max_gsn_validation_and_per_start_limits(problem):
    import dataclasses

    for bad in (0.0, -1.0, np.inf, [], [[1.0]]):
        with pytest.raises(ValueError, match="max_gsn"):
            dataclasses.replace(problem, max_gsn=bad)
    with pytest.raises(ValueError, match="min_step_down"):
        dataclasses.replace(problem, min_step_down=0.0)
    pb = dataclasses.replace(problem, max_gsn=np.array([16.0, 12.0]))
    assert pb.max_gsn == (16.0, 12.0)
    assert pb.constraint_names == (*design.CONSTRAINTS, design.ROBUSTNESS)
    g = pb.constraints(np.array([[1.0, 0.98, 0.1, 14.0], [1.0, 0.98, 0.1, 14.0]]))
    np.testing.assert_allclose(g[:, 2], [-2.0, 2.0])
    with pytest.raises(ValueError, match="one limit a start"):
        pb.constraints(np.array([1.0, 0.98, 0.1, 14.0]))
    with pytest.raises(ValueError, match="max_gsn has 2 limits"):
        init(pb, np.array([[1600.0, 0.003]] * 3), SETTINGS, probe=lambda *a: None)


@pytest.mark.slow  # the GSN programs (test_robustness.py checks the gradients in the quick tier)
def test_constraint_gradient_is_the_implicit_gsn_gradient(problem, interior):
    """The probe's GSN row: the value of gait_sensitivity and the gradient of
    sensitivity_gradients, which agree with central differences of gait_sensitivity at
    re-solved fixed points."""
    import dataclasses

    theta, z = interior
    pb = dataclasses.replace(problem, max_gsn=20.0)
    pr = design.model_probe(pb)(theta[None], z[None], np.array([False]))
    assert pr.values.shape == (1, 4) and pr.jac.shape == (1, 4, 2)
    gsn = float(gait.gait_sensitivity(design.design_params(pb, theta), pr.z[0]).gsn[0])
    np.testing.assert_allclose(pr.values[0, 3], gsn, rtol=1e-10)
    for j, h in enumerate((0.5, 2e-5)):
        values = []
        for sign in (1.0, -1.0):
            t = theta.copy()
            t[j] += sign * h
            p = design.design_params(pb, t)
            zj = gait.find_gait(p, guess=pr.z[0]).z
            values.append(float(gait.gait_sensitivity(p, zj).gsn[0]))
        fd = (values[0] - values[1]) / (2 * h)
        np.testing.assert_allclose(pr.jac[0, 3, j], fd, rtol=2e-4)


@pytest.mark.slow  # the front: an optimiser run and its rollouts (~40 s)
def test_front_is_monotone_feasible_and_re_solves(problem, front):
    recs = front.records
    assert len(recs) == 2 and all(r["found"] for r in recs)
    levels = [r["max_gsn"] for r in recs]
    assert levels == sorted(levels, reverse=True)
    np.testing.assert_allclose(levels[0], front.fast_gsn)
    speeds = [r["speed"] for r in recs]
    assert all(a >= b for a, b in zip(speeds, speeds[1:]))
    assert speeds[0] > speeds[-1]
    for r in recs:
        assert r["gsn_step_down"] <= r["max_gsn"] + 1e-9
        assert r["floquet_max"] <= problem.margin and r["max_compression"] <= 0.2
        assert r["resolve_status"] == "converged"
        assert r["step_down_tolerance"] is not None
    # The fast end is the optimiser's gait, reached again from the paper's initial state.
    assert recs[0]["same_gait"] and recs[0]["source_end"] == "fast"
    # The tightest level is held (nearly) as an equality: the constraint is active.
    assert recs[-1]["gsn_slack"] < 1e-3
    # One batched run: every level two starts of it, at the fast optimum and the robust end.
    robust = front.robust.best
    assert len(front.constrained.starts) == 4
    np.testing.assert_allclose(front.constrained.starts[:2], [front.fast.theta] * 2)
    np.testing.assert_allclose(front.constrained.starts[2:], [robust.theta] * 2)
    assert front.constrained.problem.max_gsn == tuple(front.levels) * 2
    # The fast optimum is level 0's design (level 0's limit is its own GSN, and two of
    # the level's starts are at it, a KKT point of the unconstrained problem): its
    # reference keeps that record's tolerance.
    fast_ref = front.references["fast_optimum"]
    assert fast_ref["theta"] == [recs[0][n] for n in problem.variables]
    assert fast_ref["step_down_tolerance"] == recs[0]["step_down_tolerance"]


def test_the_fast_end_starts_at_the_fastest_seeds_too(problem, monkeypatch):
    """Seeded (``--seed-front``), the unconstrained run starts at the front's own starts
    and at the ``FAST_END_SEEDS`` fastest seeds, so that the fast end (and the levels
    below it) begins no slower than the seed front's fastest design; unseeded, at the
    front's own starts only."""
    seen, lines = [], []

    class Run:
        best = object()

    monkeypatch.setattr(pareto, "optimise", lambda p, starts, s: seen.append(starts) or Run)
    seeds = [fronts.Seed(np.array([1600.0 + i, 0.006]), np.zeros(6), 10.0 - i) for i in range(6)]
    pareto.run_unconstrained(problem, 2, SETTINGS, lines.append, seeds)
    pareto.run_unconstrained(problem, 2, SETTINGS, lines.append)
    (seeded, plain) = seen
    np.testing.assert_array_equal(seeded[:2], pareto.front_starts(problem, 2))
    np.testing.assert_array_equal(seeded[2:], [s.theta for s in seeds[: pareto.FAST_END_SEEDS]])
    np.testing.assert_array_equal(plain, pareto.front_starts(problem, 2))
    assert "2 starts (and 4 seeds)" in lines[0] and "seeds" not in lines[1]


@pytest.mark.slow  # the front: an optimiser run and its rollouts (~40 s)
def test_robust_end_is_the_least_gsn_found(problem, front):
    """The robust end minimises the GSN: its value (the rows of that run hold -GSN as
    their objective) is the probe's, it is below the GSN of every feasible design the
    unconstrained run met, and it is the lowest level."""
    robust = front.robust.best
    assert robust is not None and robust.feasible
    g_robust = float(pareto.row_gsn(problem, [robust])[0])
    np.testing.assert_allclose(-robust.speed, g_robust, rtol=1e-12)
    seen = [r for r in front.unconstrained.history if r.accepted and r.feasible]
    assert g_robust <= np.min(pareto.row_gsn(problem, seen)) + 1e-12
    assert front.lower_bound["g_low"] == pytest.approx(g_robust, rel=1e-12)
    np.testing.assert_allclose(front.levels[-1], g_robust)
    # Its objective went down the GSN: every start's best is at most its start's value
    # (the objective column is -GSN), for every start that began on a feasible design.
    checked = 0
    for s in front.robust.per_start:
        first = next(r for r in front.robust.history if r.start == s.start and r.iteration == 0)
        if first.accepted and first.feasible:
            assert s.best is not None and s.best.speed >= first.speed
            checked += 1
    assert checked >= 1
    end = front.references["robust_end"]
    assert end["gsn_step_down"] == pytest.approx(g_robust, rel=1e-9)
    # It is feasible for the tightest level, whose design is then at least as fast.
    assert front.records[-1]["speed"] >= end["speed"] - 1e-12


@pytest.mark.slow  # the front: an optimiser run and its rollouts (~40 s)
def test_step_down_front_is_the_non_dominated_set(front):
    recs = [dict(r) for r in front.records]
    fronts.mark_non_dominated(recs)
    kept = [r for r in recs if r["non_dominated"]]
    assert kept and all(fronts.is_verified(r) for r in kept)
    for r in recs:
        if r["non_dominated"] or not fronts.is_verified(r):
            continue
        assert any(
            o["speed"] >= r["speed"] and o["step_down_tolerance"] >= r["step_down_tolerance"]
            for o in kept
        )
    # A design that is not verified is no candidate, however fast and tolerant it is.
    before = [r["non_dominated"] for r in recs]
    fake = dict(recs[0], same_gait=False, speed=recs[0]["speed"] + 1.0, step_down_tolerance=1.0)
    fronts.mark_non_dominated([*recs, fake])
    assert not fake["non_dominated"] and [r["non_dominated"] for r in recs] == before


#: From the paper's design, 3 steps: the iterates' step-down tolerances, fastest first,
#: measured 0.030 m (1.2453 m/s), 0.052 m (1.1614 m/s) and 0.09 m (the paper's design):
#: a limit between the first two rejects the fastest and keeps the second.
MIN_STEP_DOWN = 0.04


@pytest.mark.slow  # step-down rollouts of two checked designs (~20 s)
def test_min_step_down_filters_the_final_best(problem):
    """A design below min_step_down is not the final best: the fastest that passes."""
    import dataclasses

    pb = dataclasses.replace(problem, min_step_down=MIN_STEP_DOWN)
    starts = design.default_starts(pb, 1)  # the paper's design
    state = init(pb, starts, design.OptimiserSettings(steps=3))
    while not finished(state):
        state = step(state)
    result = final_result(state)
    v = result.verification
    assert v is not None and v["min_step_down"] == MIN_STEP_DOWN
    checked = v["checked"]
    assert [c["speed"] for c in checked] == sorted((c["speed"] for c in checked), reverse=True)
    # The fastest feasible iterate fails the limit; the next one passes and is the best.
    assert len(checked) == 2 and not checked[0]["passed"] and checked[1]["passed"]
    fastest = max(r.speed for r in result.history if r.accepted and r.feasible)
    assert checked[0]["speed"] == fastest > checked[1]["speed"]
    assert v["passed"] and result.best.speed == checked[1]["speed"]
    assert result.best_plan is not None
    plan = plan_step(
        pb,
        result.settings,
        pb.to_box(np.array(result.best.theta)),
        np.array([result.best.speed, result.best.floquet_max, result.best.max_compression]),
        np.array(result.best.gradients),
    )
    np.testing.assert_allclose(plan.multipliers, result.best_plan.multipliers)


@pytest.mark.slow  # the front: an optimiser run and its rollouts (~40 s)
def test_cli_writes_its_files(front_run):
    """The run's files, one row a level, and the summary of config.json agreeing with
    pareto.csv to every digit."""
    out, printed, front = front_run
    assert "pass the step-down test" in printed and "robust end (least GSN)" in printed
    # The headline is the fastest verified design; the fast optimum follows.
    fastest = max(r["speed"] for r in front.records if fronts.is_verified(r))
    lines = printed.splitlines()
    assert lines[0].startswith(f"pareto: fastest verified design {fastest:.5f} m/s (level ")
    assert lines[1].startswith(f"pareto: fast optimum {front.fast.speed:.5f} m/s")
    assert {p.name for p in out.iterdir()} >= {"config.json", "pareto.csv", "pareto.png"}
    assert_columns_described(out, ["pareto.csv", "history.csv"])
    rows = fronts.read_front(out / "pareto.csv")
    summary = json.loads((out / "config.json").read_text())["summary"]
    assert len(rows) == 2 and [r["max_gsn"] for r in rows] == summary["levels"]
    assert summary["found"] == sum(r["found"] for r in rows)
    assert summary["same_gait"] == sum(bool(r["same_gait"]) for r in rows)
    assert rows[0]["max_gsn"] == summary["fast_gsn"]
    assert rows[-1]["max_gsn"] == summary["lower_bound"]["g_low"]
    # The files are the computed front's, to every digit.
    assert [r["speed"] for r in rows] == [r["speed"] for r in front.records]
    assert [r["at_bounds"] for r in rows] == [r["at_bounds"] for r in front.records]
    # history.csv: every design of every run, in order, with its run and its GSN limit.
    history = fronts.read_front(out / "history.csv")
    runs = {"unconstrained": front.unconstrained, "robust_end": front.robust}
    runs.update(constrained=front.constrained, refinement=front.refinement)
    # Every digit; a speed not available (no gait) is an empty cell, read back as None.
    speed = lambda v: None if math.isnan(v) else repr(v)
    expected = [
        (name, r.start, r.iteration, speed(r.speed), r.accepted)
        for name, result in runs.items()
        if result is not None
        for r in result.history
    ]
    assert [
        (
            h["run"],
            h["start"],
            h["iteration"],
            h["speed"] if h["speed"] is None else repr(h["speed"]),
            h["accepted"],
        )
        for h in history
    ] == expected
    limits = front.constrained.problem.max_gsn
    assert all(h["max_gsn"] == limits[h["start"]] for h in history if h["run"] == "constrained")
    assert all(
        h["max_gsn"] is None
        for h in history
        if h["run"] != "constrained" and h["run"] != "refinement"
    )
    assert summary["fast_gsn"] == front.fast_gsn


@pytest.mark.slow  # the front's last third recomputed, then a rerun that computes nothing
def test_a_front_killed_two_thirds_through_resumes_to_the_same_file(front_run, tmp_path, capsys):
    """The state a kill leaves: the calls kept in the order they finished, the last ones
    missing. The same command in that folder computes only those and writes the same
    pareto.csv, byte for byte; rerun once more, it computes nothing."""
    out = tmp_path / "killed"
    shutil.copytree(front_run[0], out)  # the files with their times
    kept = sorted((out / checkpoint.CALLS_FOLDER).glob("*.pkl"), key=lambda p: p.stat().st_mtime_ns)
    total, left = len(kept), 2 * len(kept) // 3
    for path in kept[left:]:
        path.unlink()
    (out / "pareto.csv").unlink()
    assert main([*FRONT_ARGS, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    # Only the missing calls are computed (a call made twice in a run is kept once, so
    # the calls taken from the folder may outnumber its files).
    where = re.escape(str(out / checkpoint.CALLS_FOLDER))
    found = re.search(rf"pareto: resumed: (\d+) of (\d+) computations taken from {where} ", err)
    assert found, err[-2000:]
    hits, calls = int(found[1]), int(found[2])
    assert calls - hits == total - left and hits >= left
    assert f"({total - left} computed now)" in err
    assert (out / "pareto.csv").read_bytes() == (front_run[0] / "pareto.csv").read_bytes()
    assert main([*FRONT_ARGS, "--out", str(out)]) == 0
    assert "(0 computed now)" in capsys.readouterr().err
    assert (out / "pareto.csv").read_bytes() == (front_run[0] / "pareto.csv").read_bytes()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--range", "K", "a", "2"], "--range K"),
        (["--vars", "K", "nope"], "--vars"),
        (["--step-down-max", "0"], "--step-down-max"),
        # the start outside its box is refused, as optimise refuses it (it was clipped)
        (["--K", "1700", "--range", "K", "1400", "1600"], "the start (--K): K = 1700"),
        (["--range", "K", "1400", "1600", "--range", "K", "1450", "1700"], "given twice"),
        (["--seed-front", "no/such.csv"], "--seed-front no/such.csv cannot be read"),
        (["--seed-front", str(COUPLED_FRONT)], "varies KP1, not a variable"),
    ],
)
def test_cli_refuses_bad_arguments(extra, message, tmp_path, capsys):
    assert main(["pareto", "--no-write", *extra]) == 2
    assert message in capsys.readouterr().err


def test_ctrl_c_in_the_fast_end_stops_the_robust_end_before_it_returns(monkeypatch):
    """The robust end runs on a thread of its own beside the fast end: Ctrl-C (or an
    error) in the fast end stops it at its next probe and waits for it, so that no
    computation outlives the command (a thread left inside XLA aborts the interpreter's
    exit: measured, exit status -6 instead of 130)."""
    probes, probing = [], threading.Event()

    def robust_end(problem, starts, settings, say, stop):
        while not stop.wait(0.01):  # the probe's check, once an optimiser call
            probes.append(1)
            probing.set()
        raise checkpoint.Cancelled("stopped")

    def fast_end(*args):
        assert probing.wait(10)
        raise KeyboardInterrupt

    monkeypatch.setattr(pareto, "run_robust_end", robust_end)
    monkeypatch.setattr(pareto, "run_unconstrained", fast_end)
    monkeypatch.setattr(pareto.gait, "prepare", lambda names, settings: None)
    threads = threading.active_count()
    with pytest.raises(KeyboardInterrupt):
        problem = SimpleNamespace(variables=("K", "B"), settings=None)
        pareto.run_ends(problem, 4, None, print, (), None, 0.1, {}, ahead=None)
    assert probes and threading.active_count() == threads
    n = len(probes)
    time.sleep(0.05)
    assert len(probes) == n  # stopped, not left running
