"""The optimiser over any Params leaves: the default problem is the (K, B) problem it was,
validation names the variable at fault, the optimiser and the maps are dimension-generic
(smooth problems of three variables with known optima), and the running model over the
spring, the inerter and the four gains takes feasible steps uphill with implicit
gradients that match central differences of ``find_gait``.

Compilation dominates: the real-model tests share one set of names (``NAMES``), so the
gait engine is compiled once for this module (and ``find_gait``'s (K, B) program, shared
with the other modules, for the differences).
"""

import math

import numpy as np
import pytest

import inerjax.design
from inerjax import gait
from inerjax.design import DEFAULT_RANGES
from inerjax.design import _optimise as opt
from inerjax.design._active_set import PLAN_CONSTRAINTS, plan_constraints
from inerjax.design._maps import grid_records, map_axes
from inerjax.design._result import gradient_columns, history_units
from inerjax.results import Result
from inerjax.robot._params import PAPER_VALUES, UNITS, Params, batch_params

NAMES = ("K", "B", "KP1", "KD1", "KP2", "KD2")
GAINS = NAMES[2:]

#: The (K, B) optimiser's history.csv columns, before any other variable was possible.
KB_COLUMNS = [
    "start", "iteration", "accepted", "reason", "K", "B", "speed", "floquet_max",
    "max_compression", "g_stability", "g_compression", "feasible", "kkt_residual",
    "lam_stability", "lam_compression", "fraction", "branch_error", "floquet_error",
    "step_length", "step_time", "newton_iterations", "dspeed_dK", "dspeed_dB", "dfloquet_dK",
    "dfloquet_dB", "dcompression_dK", "dcompression_dB", "z0", "z1", "z2", "z3", "z4", "z5",
]  # fmt: skip


# -- smooth problems: any number of variables through the same optimiser ----------------


def _smooth_probe(theta, guess, fresh):
    """speed = 100 B - ((K - 1650)/100)^2 [+ 0.2 KP1], "floquet_max" = 0.8 + 40 B +
    ((K - 1600)/200)^2 [+ 0.01 (KP1 - 1)^2], compression 0.1, for theta (K, B[, KP1])."""
    n, d = theta.shape
    K, B = theta[:, 0], theta[:, 1]
    P = theta[:, 2] if d > 2 else np.ones(n)
    speed = 100 * B - ((K - 1650) / 100) ** 2 + (0.2 * P if d > 2 else 0.0)
    floquet = 0.8 + 40 * B + ((K - 1600) / 200) ** 2 + 0.01 * (P - 1) ** 2
    values = np.stack([speed, floquet, np.full(n, 0.1)], 1)
    jac = np.zeros((n, 3, d))
    jac[:, 0, 0], jac[:, 0, 1] = -2 * (K - 1650) / 100**2, 100.0
    jac[:, 1, 0], jac[:, 1, 1] = 2 * (K - 1600) / 200**2, 40.0
    if d > 2:
        jac[:, 0, 2], jac[:, 1, 2] = 0.2, 0.02 * (P - 1)
    z = np.zeros((n, 6))
    z[:, :d] = theta / np.array([1000.0, 0.01, 1.0][:d])
    dz = np.zeros((n, 6, d))
    for j, scale in enumerate([1e-3, 100.0, 1.0][:d]):
        dz[:, j, j] = scale
    status = np.full(n, Result.CONVERGED)
    extra = {"step_length": np.full(n, 0.5), "step_time": np.full(n, 0.4)}
    return inerjax.design.Probe(
        status, [gait.status_name(s) for s in status], values, jac, z, dz, extra
    )


def test_the_default_problem_is_the_explicit_K_B_problem():
    ranges = {"K": (1400.0, 1800.0), "B": (0.0, 0.006)}
    default = opt.DesignProblem()
    explicit = opt.DesignProblem(variables=("K", "B"), ranges=ranges)
    integers = opt.DesignProblem(ranges={"K": (1400, 1800), "B": (0, 0.006)})
    for pb in (default, explicit, integers):
        assert pb.variables == ("K", "B") and pb.ranges == ranges
        assert pb.units == ("N/m", "kg")
    # The same starts: the base design (K = 1500, B = 0) and Halton points in bases 2, 3.
    old_call = inerjax.design.default_starts(default, 6)
    halton = inerjax.design.halton(5, (2, 3))
    expected = np.concatenate([[[1500.0, 0.0]], [1400.0, 0.0] + halton * [400.0, 0.006]])
    np.testing.assert_array_equal(old_call, expected)
    for starts in (
        inerjax.design.default_starts(explicit, 6),
        inerjax.design.default_starts(integers, 6, start=None),
        inerjax.design.default_starts(explicit, 6, start={"K": 1500.0, "B": 0.0}),
        inerjax.design.default_starts(explicit, 6, start=[1500.0, 0.0]),
    ):
        np.testing.assert_array_equal(starts, old_call)
    # The same steps, digit for digit.
    settings = opt.OptimiserSettings(steps=6)
    runs = [opt.optimise(pb, old_call, settings, probe=_smooth_probe) for pb in (default, explicit)]
    assert repr(runs[0].history) == repr(runs[1].history) and len(runs[0].history) > 6
    best = runs[0].best
    assert (best.K, best.B) == best.theta and best.dspeed_dB == 100.0
    assert list(opt.history_records(runs[0])[0]) == KB_COLUMNS
    assert [s.K0 for s in runs[0].per_start] == list(old_call[:, 0])
    summary = opt.summarise(runs[0])
    assert summary["problem"]["K_range"] == [1400.0, 1800.0]
    assert summary["problem"]["units"] == {"K": "N/m", "B": "kg"}
    assert list(summary["kkt"]["multipliers"]) == list(PLAN_CONSTRAINTS)
    assert set(summary["best"]["gradients"]["speed"]) == {"K", "B"}
    assert set(summary["iterations"]["per_start"][0]) >= {"K0", "B0", "best_K", "best_B"}


def _three_variable_optimum():
    # Along the margin with KP1 at its upper bound 1.2 (speed rises with KP1 faster
    # than the margin costs): stationarity in K as in test_optimise's smooth problem.
    K = (1650 + 0.625 * 1600) / 1.625
    B = (0.19 - ((K - 1600) / 200) ** 2 - 0.01 * 0.2**2) / 40
    return K, B, 1.2, 100 * B - ((K - 1650) / 100) ** 2 + 0.2 * 1.2


def test_three_variables_reach_the_known_optimum_on_a_bound_and_the_margin():
    problem = opt.DesignProblem(variables=("K", "B", "KP1"), ranges={"KP1": (0.8, 1.2)})
    assert problem.ranges["K"] == (1400.0, 1800.0)  # the defaults for the others
    starts = inerjax.design.default_starts(problem, 4)
    assert starts.shape == (4, 3) and tuple(starts[0]) == (1500.0, 0.0, 1.0)
    np.testing.assert_array_equal(starts[1:], problem.from_box(inerjax.design.halton(3, (2, 3, 5))))
    result = opt.optimise(problem, starts, opt.OptimiserSettings(steps=80), probe=_smooth_probe)
    K, B, P, speed = _three_variable_optimum()
    best = result.best
    assert best.feasible and best.speed == pytest.approx(speed, abs=1e-6)
    assert best.value("KP1") == 1.2 and abs(best.K - K) < 1.0 and abs(best.B - B) < 5e-5
    plan = result.best_plan
    assert plan.multipliers.shape == (8,) and plan.multipliers[0] > 0  # the margin
    assert plan.multipliers[plan_constraints(problem.variables).index("KP1 max")] > 0
    assert np.linalg.norm(plan.projected_gradient) < 1e-2
    assert inerjax.design.active_constraints(problem, best, plan) == ["stability", "KP1 max"]
    record = opt.history_records(result)[0]
    assert list(record)[4:7] == ["K", "B", "KP1"]
    assert [c for c in record if c.startswith("d")] == gradient_columns(problem.variables)
    assert history_units(problem.variables)["dspeed_dKP1"] == "(m/s)/(N m/rad)"
    summary = opt.summarise(result)
    assert summary["best"]["KP1"] == 1.2 and summary["problem"]["units"]["KP1"] == UNITS["KP1"]
    assert summary["best"]["gradients"]["speed"]["KP1"] == 0.2


def test_maps_are_over_two_variables_with_the_others_held():
    # floquet_max < 1 and nearly linear between neighbours: the whole map is one branch
    ranges = {"K": (1575.0, 1625.0), "B": (0.0, 0.003), "KP1": (0.8, 1.2)}
    problem = opt.DesignProblem(variables=("K", "B", "KP1"), ranges=ranges)
    seen = []

    def probe(theta, guess, fresh):
        seen.append(np.array(theta))
        return _smooth_probe(theta, guess, fresh)

    at = np.array([1600.0, 0.001, 1.1])
    grid = opt.grid_search(problem, probe, 3, 2, at=at)
    assert grid.axes == ("K", "B") and grid.fixed == {"KP1": 1.1} and grid.speed.shape == (3, 2)
    assert np.all(seen[0][:, 2] == 1.1) and list(grid.K) == [1575.0, 1600.0, 1625.0]
    assert list(grid_records(grid)[0])[:3] == ["K", "B", "status"]
    other = opt.grid_search(problem, probe, 2, 2, axes=("KP1", "K"), at=at)
    assert other.fixed == {"B": 0.001} and list(other.first) == [0.8, 1.2]
    seen.clear()
    z = _smooth_probe(at[None], None, None).z[0]
    branch = opt.branch_map(problem, probe, at, z, 3, 3, batch_size=4)
    assert branch.fixed == {"KP1": 1.1} and np.all(branch.feasible | ~np.isfinite(branch.speed))
    assert all(np.all(t[:, 2] == 1.1) for t in seen) and np.sum(np.isfinite(branch.speed)) == 9
    assert map_axes(opt.DesignProblem(variables=("B",))) is None
    with pytest.raises(ValueError, match="a map needs two variables"):
        opt.grid_search(opt.DesignProblem(variables=("B",)), probe, 2, 2)
    with pytest.raises(ValueError, match="map axis KD1 is not a variable"):
        opt.grid_search(problem, probe, 2, 2, axes=("K", "KD1"))


# -- validation: every error names the variable -----------------------------------------


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"variables": ("K", "foo")}, "variable 'foo' is not a float Params leaf"),
        ({"variables": ("K", "settings")}, "variable 'settings' is not a float Params leaf"),
        ({"variables": ("K", "K")}, "variable K is listed twice"),
        ({"variables": ()}, "at least one variable"),
        (
            {"variables": NAMES, "ranges": {"KP1": (2.0, 1.0)}},
            r"range of KP1 must be finite with min <= max, got (2.0, 1.0)",
        ),
        (
            {"variables": NAMES, "ranges": {"KD2": (-1.0, math.inf)}},
            "range of KD2 must be finite with min <= max, got (-1.0, inf)",
        ),
        ({"variables": NAMES, "ranges": {"KD1": (math.nan, 1.0)}}, "range of KD1 must be finite"),
        ({"variables": NAMES, "ranges": {"KP2": (-1.0,)}}, "range of KP2 must be two numbers"),
        ({"ranges": {"K": (0.0, 1800.0)}}, "range of K must lie in the domain of K: K must be > 0"),
        (
            {"ranges": {"B": (-0.001, 0.0)}},
            "range of B must lie in the domain of B: B must be >= 0",
        ),
        ({"ranges": {"K": (1800.0, 1400.0)}}, "range of K must be finite with min <= max"),
        ({"variables": ("K", "B"), "ranges": {"KP1": (0.5, 2.0)}}, "range is given for KP1"),
        ({"variables": ("KP1",), "ranges": {"B": (0.0, 0.001)}}, "range is given for B"),
        ({"variables": ("K", "m2")}, "variable m2 has no default range"),
    ],
)
def test_bad_problems_are_refused_naming_the_variable(kwargs, message):
    with pytest.raises(ValueError) as err:
        opt.DesignProblem(**kwargs)
    assert message in str(err.value)


def test_starts_outside_the_box_are_refused_naming_the_variable():
    problem = opt.DesignProblem(variables=NAMES)
    with pytest.raises(ValueError, match=r"the start: KP1 = 5 N m/rad is outside its range"):
        inerjax.design.default_starts(problem, 4, start={"KP1": 5.0})
    with pytest.raises(ValueError, match="the start gives slope, which is not a variable"):
        inerjax.design.default_starts(problem, 4, start={"slope": 0.0})
    with pytest.raises(ValueError, match="a start has 6 values"):
        inerjax.design.default_starts(problem, 4, start=[1500.0, 0.0])
    with pytest.raises(ValueError, match="the start: K = 1300 N/m is outside"):
        inerjax.design.default_starts(problem, 4, start={"K": 1300.0, "B": 0.0})
    # The base design is the default start: outside a box that excludes it, refused.
    narrow = opt.DesignProblem(variables=("B",), ranges={"B": (0.001, 0.004)})
    with pytest.raises(ValueError, match=r"the start: B = 0 kg is outside its range \[0.001"):
        inerjax.design.default_starts(narrow, 2)
    starts = inerjax.design.default_starts(problem, 3)
    starts[2, 4] = -30.0  # KP2 below its range
    with pytest.raises(ValueError, match="start 2: KP2 = -30 N m/rad is outside"):
        inerjax.design.init(problem, starts, probe=_smooth_probe)
    with pytest.raises(ValueError, match=r"starts must have shape \(n, 6\)"):
        inerjax.design.init(problem, starts[:, :2], probe=_smooth_probe)


def test_default_ranges_keep_the_papers_signs_and_contain_its_design():
    for name, (lo, hi) in DEFAULT_RANGES.items():
        assert lo < PAPER_VALUES[name] <= hi or (name == "B" and lo == PAPER_VALUES[name])
        if name.startswith("K") and name != "K":
            assert np.sign(lo) == np.sign(hi) == np.sign(PAPER_VALUES[name])
    start = inerjax.design.default_starts(opt.DesignProblem(variables=tuple(DEFAULT_RANGES)), 1)[0]
    assert list(start) == [PAPER_VALUES[n] for n in DEFAULT_RANGES]


# -- the running model over the spring, the inerter and the four gains -----------------

#: A small box around the paper's design (Table II's gains, K = 1500 N/m, B = 0 .. 1 g).
SMALL = {
    "K": (1480.0, 1520.0),
    "B": (0.0, 0.001),
    "KP1": (0.9, 1.1),
    "KD1": (0.09, 0.11),
    "KP2": (-11.0, -9.0),
    "KD2": (-0.55, -0.45),
}
STEPS = 4


@pytest.fixture(scope="module")
def small_problem():
    return opt.DesignProblem(variables=NAMES, ranges=SMALL)


@pytest.fixture(scope="module")
def small_result(small_problem):
    starts = inerjax.design.default_starts(small_problem, 4)
    probe = opt.model_probe(small_problem)
    return opt.optimise(small_problem, starts, opt.OptimiserSettings(steps=STEPS), probe=probe)


@pytest.mark.slow  # the six-variable engine (a program of its own, ~40 s to compile)
def test_six_variables_take_feasible_steps_uphill(small_problem, small_result):
    result, margin = small_result, small_problem.margin
    first = [r for r in result.history if r.iteration == 0]
    assert [tuple(r.theta) for r in first] == [tuple(s) for s in result.starts]
    assert first[0].theta == tuple(PAPER_VALUES[n] for n in NAMES)
    assert first[0].accepted and first[0].feasible  # the paper's design
    # From the paper's design: feasible steps uphill to the margin (Rprop's first update
    # is zero, so the start is evaluated twice).
    acc = [r for r in result.history if r.start == 0 and r.accepted]
    speeds = [r.speed for r in acc]
    assert len(acc) == STEPS + 1 and all(r.feasible for r in acc)
    assert all(b >= a for a, b in zip(speeds, speeds[1:])) and speeds[-1] > speeds[0] + 0.1
    assert 0 <= margin - acc[-1].floquet_max < 1e-3
    # Every start (those without a gait continued from one that has) steps in the box,
    # with finite gradients, on or just inside the margin (restored to it where a step
    # overshoots it: floquet_max within 1e-3 of the margin).
    for s in result.per_start:
        acc = [r for r in result.history if r.start == s.start and r.accepted]
        assert len(acc) >= 2 and any(r.feasible for r in acc), s
        assert all(small_problem.contains(r.theta) for r in acc)
        assert all(np.all(np.isfinite(r.gradients)) for r in acc)
        assert all(r.floquet_max < margin + 1e-3 for r in acc)
    assert result.best.feasible and result.best.speed >= speeds[-1]
    record = opt.history_records(result)[0]
    assert list(record)[4:10] == list(NAMES) and "dspeed_dKD2" in record
    summary = opt.summarise(result)
    assert summary["problem"]["variables"] == list(NAMES)
    assert summary["problem"]["units"] == {n: UNITS[n] for n in NAMES}
    assert set(summary["best"]["gradients"]["floquet_max"]) == set(NAMES)
    per_start = summary["iterations"]["per_start"][0]
    assert [per_start[k] for k in ("K0", "B0", "KP1_0", "KD2_0")] == [1500.0, 0.0, 1.0, -0.5]
    assert per_start["best_KP2"] == result.per_start[0].best.value("KP2")


@pytest.mark.slow  # the six-variable engine
def test_six_variable_gradients_match_central_differences_of_find_gait(small_result):
    # The paper's design, the first start: implicit derivatives in every variable
    # against central differences of find_gait, warm from its fixed point.
    row = small_result.history[0]
    assert row.start == 0 and row.iteration == 0 and row.accepted
    # Steps between truncation and round-off (speed is flat in KP1 and KD1: their
    # differences are round-off limited to a few 1e-6 relative).
    steps = {"K": 0.01, "B": 2e-7, "KP1": 4e-4, "KD1": 4e-5, "KP2": 2.5e-4, "KD2": 2.5e-5}
    columns = {n: [] for n in NAMES}
    for name in NAMES:
        for sign in (1.0, -1.0):
            for other in NAMES:
                value = PAPER_VALUES[other] + (sign * steps[name] if other == name else 0.0)
                columns[other].append(value)
    # B = 0 is the lower end of its domain: one-sided there, on B = 0, h, 2h instead.
    i = 2 * NAMES.index("B")
    columns["B"][i : i + 2] = [steps["B"], 2 * steps["B"]]
    p = batch_params(Params(), **{n: np.array(v) for n, v in columns.items()})
    g = gait.find_gait(p, np.tile(np.asarray(row.z), (len(columns["K"]), 1)))
    assert np.all(np.asarray(g.status) == Result.CONVERGED)
    speed = np.asarray(g.speed)
    for k, name in enumerate(NAMES):
        plus, minus, h = speed[2 * k], speed[2 * k + 1], steps[name]
        if name == "B":  # (-3 f(0) + 4 f(h) - f(2h)) / 2h
            fd = (-3 * row.speed + 4 * plus - minus) / (2 * h)
        else:
            fd = (plus - minus) / (2 * h)
        assert row.gradient("speed", name) == pytest.approx(fd, rel=2e-5), name
