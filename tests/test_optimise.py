"""Design optimisation: the constrained optimiser on smooth problems with known optima,
the running model in a small box whose optimum is on a bound and on the stability
margin (checked against an independent root-find, a fresh re-solve from the paper's
initial state and a coarse grid) and the command line (the notebook: test_notebooks.py).

Compilation dominates: every real-model evaluation in this module (and in the CLI run,
through the persistent cache) goes through the gait engine's one compiled program
(:mod:`inerjax.gait`), shared with the other modules.
"""

import contextlib
import csv
import io
import json
import pickle
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import inerjax.design
import inerjax.gait
from conftest import assert_columns_described, assert_figure
from inerjax import runs
from inerjax.cli import main
from inerjax.design import _optimise as opt
from inerjax.gait import _engine as engine
from inerjax.plots.run_figures import optimisation_figures
from inerjax.results import Result
from inerjax.runs import _checkpoint as checkpoint
from inerjax.runs import csv_cell

BATCH = 4  # the CLI's default --starts: one batch size, one compiled program

# A box on the fast branch where the stability margin runs through it: speed rises
# along the margin line with K, so the optimum is K at its upper bound and B on the
# margin (B free).
SMALL = dict(ranges={"K": (1500.0, 1550.0), "B": (0.001, 0.004)})
SMALL_START = (1500.0, 0.001)


# -- smooth problems through the same optimiser ----------------------------------------


def _smooth_probe(theta, guess, fresh):
    """speed = 100 B - ((K - 1650)/100)^2, "floquet_max" = 0.8 + 40 B + ((K - 1600)/200)^2,
    compression 0.1; no gait where floquet_max >= 1 (as the model's branch ends at its
    stability boundary)."""
    K, B = theta[:, 0], theta[:, 1]
    n = len(K)
    speed = 100 * B - ((K - 1650) / 100) ** 2
    floquet = 0.8 + 40 * B + ((K - 1600) / 200) ** 2
    values = np.stack([speed, floquet, np.full(n, 0.1)], 1)
    jac = np.zeros((n, 3, 2))
    jac[:, 0] = np.stack([-2 * (K - 1650) / 100**2, np.full(n, 100.0)], 1)
    jac[:, 1] = np.stack([2 * (K - 1600) / 200**2, np.full(n, 40.0)], 1)
    z = np.zeros((n, 6))
    z[:, 0], z[:, 1] = K / 1000, B * 100
    dz = np.zeros((n, 6, 2))
    dz[:, 0, 0], dz[:, 1, 1] = 1e-3, 100.0
    none = floquet >= 1.0
    values[none], jac[none], z[none] = np.nan, np.nan, np.nan
    status = np.where(none, inerjax.Result.NO_GAIT, Result.CONVERGED)
    return inerjax.design.Probe(
        status, [inerjax.gait.status_name(s) for s in status], values, jac, z, dz, {}
    )


def _smooth_optimum(K_max):
    # Interior along the margin: stationarity of speed - lam floquet gives
    # -(K - 1650) = 0.625 (K - 1600); with K <= K_max, K* = min(that, K_max).
    K = min((1650 + 0.625 * 1600) / 1.625, K_max)
    B = (0.19 - ((K - 1600) / 200) ** 2) / 40
    return K, B, 100 * B - ((K - 1650) / 100) ** 2


@pytest.mark.parametrize("K_max", [1800.0, 1620.0], ids=["on-margin", "on-margin-and-bound"])
def test_smooth_problem_reaches_the_known_optimum(K_max):
    problem = opt.DesignProblem(ranges={"K": (1400.0, K_max), "B": (0.0, 0.006)})
    starts = inerjax.design.default_starts(problem, 4, start={"K": 1500.0, "B": 0.0})
    starts = np.concatenate([starts, [[1450.0, 0.006]]])  # no "gait" there
    result = opt.optimise(problem, starts, opt.OptimiserSettings(steps=80), probe=_smooth_probe)
    K, B, speed = _smooth_optimum(K_max)
    best = result.best
    assert best.feasible and best.floquet_max <= problem.margin
    assert best.speed == pytest.approx(speed, abs=1e-6)
    assert best.speed <= speed + 1e-12  # feasible: never above the true optimum
    # (positions along the margin, where speed is flat to second order, less tightly)
    assert abs(best.K - K) < 1.0 and abs(best.B - B) < 5e-5
    # The projected gradient (KKT residual) vanishes on the free variables.
    assert np.linalg.norm(result.best_plan.projected_gradient) < 1e-2
    assert result.best_plan.multipliers[0] > 0  # the margin is active
    if K_max < 1800.0:
        assert best.K == K_max
        assert "K max" in inerjax.design.active_constraints(problem, best, result.best_plan)
    # The start without a gait was reported and continued from another start.
    rows = [r for r in result.history if r.start == 4]
    assert rows[0].reason == "no gait" and not rows[0].accepted
    assert any(r.accepted for r in rows)
    # Rejected trials never reach the optimiser: every accepted row is finite.
    assert all(np.isfinite(r.speed) for r in result.history if r.accepted)


def test_a_stopped_start_is_not_probed_again():
    """Each iteration probes the running starts' trials only (``probe_rows``): the
    probe sees as many designs as starts run, and the run is, row for row, the run that
    probes every start's trial (a design's result does not depend on its call)."""
    problem = opt.DesignProblem(ranges={"K": (1400.0, 1800.0), "B": (0.0, 0.006)})
    starts = inerjax.design.default_starts(problem, 4, start={"K": 1500.0, "B": 0.0})
    starts = np.concatenate([starts, [[1450.0, 0.006]]])
    sizes = []

    def counted(theta, guess, fresh):
        sizes.append(len(theta))
        return _smooth_probe(theta, guess, fresh)

    def every(theta, guess, fresh):  # the probe of all starts, the stopped ones too
        return _smooth_probe(theta, guess, fresh)

    settings = opt.OptimiserSettings(steps=80, xtol=1e-3)  # the starts stop one by one
    result = opt.optimise(problem, starts, settings, probe=counted)
    running = [sum(r.iteration == k for r in result.history) for k in range(len(sizes))]
    assert sizes == running and min(sizes) < len(starts)
    with pytest.MonkeyPatch.context() as mp:
        from inerjax.design import _gradient_projection as gp

        mp.setattr(gp, "probe_rows", lambda probe, t, g, f, rows: every(t, g, f))
        reference = opt.optimise(problem, starts, settings, probe=every)
    assert len(result.history) == len(reference.history)
    for a, b in zip(result.history, reference.history):
        assert repr(a) == repr(b)  # every number to the bit (repr: NaN equals NaN)


def test_the_branch_map_does_not_depend_on_its_batch_size():
    # The map solves its queue in order, batch_size nodes a call: every batch size
    # solves the same nodes from the same guesses, once each (no node queued again
    # while its own solve is in the batch), and gives the same map. The box has a
    # region without "gait" (floquet_max >= 1) for the queue to go around.
    problem = opt.DesignProblem(ranges={"K": (1550.0, 1650.0), "B": (0.0, 0.006)})
    at = np.array([1600.0, 0.001])
    z = _smooth_probe(at[None], None, None).z[0]
    maps, solved = {}, {}
    for size in (1, 5, 8):
        seen = []

        def probe(theta, guess, fresh, seen=seen):
            seen.extend(zip(map(tuple, theta), map(tuple, guess)))
            return _smooth_probe(theta, guess, fresh)

        maps[size] = opt.branch_map(problem, probe, at, z, 7, 7, batch_size=size)
        solved[size] = seen
    one = maps[1]
    assert 0 < np.sum(one.feasible) < 49 and "no gait" in set(one.reason.ravel())
    designs = [theta for theta, _ in solved[1]]
    assert len(designs) == len(set(designs))  # here every node is solved once
    for size in (5, 8):
        assert solved[size] == solved[1], size
        for field in ("status", "reason", "speed", "floquet_max", "z", "feasible"):
            np.testing.assert_array_equal(getattr(maps[size], field), getattr(one, field))


def _two_gait_probe(calls):
    """The smooth probe with a second gait, z[2] = 1 (the followed one has z[2] = 0),
    which a fresh solve (as find_gait's, from the paper's initial state) finds where
    K > 1620 and a warm solve finds where its guess is on it. ``calls`` collects the
    ``fresh`` flags of every call."""

    def probe(theta, guess, fresh):
        calls.append(np.array(fresh, bool))
        pr = _smooth_probe(theta, guess, fresh)
        on_other = np.where(fresh, theta[:, 0] > 1620.0, np.round(guess[:, 2]) == 1)
        z = pr.z.copy()
        z[:, 2] = np.where(on_other, 1.0, 0.0)
        return pr._replace(z=z)

    return probe


def test_reachable_trials_are_solved_fresh_and_keep_the_followed_gait():
    # Along the margin the speed peaks at K = 1630.8 (test above), past K = 1620 where
    # the fresh solve finds the other gait: warm trials follow the first gait to the
    # peak; reachable ones are all solved fresh, those past 1620 are branch jumps (a
    # boundary the optimiser does not know: it halves its steps toward it and stalls),
    # and no accepted design is past it.
    problem = opt.DesignProblem(ranges={"K": (1400.0, 1800.0), "B": (0.0, 0.006)})
    start = [[1600.0, 0.001]]
    runs = {}
    for reachable in (False, True):
        calls = []
        settings = opt.OptimiserSettings(steps=80, reachable=reachable)
        runs[reachable] = opt.optimise(problem, start, settings, probe=_two_gait_probe(calls))
        assert all(c.all() for c in calls) == reachable
    speed = _smooth_optimum(1800.0)[2]
    assert runs[False].best.speed == pytest.approx(speed, abs=1e-6) and runs[False].best.K > 1620
    reach = runs[True]
    jumps = [r for r in reach.history if r.reason.startswith(Result.BRANCH_JUMP.message)]
    assert jumps and all(r.K > 1620.0 for r in jumps)
    assert all(r.K <= 1620.0 and r.z[2] == 0.0 for r in reach.history if r.accepted)
    assert reach.best.K > 1619.9 and reach.per_start[0].status == Result.STALLED
    assert reach.best.speed <= _smooth_optimum(1620.0)[2] + 1e-12 < runs[False].best.speed


def test_a_start_at_an_edge_stops_there_instead_of_halving_into_it_again():
    # Past K = 1630 every trial is unstable (a wall the optimiser has no gradient of),
    # and the speed rises toward it: each accepted step is followed by a full step into
    # the wall, halved back. With edge_tol the start stops once a trial accepted after
    # rejected ones moved less than it (the rejected one, at twice the step, is past the
    # wall); without it, it stalls after max_halvings rejections, many evaluations later.
    def wall_probe(theta, guess, fresh):
        pr = _smooth_probe(theta, guess, fresh)
        values = pr.values.copy()
        values[theta[:, 0] > 1630.0, 1] = 1.05
        return pr._replace(values=values)

    problem = opt.DesignProblem(ranges={"K": (1400.0, 1800.0), "B": (0.0, 0.006)})
    runs = {}
    for tol in (1e-3, 0.0):
        settings = opt.OptimiserSettings(steps=80, edge_tol=tol)
        runs[tol] = opt.optimise(problem, [[1600.0, 0.0]], settings, probe=wall_probe)
    edge, stall = runs[1e-3], runs[0.0]
    assert (
        edge.per_start[0].status == Result.AT_EDGE and stall.per_start[0].status == Result.STALLED
    )
    assert edge.per_start[0].evaluations < stall.per_start[0].evaluations
    accepted = [r for r in edge.history if r.accepted]
    assert all(r.K <= 1630.0 for r in accepted)
    assert 0.0 <= 1630.0 - accepted[-1].K < 1e-3 * 400.0  # within edge_tol of the wall
    rejected = [r for r in edge.history if not r.accepted]
    assert rejected and all(r.reason == Result.UNSTABLE.message for r in rejected)


def test_a_best_that_is_not_reached_is_not_the_headline(capsys):
    # Warm trials follow the first gait past K = 1620, where a fresh solve finds the
    # other one: the optimiser's best is not verified, and the headline is the fastest
    # iterate that is (K <= 1620); the faster one is reported on its own line.
    from inerjax.cli.optimise import _print_optimise

    problem = opt.DesignProblem(ranges={"K": (1400.0, 1800.0), "B": (0.0, 0.006)})
    two_gaits = _two_gait_probe([])
    probe = lambda *args: _with_gait_extras(two_gaits(*args))
    settings = opt.OptimiserSettings(steps=80)
    run = opt.run_optimisation(
        problem, [[1600.0, 0.001]], settings, grid_points=0, map_points=0, probe=probe
    )
    best, verified = run.result.best, run.summary["reevaluation"]["verified_best"]
    assert best.K > 1620 and not run.summary["reevaluation"]["same_gait"]
    assert verified["found"] and not verified["same_as_best"] and verified["K"] <= 1620.0
    # the fastest feasible accepted iterate at K <= 1620, whose fresh solve is its gait
    reached = [r for r in run.result.history if r.feasible and r.K <= 1620.0]
    assert verified["speed"] == max(r.speed for r in reached) < best.speed
    _print_optimise(run.summary, [], None)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("optimise: best verified design K = ")
    assert f"speed {verified['speed']:.5f} m/s" in lines[0]
    assert lines[1].startswith("optimise: faster, not verified: K = ")
    assert f"speed {best.speed:.5f} m/s" in lines[1]
    assert any("same gait: False" in line for line in lines)
    # In the gait table the faster design's row is not labelled the optimum.
    gait_row = {"K": best.K, "B": best.B, "speed": best.speed, "step_length": 0.5}
    gait_row.update(step_time=0.4, floquet_max=best.floquet_max, status="converged")
    _print_optimise({**run.summary, "paper_design": gait_row, "optimum_gait": gait_row}, [], None)
    rows = capsys.readouterr().out.splitlines()
    assert any(r.startswith("  not verified ") for r in rows)
    assert not any(r.startswith("  optimum ") for r in rows)


def _state_arrays(state):
    """Copies of every array of an OptimiserState (to check that step changes none)."""
    parts = [state.status, state.counts, *state.iterates[:-1], *state.trials, *state.donors]
    return [np.array(a, copy=True) for a in parts]


def test_stepping_by_hand_is_the_driver():
    # init/step are pure: the state in, a new state out; the driver only loops them.
    problem = opt.DesignProblem(ranges={"K": (1400.0, 1620.0), "B": (0.0, 0.006)})
    starts = np.concatenate(
        [
            inerjax.design.default_starts(problem, 4, start={"K": 1500.0, "B": 0.0}),
            [[1450.0, 0.006]],
        ]
    )
    settings = opt.OptimiserSettings(steps=80)
    called = []
    driven = opt.optimise(
        problem,
        starts,
        settings,
        probe=_smooth_probe,
        callback=lambda k, rows, best: called.append((k, rows, best)),
    )
    state = inerjax.design.init(problem, starts, settings, _smooth_probe)
    assert state.iteration == 0 and state.history == () and state.best is None
    assert list(state.status) == [Result.RUNNING] * 5 and np.all(state.trials.fresh)
    stepped = []
    while not inerjax.design.finished(state):
        before = _state_arrays(state)
        new = inerjax.design.step(state)
        # nothing of the old state changed, and the same state steps to the same state
        for a, b in zip(before, _state_arrays(state)):
            assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype != object)
        assert repr(inerjax.design.step(state).rows) == repr(new.rows)
        assert new.iteration == state.iteration + 1
        assert new.history == state.history + new.rows
        assert new.log[1] is state.log  # the rows appended, nothing before them copied
        state = new
        stepped.append((state.iteration - 1, list(state.rows), state.best))
    by_hand = inerjax.design.final_result(state)
    # repr: every float to the last digit (and NaN equal to NaN)
    assert repr(stepped) == repr(called)
    assert repr(by_hand.history) == repr(driven.history)
    assert repr(by_hand.per_start) == repr(driven.per_start)
    assert by_hand.best == driven.best and by_hand.best_start == driven.best_start
    for a, b in zip(by_hand.best_plan, driven.best_plan):
        assert np.array_equal(a, b)
    assert 0 < len(stepped) <= settings.steps + 1


def _smooth_probe_with_gaits(theta, guess, fresh):
    """The smooth probe with the gait fields that the report reads."""
    return _with_gait_extras(_smooth_probe(theta, guess, fresh))


def _with_gait_extras(pr):
    n = len(pr.status)
    extra = {
        "step_length": np.full(n, 0.5),
        "step_time": np.full(n, 0.4),
        "residual": np.zeros(n),
        "newton_iterations": np.full(n, 3),
    }
    return pr._replace(extra=extra)


def test_run_optimisation_is_its_parts_and_writes_the_run_folder(tmp_path):
    problem = opt.DesignProblem(ranges={"K": (1400.0, 1620.0), "B": (0.0, 0.006)})
    starts = inerjax.design.default_starts(
        problem, 3, start={"K": 1600.0, "B": 0.001}
    )  # a "gait" at the first
    settings = opt.OptimiserSettings(steps=40)
    probe = _smooth_probe_with_gaits
    seen = []
    run = opt.run_optimisation(
        problem,
        starts,
        settings,
        grid_points=3,
        map_points=4,
        out=tmp_path / "run",
        config={"note": "a test"},
        progress=seen.append,
        probe=probe,
        figures=optimisation_figures,
    )
    assert run.error is None and run.written == list(opt.RUN_FILES)
    assert run.summary["found"] and run.branch is not None
    # The same as its parts, called one by one.
    result = opt.optimise(problem, starts, settings, probe=probe)
    best = result.best
    assert repr(run.result.history) == repr(result.history)
    reevaluation = opt.reevaluate(problem, probe, best.theta, best.z)
    verified = opt.verified_best(problem, probe, result, reevaluation, 3)
    assert verified["same_as_best"] and verified["speed"] == best.speed
    reevaluation["verified_best"] = verified
    grid = opt.grid_search(problem, probe, 3, 3)
    branch = opt.branch_map(
        problem, probe, [best.K, best.B], best.z, 4, 4, batch_size=3, settings=settings
    )
    summary = opt.summarise(result, grid=grid, reevaluation=reevaluation, branch=branch)
    folder = tmp_path / "run"
    written = json.loads((folder / "result.json").read_text())
    assert set(written.pop("timing_s")) == {
        "optimise",
        "reevaluation",
        "grid",
        "branch_map",
        "total",
    }
    # the probe is not the engine's: no call is kept in the folder
    assert written.pop("calls") == {"from_run_folder": 0, "computed": 0}
    assert list(written)[0] == "schema_version" and written.pop("schema_version") == 1
    assert written == json.loads(json.dumps(summary))
    assert written == json.loads(
        json.dumps({k: v for k, v in run.summary.items() if k not in ("timing_s", "calls")})
    )
    # history.csv: every evaluated design, every digit.
    with (folder / "history.csv").open() as f:
        rows = list(csv.DictReader(f))
    # Every digit; a speed not available (no gait) is an empty cell.
    assert [r["speed"] for r in rows] == [csv_cell(r.speed) for r in result.history]
    assert "" in [r["speed"] for r in rows] and "nan" not in [r["speed"] for r in rows]
    assert [r["z3"] for r in rows] == [csv_cell(r.z[3]) for r in result.history]
    for name, n in (("grid.csv", 9), ("branch_map.csv", 16)):
        with (folder / name).open() as f:
            assert len(list(csv.DictReader(f))) == n, name
    config = json.loads((folder / "config.json").read_text())
    assert config["note"] == "a test" and config["command"] == "optimise"
    assert config["starts"] == starts.tolist() and config["optimiser"] == settings._asdict()
    assert config["constraint_scales"] == {"stability": 0.01, "compression": 0.01}
    for name in opt.FIGURES:
        assert_figure(folder / name)
    # One progress report per iteration, then one before each map.
    iterations = 1 + max(r.iteration for r in result.history)
    assert [i["stage"] for i in seen] == ["optimise"] * iterations + ["grid", "branch_map"]
    assert seen[0]["message"].startswith("starts: best feasible ")
    assert seen[1]["message"].startswith("iteration 1/40: ") and seen[1]["iteration"] == 1
    assert seen[-1]["message"] == "mapping the optimum's branch on 4x4 ..."
    # No folder: nothing written; a bad map size: refused before anything is computed.
    quiet = opt.run_optimisation(
        problem, starts, settings, grid_points=0, map_points=0, probe=probe
    )
    assert quiet.written == [] and quiet.error is None and quiet.grid is None
    assert repr(quiet.result.history) == repr(result.history)
    with pytest.raises(ValueError, match="map_points"):
        opt.run_optimisation(problem, starts, map_points=1, probe=lambda *a: pytest.fail("ran"))
    # Without figures (the library's default: the command line draws), the same files
    # but the figures, and no matplotlib in a process that has not drawn.
    plain = opt.run_optimisation(
        problem, starts, settings, grid_points=3, map_points=4, out=tmp_path / "plain", probe=probe
    )
    assert plain.written == [f for f in opt.RUN_FILES if f not in opt.FIGURES]
    for name in ("history.csv", "grid.csv", "branch_map.csv"):
        assert (tmp_path / "plain" / name).read_bytes() == (folder / name).read_bytes()


def test_problem_validation_and_starts():
    with pytest.raises(ValueError, match="range of K"):
        opt.DesignProblem(ranges={"K": (1800.0, 1400.0)})
    with pytest.raises(ValueError, match="margin"):
        opt.DesignProblem(margin=1.5)
    problem = opt.DesignProblem()
    with pytest.raises(ValueError, match="outside"):
        inerjax.design.default_starts(problem, 4, start={"K": 1300.0, "B": 0.0})
    starts = inerjax.design.default_starts(problem, 6, start={"K": 1500.0, "B": 0.0})
    assert starts.shape == (6, 2) and np.all(problem.contains(starts))
    assert tuple(starts[0]) == (1500.0, 0.0) and len(np.unique(starts, axis=0)) == 6


# -- the running model ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_problem():
    return opt.DesignProblem(**SMALL)


@pytest.fixture(scope="module")
def probe(small_problem):
    return opt.model_probe(small_problem, BATCH)


@pytest.fixture(scope="module")
def small_result(small_problem, probe):
    starts = inerjax.design.default_starts(small_problem, BATCH, start=SMALL_START)
    return opt.optimise(small_problem, starts, opt.OptimiserSettings(steps=30), probe=probe)


def _margin_root(problem, probe, K, B, z=None, iterations=8):
    """B with floquet_max(K, B) = margin by Newton's method on B alone (warm starts)."""
    guess = np.zeros((1, 6)) if z is None else np.asarray(z)[None]
    fresh = np.array([z is None])
    for _ in range(iterations):
        pr = probe(np.array([[K, B]]), guess, fresh)
        assert pr.status[0] == Result.CONVERGED
        step = (pr.values[0, 1] - problem.margin) / pr.jac[0, 1, 1]
        B, guess, fresh = B - step, pr.z + pr.dz[:, :, 1] * -step, np.array([False])
        if abs(step) < 1e-13:
            break
    return B


def test_real_model_optimum_is_on_the_bound_and_the_margin(small_problem, probe, small_result):
    best, plan = small_result.best, small_result.best_plan
    assert best is not None and best.feasible
    # K on its upper bound, B where floquet_max = margin (an independent root-find).
    assert best.K == small_problem.ranges["K"][1]
    B_star = _margin_root(small_problem, probe, best.K, 0.5 * sum(SMALL["ranges"]["B"]))
    assert best.B == pytest.approx(B_star, abs=1e-8)
    assert 0 <= small_problem.margin - best.floquet_max < 1e-4
    assert inerjax.design.active_constraints(small_problem, best, plan) == ["stability", "K max"]
    # KKT: positive multipliers for the margin and the bound, and the projected gradient
    # (zero on the free variable B, the bound's multiplier absorbing K) vanishes.
    assert plan.multipliers[0] > 0 and plan.multipliers[3] > 0
    assert np.linalg.norm(plan.projected_gradient) < 1e-8
    lam = best.dspeed_dB / best.dfloquet_dB  # stationarity in B alone
    assert lam > 0 and best.dspeed_dK - lam * best.dfloquet_dK > 0  # K pushes on its bound
    converged = [s for s in small_result.per_start if s.status == Result.CONVERGED]
    assert len(converged) >= 2


def test_real_model_optimum_holds_when_solved_afresh(small_problem, probe, small_result):
    best = small_result.best
    re = opt.reevaluate(small_problem, probe, best.theta, best.z)
    assert re["fresh"]["status"] == "converged" and re["fresh"]["feasible"]
    assert re["same_gait"]
    assert re["fresh"]["speed"] == pytest.approx(best.speed, rel=1e-9)
    assert re["fresh"]["floquet_max"] <= small_problem.margin
    assert re["fresh"]["max_compression"] <= small_problem.max_compression


def test_real_model_optimum_beats_a_coarse_grid(small_problem, probe, small_result):
    grid = opt.grid_search(small_problem, probe, 4, 4)
    bf = grid.best_feasible()
    assert bf is not None
    assert small_result.best.speed >= bf[2]
    # The grid's feasible points really are feasible, and the others say why not.
    assert np.all(grid.floquet_max[grid.feasible] <= small_problem.margin)
    # Each infeasible point is explained: no gait (its status says why), or a gait that
    # breaks the margin or the compression limit.
    for i, j in zip(*np.nonzero(~grid.feasible)):
        if grid.status[i, j] == Result.CONVERGED:
            assert (
                grid.floquet_max[i, j] > small_problem.margin
                or grid.max_compression[i, j] > small_problem.max_compression
            )
        else:
            assert grid.reason[i, j] != "converged" and grid.reason[i, j].split(":")[0] in {
                "no gait",
                "step failure",
                "not converged",
                "invalid parameter",
            }


def test_history_follows_the_branch(small_result):
    for s in small_result.per_start:
        acc = [r for r in small_result.history if r.start == s.start and r.accepted]
        for a, b in zip(acc, acc[1:]):
            # warm starts: each accepted fixed point close to the previous one's
            assert np.max(np.abs(np.subtract(a.z, b.z))) < 0.5
        assert all(r.newton_iterations <= 10 for r in acc[1:])
    first = [r for r in small_result.history if r.iteration == 0]
    assert len(first) == BATCH


# -- command line --------------------------------------------------------------------------

CLI_ARGS = [
    "optimise",
    "--range", "K", "1500", "1550",
    "--range", "B", "0.001", "0.004",
    "--K", "1500", "--B", "0.001",
    "--iterations", "6", "--grid", "2", "--map", "3",
]  # fmt: skip
#: CLI_ARGS's problem and start, without the run's length.
CLI_PROBLEM = CLI_ARGS[: CLI_ARGS.index("--iterations")]


def test_kept_calls_are_keyed_on_every_argument_and_survive_torn_files(tmp_path):
    calls = []

    @checkpoint.memoised("square")
    def square(x, scale=1.0, names=("K",)):
        calls.append(x)
        return {"y": np.asarray(x) ** 2 * scale, "names": names}

    x = np.array([1.0, 2.0])
    with checkpoint.kept_in(tmp_path) as store:
        first = square(x)
        square(x, scale=2.0)  # another argument: another call
        square(x.astype(np.float32))  # another dtype: another call
        again = square(x.copy())  # the same bits: from the folder
    assert len(calls) == 3 and (store.hits, store.misses) == (1, 3)
    # A run that began with no kept calls is no resume, though it took one of its own.
    assert checkpoint.resumed_text(store) is None
    with checkpoint.kept_in(tmp_path) as resumed:
        square(x)
    assert checkpoint.resumed_text(resumed).startswith("resumed: 1 of 1 computations")
    np.testing.assert_array_equal(again["y"], first["y"])
    assert again["names"] == ("K",)
    square(x)  # no store open: the function itself
    assert len(calls) == 4
    kept = sorted((tmp_path / checkpoint.CALLS_FOLDER).glob("square-*.pkl"))
    assert len(kept) == 3
    # The key holds the computing modules' source: other code, other files.
    path = checkpoint.Store(tmp_path).path("square", (x,), {})
    assert path.exists()
    other = checkpoint.Store(tmp_path)
    other.source = "another source"
    assert other.path("square", (x,), {}) != path
    # A torn file is computed again and rewritten; a temporary file is never read.
    path.write_bytes(b"torn")
    (path.parent / ".square-x.1.tmp.pkl").write_bytes(b"torn")
    with checkpoint.kept_in(tmp_path) as store:
        square(x)
        square(x)
    assert (store.hits, store.misses) == (1, 1) and len(calls) == 5
    # A file that would build anything but NumPy's or inerjax's types is not loaded.
    path.write_bytes(pickle.dumps(contextlib.nullcontext()))
    with checkpoint.kept_in(tmp_path) as store:
        square(x)
    assert store.misses == 1
    # An argument without a canonical encoding: computed, not kept.
    with checkpoint.kept_in(tmp_path) as store:
        square(x, names=print)
    assert (store.hits, store.misses) == (0, 0) and len(calls) == 7


def test_a_background_part_keeps_its_calls_in_the_caller_s_store(tmp_path):
    """A front's robust end runs on a thread of its own (runs.Background): its calls are
    kept in the store the caller opened, and a call made inside another thread's kept
    call is still kept (whether a thread is inside a kept call is its own)."""
    import threading

    calls, inside = [], threading.Event()

    @checkpoint.memoised("slow_square")
    def slow_square(x):
        inside.set()  # the other thread's call starts while this one is inside
        calls.append(x)
        time.sleep(0.2)
        return x * x

    @checkpoint.memoised("square_when_other_is_inside")
    def square_when_other_is_inside(x):
        assert inside.wait(10)
        calls.append(x)
        return x * x

    with checkpoint.kept_in(tmp_path) as store:
        part = checkpoint.Background(lambda stop: slow_square(3.0))
        assert square_when_other_is_inside(4.0) == 16.0
        assert part.result() == 9.0
    assert (store.hits, store.misses) == (0, 2) and sorted(calls) == [3.0, 4.0]
    kept = sorted(p.name.split("-")[0] for p in (tmp_path / checkpoint.CALLS_FOLDER).iterdir())
    assert kept == ["slow_square", "square_when_other_is_inside"]
    # Its exception is raised in the caller, by result().
    failing = checkpoint.Background(lambda stop: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        failing.result()
    # cancel() sets its stop event and returns once it has ended.
    ended = []

    def until_stopped(stop):
        while not stop.wait(0.01):
            pass
        ended.append(True)
        raise checkpoint.Cancelled

    looping = checkpoint.Background(until_stopped)
    looping.cancel()
    assert ended == [True] and not looping._thread.is_alive()


def test_calls_made_ahead_are_the_calls_own_results_wherever_they_ran(tmp_path):
    """A front's step-down checks of designs known early are made ahead (runs.Ahead):
    on a thread of their own at nice 19 (Linux), one at a time in the order added, kept
    in the caller's store; take() returns such a result (its error raised again),
    waiting for the one running, and leaves a call still queued, or never added, to the
    caller (taking it off the queue)."""
    import os
    import threading

    gate, where = threading.Event(), {}
    nice = lambda: os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    @checkpoint.memoised("cube")
    def cube(x):
        if x == 1.0:
            assert gate.wait(10)  # holds the thread: the calls after it stay queued
        if x < 0:
            raise ValueError(f"negative {x}")
        where[x] = (threading.current_thread().name, nice())
        return x**3

    with checkpoint.kept_in(tmp_path) as store:
        ahead = runs.Ahead(cube)
        for x in (1.0, 2.0, -1.0, 3.0):
            ahead.add(x, x)
        ahead.add(2.0, 99.0)  # a key once: not queued again
        assert not ahead.started(3.0) and ahead.take(3.0) == (False, None)  # off the queue
        deadline = time.monotonic() + 10
        while not ahead.started(1.0) and time.monotonic() < deadline:  # its thread takes it
            time.sleep(0.01)
        assert ahead.started(1.0) and not ahead.started(2.0)  # running; queued
        gate.set()
        assert ahead.take(1.0) == (True, 1.0)  # waited for
        assert ahead.take(2.0) == (True, 8.0)
        with pytest.raises(ValueError, match="negative -1.0"):
            ahead.take(-1.0)
        assert ahead.take(5.0) == (False, None)  # never added
        ahead.close()
    assert {x: w[0] for x, w in where.items()} == {1.0: "inerjax-ahead", 2.0: "inerjax-ahead"}
    if sys.platform.startswith("linux"):
        assert where[1.0][1] == where[2.0][1] == 19 != nice()  # the lowest priority
    kept = sorted(p.name.split("-")[0] for p in (tmp_path / checkpoint.CALLS_FOLDER).iterdir())
    assert kept == ["cube", "cube"] and store.misses == 2 and not ahead._thread.is_alive()
    # close() drops what is queued; a call added after it is never made ahead.
    ahead = runs.Ahead(cube)
    ahead.close()
    ahead.add(4.0, 4.0)
    assert not ahead.started(4.0) and ahead.take(4.0) == (False, None) and 4.0 not in where


@pytest.fixture(scope="module")
def cli_run(small_result, tmp_path_factory):
    """``inerjax optimise`` (CLI_ARGS) run once, whole: its folder, stdout and stderr.
    small_result first: the compiled program is then already in this process."""
    out = tmp_path_factory.mktemp("optimise") / "run"
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        with contextlib.redirect_stderr(io.StringIO()) as progress:
            assert main([*CLI_ARGS, "--out", str(out), "--json"]) == 0
    return out, printed.getvalue(), progress.getvalue()


def _assert_same_run(folder, whole, resumed_summary):
    """``folder`` holds the files of the uninterrupted run ``whole`` (the CSVs to the
    byte, result.json but for the times and the call counts); the call counts of the
    two (from the folder, computed) are returned."""
    for name in ("history.csv", "grid.csv", "branch_map.csv"):
        assert (folder / name).read_bytes() == (whole / name).read_bytes(), name
    summaries = [json.loads((f / "result.json").read_text()) for f in (whole, folder)]
    assert summaries[1] == resumed_summary
    calls = [s.pop("calls") for s in summaries]
    for s in summaries:
        s.pop("timing_s")
    assert summaries[0] == summaries[1]
    assert calls[0]["from_run_folder"] == 0
    return calls


@pytest.mark.slow  # an end-to-end optimise run with its grid, map and figures
def test_cli_writes_the_run_folder(cli_run):
    cli_run, out, err = cli_run
    summary = json.loads(out)
    progress = [line for line in err.splitlines() if line.startswith("optimise: ")]
    assert any("iteration 1/6" in line for line in progress)
    for name in ("config.json", "result.json", "history.csv", "grid.csv", "branch_map.csv"):
        assert (cli_run / name).stat().st_size > 0, name
    assert_columns_described(cli_run, ["history.csv", "grid.csv", "branch_map.csv"])
    for name in ("paths.png", "progress.png"):
        assert_figure(cli_run / name)
    assert json.loads((cli_run / "result.json").read_text()) == summary
    # The reported best is the fastest feasible accepted row of the history.
    assert summary["found"]
    with (cli_run / "history.csv").open() as f:
        feasible = [r for r in csv.DictReader(f) if r["feasible"] == "true"]
    assert feasible and summary["best"]["speed"] == max(float(r["speed"]) for r in feasible)
    assert summary["best"]["floquet_max"] <= 0.99
    assert set(summary["constraints"]) >= {"stability", "compression", "active"}
    assert summary["reevaluation"]["fresh"]["status"] == "converged"
    assert summary["grid"]["shape"] == [2, 2]
    with (cli_run / "history.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {
        "start",
        "iteration",
        "K",
        "B",
        "speed",
        "floquet_max",
        "g_stability",
        "g_compression",
        "z0",
        "z5",
    } <= set(rows[0])
    config = json.loads((cli_run / "config.json").read_text())
    assert config["command"] == "optimise" and config["range"] == [
        ["K", "1500", "1550"],
        ["B", "0.001", "0.004"],
    ]
    # Every engine call was computed and kept in the folder (state/calls), none reused.
    assert summary["calls"]["from_run_folder"] == 0 and summary["calls"]["computed"] > 0
    kept = list((cli_run / checkpoint.CALLS_FOLDER).glob("solve-*.pkl"))
    assert len(kept) == summary["calls"]["computed"]


@pytest.mark.slow  # reruns of the CLI run, interrupted and resumed
def test_an_interrupted_run_resumes_to_the_same_files(cli_run, tmp_path, monkeypatch, capsys):
    whole = cli_run[0]
    out = tmp_path / "interrupted"
    from inerjax.cli import optimise as cli_optimise

    shown = cli_optimise._progress

    def interrupt_at_iteration_2(info):
        shown(info)
        if info.get("iteration") == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(cli_optimise, "_progress", interrupt_at_iteration_2)
    assert main([*CLI_ARGS, "--out", str(out), "--json"]) == 130
    err = capsys.readouterr().err
    assert err.endswith(
        f"inerjax: interrupted; what finished is kept in {out}: "
        + "rerun the same command to resume\n"
    )
    assert not (out / "result.json").exists()
    monkeypatch.undo()
    # The same command resumes: the starts and iterations 1 and 2 come from the folder.
    assert main([*CLI_ARGS, "--out", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    full, resumed = _assert_same_run(out, whole, json.loads(captured.out))
    assert resumed["from_run_folder"] == 3
    assert resumed["from_run_folder"] + resumed["computed"] == full["computed"]
    total = full["computed"]
    assert f"optimise: resumed: 3 of {total} computations taken from" in captured.err
    # A finished run rerun computes nothing and writes the same files.
    assert main([*CLI_ARGS, "--out", str(out), "--json"]) == 0
    again = _assert_same_run(out, whole, json.loads(capsys.readouterr().out))[1]
    assert again == {"from_run_folder": total, "computed": 0}


@pytest.mark.slow  # a CLI process killed by SIGKILL, then the rerun
def test_a_run_killed_by_sigkill_resumes_to_the_same_files(cli_run, tmp_path, capsys):
    whole = cli_run[0]
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "inerjax", *CLI_ARGS, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stderr:
            if line.startswith("optimise: iteration 2/"):
                proc.send_signal(signal.SIGKILL)
                break
        proc.wait(timeout=600)
    finally:
        proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "result.json").exists()
    assert main([*CLI_ARGS, "--out", str(out), "--json"]) == 0
    full, resumed = _assert_same_run(out, whole, json.loads(capsys.readouterr().out))
    # at least the starts and iterations 1 and 2 were kept before the kill
    assert resumed["from_run_folder"] >= 3
    assert resumed["from_run_folder"] + resumed["computed"] == full["computed"]


@pytest.mark.slow  # an optimise run through the command line
def test_cli_with_other_starts_reuses_the_one_program(small_result, capsys):
    # small_result built the engine's programs in this process; another --starts must
    # not build them again (one program for every batch of starts).
    before = engine.builds()
    args = ["--starts", "2", "--iterations", "1", "--grid", "0", "--map", "0"]
    assert main([*CLI_PROBLEM, *args, "--no-write", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["found"]
    assert engine.builds() == before


@pytest.mark.parametrize(
    "args, message",
    [
        (["--range", "K", "1600", "1500"], "--range K must be finite with min <= max"),
        (["--margin", "1.2"], "--margin must be in (0, 1]"),
        (["--K", "1300"], "the start (--K): K = 1300 N/m is outside"),
        (["--vars", "K", "KP9"], "--vars: variable 'KP9' is not a float Params leaf"),
        (["--vars", "KP1", "--range", "KP1", "2", "1"], "--range KP1 must be finite"),
        (["--vars", "m2"], "give --range m2 LO HI"),
        (["--grid", "1"], "--grid"),
        (["--range", "B", "0", "0.001", "--range", "B", "0", "0.002"], "--range B is given twice"),
    ],
)
def test_cli_refuses_bad_arguments(args, message, capsys):
    assert main(["optimise", "--no-write", *args]) == 2
    assert message in capsys.readouterr().err
