"""The robustness constraint (``DesignProblem(max_gsn=...)``), the min_step_down filter
and the speed-robustness front (``inerjax.pareto``, ``inerjax pareto``).

The default (K, B) box shared by the module's fixtures (a smaller box such as K in
1550..1700 N/m finds only unstable gaits from the paper's initial state at its Halton
starts), so the gait engine and the sensitivity programs compile once (and come from
the disk cache on a second run)."""

import csv
import json

import numpy as np
import pytest

from inerjax import design, gait, pareto, robustness
from inerjax.active_set import plan_step
from inerjax.cli import main
from inerjax.gradient_projection import final_result, finished, init, step

RANGES = {"K": (1400.0, 1800.0), "B": (0.0, 0.006)}
SETTINGS = design.OptimiserSettings(steps=12)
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
    assert int(g.status) == gait.CONVERGED
    return theta, np.asarray(g.z, float)


@pytest.fixture(scope="module")
def front(problem):
    return pareto.pareto_front(problem, points=3, starts=2, settings=SETTINGS, max_size=MAX_SIZE)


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


def test_constraint_gradient_is_the_implicit_gsn_gradient(problem, interior):
    """The probe's GSN row: the value of gait_sensitivity and the gradient of
    sensitivity_gradients, which agree with central differences of gait_sensitivity at
    re-solved fixed points."""
    import dataclasses

    theta, z = interior
    pb = dataclasses.replace(problem, max_gsn=20.0)
    pr = design.model_probe(pb)(theta[None], z[None], np.array([False]))
    assert pr.values.shape == (1, 4) and pr.jac.shape == (1, 4, 2)
    gsn = float(robustness.gait_sensitivity(design.design_params(pb, theta), pr.z[0]).gsn[0])
    np.testing.assert_allclose(pr.values[0, 3], gsn, rtol=1e-10)
    for j, h in enumerate((0.5, 2e-5)):
        values = []
        for sign in (1.0, -1.0):
            t = theta.copy()
            t[j] += sign * h
            p = design.design_params(pb, t)
            zj = gait.find_gait(p, guess=pr.z[0]).z
            values.append(float(robustness.gait_sensitivity(p, zj).gsn[0]))
        fd = (values[0] - values[1]) / (2 * h)
        np.testing.assert_allclose(pr.jac[0, 3, j], fd, rtol=2e-4)


@pytest.mark.slow  # the front: an optimiser run and its rollouts (~40 s)
def test_front_is_monotone_feasible_and_re_solves(problem, front):
    recs = front.records
    assert len(recs) == 3 and all(r["found"] for r in recs)
    levels = [r["max_gsn"] for r in recs]
    assert levels == sorted(levels, reverse=True)
    np.testing.assert_allclose(levels[0], front.fast_gsn)
    speeds = [r["speed"] for r in recs]
    assert all(a >= b for a, b in zip(speeds, speeds[1:]))
    assert speeds[0] > speeds[-1]
    for r in recs:
        assert r["gsn_step_down"] <= r["max_gsn"] + 1e-9
        assert r["floquet_max"] <= problem.margin and r["max_compression"] <= 0.2
        assert r["resolve_status"] == "converged" and r["same_gait"]
        assert r["step_down_tolerance"] is not None
    # The tightest level is held (nearly) as an equality: the constraint is active.
    assert recs[-1]["gsn_slack"] < 1e-3
    # One batched run: every level a start of it, all started at the fast optimum.
    assert len(front.constrained.starts) == 3
    np.testing.assert_allclose(front.constrained.starts, [front.fast.theta] * 3)
    assert front.constrained.problem.max_gsn == tuple(front.levels)


@pytest.mark.slow  # the front: an optimiser run and its rollouts (~40 s)
def test_step_down_front_is_the_non_dominated_set(front):
    recs = [dict(r) for r in front.records]
    pareto.mark_non_dominated(recs)
    kept = [r for r in recs if r["non_dominated"]]
    assert kept
    for r in recs:
        if r["non_dominated"]:
            continue
        assert any(
            o["speed"] >= r["speed"] and o["step_down_tolerance"] >= r["step_down_tolerance"]
            for o in kept
        )


def test_min_step_down_filters_the_final_best(problem):
    """A design below min_step_down is not the final best: the fastest that passes."""
    import dataclasses

    pb = dataclasses.replace(problem, min_step_down=0.02)
    starts = design.default_starts(pb, 1)  # the paper's design
    state = init(pb, starts, design.OptimiserSettings(steps=3))
    while not finished(state):
        state = step(state)
    result = final_result(state)
    v = result.verification
    assert v is not None and v["min_step_down"] == 0.02
    checked = v["checked"]
    assert [c["speed"] for c in checked] == sorted((c["speed"] for c in checked), reverse=True)
    assert all(not c["passed"] for c in checked[:-1])
    if v["passed"]:
        assert checked[-1]["passed"] and result.best.speed == checked[-1]["speed"]
        assert result.best_plan is not None
        plan = plan_step(
            pb,
            result.settings,
            pb.to_box(np.array(result.best.theta)),
            np.array([result.best.speed, result.best.floquet_max, result.best.max_compression]),
            np.array(result.best.gradients),
        )
        np.testing.assert_allclose(plan.multipliers, result.best_plan.multipliers)
    else:
        assert result.best is None


@pytest.mark.slow  # the front: an optimiser run and its rollouts (~40 s)
def test_cli_writes_its_files(front, tmp_path, capsys):
    out = tmp_path / "run"
    args = ["pareto", "--points", "2", "--starts", "2", "--steps", "12", "--out", str(out)]
    args += ["--range", "K", "1400", "1800", "--step-down-max", str(MAX_SIZE)]
    assert main(args) == 0
    assert "pass the step-down test" in capsys.readouterr().out
    assert {p.name for p in out.iterdir()} >= {"config.json", "pareto.csv", "pareto.png"}
    rows = list(csv.DictReader((out / "pareto.csv").open()))
    assert len(rows) == 2 and rows[0]["found"] == "True"
    # every digit: the level-0 limit is the fast optimum's GSN, as in the library run
    assert float(rows[0]["max_gsn"]) == pytest.approx(front.fast_gsn, rel=1e-9)
    config = json.loads((out / "config.json").read_text())
    assert config["summary"]["found"] == 2


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--range", "K", "a", "2"], "--range K"),
        (["--vars", "K", "nope"], "--vars"),
        (["--step-down-max", "0"], "--step-down-max"),
    ],
)
def test_cli_refuses_bad_arguments(extra, message, tmp_path, capsys):
    assert main(["pareto", "--no-write", *extra]) == 2
    assert message in capsys.readouterr().err
