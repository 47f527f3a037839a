"""Two fronts compared at their designs (``inerjax.design``), and ``pareto.csv`` read
back with its types."""

from pathlib import Path

import numpy as np
import pytest

from inerjax import runs as rundir
from inerjax.design import _fronts as fronts


def _front(*designs, unverified=()):
    """Records as pareto_front makes them: (speed, gsn, tolerance) a found level, None
    a level without a design; the levels in ``unverified`` re-solve to another gait."""
    out = []
    for level, d in enumerate(designs):
        found = d is not None
        speed, gsn, tol = d if found else (None, None, None)
        same = found and level not in unverified
        out.append(
            {
                "level": level,
                "max_gsn": 20.0 - level,
                "found": found,
                "source_end": "fast" if found else None,
                "speed": speed,
                "gsn_step_down": gsn,
                "step_down_tolerance": tol,
                "same_gait": same,
                "passes_step_down": found and tol >= 0.002,
                "non_dominated": found,
            }
        )
    return out


BASE = _front((1.4, 16.0, 0.06), (1.2, 12.0, 0.1), (1.0, 10.0, 0.1))
OTHER = _front((2.2, 11.0, 0.006), (1.5, 6.0, 0.02), (1.1, 3.0, 0.04), None)


def test_readings_are_front_designs():
    assert fronts.fastest_within(OTHER, 12.0)["speed"] == 2.2
    assert fronts.fastest_within(OTHER, 10.0)["speed"] == 1.5
    assert fronts.fastest_within(OTHER, 2.0) is None
    assert fronts.most_robust_at(OTHER, 1.4)["gsn_step_down"] == 6.0
    assert fronts.most_robust_at(OTHER, 1.0)["gsn_step_down"] == 3.0
    assert fronts.most_robust_at(OTHER, 2.5) is None


def test_compare_reads_the_other_front_at_each_design():
    rows = fronts.compare(BASE, OTHER)
    assert [r["level"] for r in rows] == [0, 1, 2]
    first = rows[0]  # 1.4 m/s at GSN 16
    assert first["other_speed_at_gsn"] == 2.2
    assert first["speed_gain_percent"] == pytest.approx(100 * (2.2 / 1.4 - 1))
    assert first["other_gsn_at_speed"] == 6.0 and first["gsn_ratio"] == pytest.approx(6 / 16)
    assert first["other_step_down_tolerance_at_speed"] == 0.02
    last = rows[2]  # 1.0 m/s at GSN 10: the other front's 1.1 m/s design at GSN 3
    assert last["other_speed_at_gsn"] == 1.5 and last["other_gsn_at_speed"] == 3.0
    # the other way round: nothing of BASE is as fast as 2.2 m/s
    back = fronts.compare(OTHER, BASE)
    assert back[0]["other_gsn_at_speed"] is None and back[0]["gsn_ratio"] is None
    assert back[2]["other_speed_at_gsn"] is None  # BASE has no design with GSN <= 3


def test_verified_only_reads_only_verified_designs():
    other = _front((2.2, 11.0, 0.006), (1.5, 6.0, 0.02), (1.1, 3.0, 0.0), unverified=(1,))
    assert [fronts.is_verified(r) for r in other] == [True, False, False]
    assert fronts.fastest_within(other, 10.0)["speed"] == 1.5
    assert fronts.fastest_within(other, 10.0, verified_only=True) is None
    assert fronts.most_robust_at(other, 1.0, verified_only=True)["speed"] == 2.2
    rows = fronts.compare(BASE, other, verified_only=True)
    assert [r["other_speed_at_gsn"] for r in rows] == [2.2, 2.2, None]
    # A front design is verified; for "step-down" also not dominated.
    r = dict(other[0], non_dominated=False)
    assert fronts.in_front(r) and not fronts.in_front(r, "step-down")
    assert not fronts.in_front(other[1]) and not fronts.in_front(other[1], "step-down")


def test_refinement_spans_the_verified_levels():
    from inerjax.design import _levels as pareto

    levels = pareto.gsn_levels(16.0, 4.0, 5)  # 16, 13, 10, 7, 4

    def records(unverified):
        recs = _front(*[(1.0, g, 0.05) for g in levels], unverified=unverified)
        return [dict(r, max_gsn=g) for r, g in zip(recs, levels)]

    # 3 of 5 verified, the least verified limit 10: five limits over 16..10, less 16, 13
    # and 10, already solved.
    refined = pareto.refinement_levels(levels, records((3, 4)), 5)
    np.testing.assert_allclose(refined, [14.5, 11.5])
    assert pareto.refinement_levels(levels, records((3, 4)), 3).size == 0  # enough verified
    # A verified design below g_fast is needed for a span.
    assert pareto.refinement_levels(levels, records((1, 2, 3, 4)), 5).size == 0
    assert pareto.refinement_levels(levels, records(range(5)), 5).size == 0
    # A gap in the middle: the span still reaches the least verified limit, 7.
    refined = pareto.refinement_levels(levels, records((1, 4)), 5)
    np.testing.assert_allclose(refined, [13.75, 11.5, 9.25])


def test_read_front_gives_the_records_back(tmp_path):
    folder = rundir.RunFolder(tmp_path / "run", ["pareto.csv"])
    folder.save(lambda run: run.csv("pareto.csv", *rundir.records_table(OTHER)))
    back = fronts.read_front(tmp_path / "run" / "pareto.csv")
    assert back == OTHER


@pytest.mark.parametrize("name", ["kb", "coupled"])
def test_stored_front_is_verified_and_agrees_with_its_summary(name):
    """The fronts stored in docs/robust (the README's and the notebook's): the summary
    in config.json counts what pareto.csv holds, the levels decrease, a refined level
    lies inside the verified span, and its front (the verified designs) has at least as
    many designs as the --points it was asked for."""
    import json
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "docs" / "robust" / name
    rows = fronts.read_front(folder / "pareto.csv")
    config = json.loads((folder / "config.json").read_text())
    summary = config["summary"]
    levels = [r["max_gsn"] for r in rows]
    assert levels == summary["levels"] and levels == sorted(levels, reverse=True)
    assert [r["level"] for r in rows] == list(range(len(rows)))
    verified = fronts.designs(rows, verified_only=True)
    assert summary["verified"] == summary["front"] == len(verified) >= config["points"]
    assert summary["refined_levels"] == sum(r["refined"] for r in rows)
    span_low = min(r["max_gsn"] for r in rows if not r["refined"] and fronts.is_verified(r))
    for r in rows:
        assert r["gsn_step_down"] <= r["max_gsn"] + 1e-9
        if r["refined"]:
            assert span_low <= r["max_gsn"] <= levels[0]
    # Run with --reachable (the default): every design is the fresh solve's own gait.
    assert config["reachable"] and all(r["same_gait"] for r in rows if r["found"])
    # Down the front the speed does not rise as the limit tightens.
    speeds = [r["speed"] for r in rows]
    assert all(a >= b - 1e-12 for a, b in zip(speeds, speeds[1:]))


def test_a_front_seeds_each_level_with_its_fastest_design_within_the_limit():
    # The stored K, B front as seeds of the co-design problem: its verified designs,
    # fastest first, K and B from the file and the gains at the paper's values.
    from pathlib import Path

    from inerjax.design._problem import DesignProblem
    from inerjax.robot._params import PARAM_FIELDS

    stored = Path(__file__).resolve().parents[1] / "docs" / "robust" / "kb" / "pareto.csv"
    records = fronts.read_front(stored)
    problem = DesignProblem(variables=("K", "B", "KP1", "KD1", "KP2", "KD2"))
    base = {f: float(getattr(problem.base, f)) for f in PARAM_FIELDS}
    seeds = fronts.front_seeds(records, problem.variables, base)
    verified = sorted(fronts.designs(records, verified_only=True), key=lambda r: -r["speed"])
    assert len(seeds) == len(verified) >= 2
    for seed, r in zip(seeds, verified):
        np.testing.assert_array_equal(seed.theta, [r["K"], r["B"], 1.0, 0.1, -10.0, -0.5])
        np.testing.assert_array_equal(seed.z, [r[f"z{i}"] for i in range(6)])
        assert seed.gsn == r["gsn_step_down"]
    # Each level gets the fastest seed within its limit; a level below every seed none.
    gsn = [s.gsn for s in seeds]
    levels = [max(gsn) + 1.0, gsn[1], min(gsn) - 1.0]
    assigned = fronts.seed_starts(levels, seeds)
    assert [i for i, _ in assigned] == [0, 1]
    assert assigned[0][1] is seeds[0]
    within = [s for s in seeds if s.gsn <= gsn[1]]
    assert assigned[1][1] is within[0]
    # The levels get one at each seed's own GSN inside their span (none twice).
    span = [gsn[1], gsn[-1]]
    merged = fronts.seeded_levels(span, seeds)
    assert list(merged) == sorted(
        {*span, *(g for g in gsn if span[1] <= g <= span[0])}, reverse=True
    )
    assert len(merged) == len(gsn) - 1  # the fastest seed lies above the span
    # A front over a variable the problem does not vary is refused, naming it.
    with pytest.raises(ValueError, match="varies B"):
        fronts.front_seeds(records, ("K",), base)
    with pytest.raises(ValueError, match="no verified design"):
        fronts.front_seeds([dict(r, same_gait=False) for r in records], problem.variables, base)


def test_at_bounds_names_the_box_bounds_a_design_is_on():
    from inerjax.design._active_set import at_bounds
    from inerjax.design._problem import DesignProblem

    problem = DesignProblem()  # K 1400-1800 N/m, B 0-6 g
    assert at_bounds(problem, [1611.06, 0.006]) == "B:upper"
    assert at_bounds(problem, [1400.0, 0.0]) == "K:lower B:lower"
    assert at_bounds(problem, [1500.0, 0.003]) == "none"


def test_the_co_design_front_dominates_the_k_b_front():
    """docs/robust/coupled (the README's ``inerjax pareto --vars K B KP1 KD1 KP2 KD2
    --points 6 --seed-front docs/robust/kb/pareto.csv``): at every verified K, B front
    design's GSN it has a verified design at most as sensitive and no slower (1e-4 m/s),
    one level at each of their GSN values inside its span, and at least 10 distinct
    verified designs (issue 28's targets)."""
    import json
    from pathlib import Path

    robust = Path(__file__).resolve().parents[1] / "docs" / "robust"
    kb = fronts.designs(fronts.read_front(robust / "kb" / "pareto.csv"), verified_only=True)
    co = fronts.read_front(robust / "coupled" / "pareto.csv")
    config = json.loads((robust / "coupled" / "config.json").read_text())
    assert config["seed_front"].endswith("docs/robust/kb/pareto.csv")
    assert config["summary"]["seeded_levels"] >= 1
    levels = [r["max_gsn"] for r in co]
    verified = fronts.designs(co, verified_only=True)
    for d in kb:
        if levels[-1] <= d["gsn_step_down"] <= levels[0]:
            assert any(np.isclose(d["gsn_step_down"], v, rtol=1e-9) for v in levels)
        within = [r for r in verified if r["gsn_step_down"] <= d["gsn_step_down"] + 1e-9]
        assert max(r["speed"] for r in within) >= d["speed"] - 1e-4
    variables = config["summary"]["variables"]
    distinct = {tuple(r[n] for n in variables) for r in verified}
    assert len(distinct) == config["summary"]["distinct_front_designs"] >= 10


def test_the_fronts_figure_draws_each_front_as_its_staircase(tmp_path):
    from conftest import assert_figure
    from inerjax.plots import pareto as pareto_plots

    robust = Path(__file__).resolve().parents[1] / "docs" / "robust"
    stored = {name: fronts.read_front(robust / name / "pareto.csv") for name in ("kb", "coupled")}
    for records in stored.values():
        xs, ys = pareto_plots._staircase(records)
        # Each step is a verified design that is faster than every one at most as
        # sensitive before it: the fastest verified design at most that sensitive.
        assert xs == sorted(xs) and all(b > a for a, b in zip(ys, ys[1:]))
        for g, v in zip(xs, ys):
            assert fronts.fastest_within(records, g, verified_only=True)["speed"] == v
    # Each front rises at every distinct design: the co-design front's levels that share
    # a design are one step (12 levels, 10 designs).
    assert len(pareto_plots._staircase(stored["kb"])[0]) == 10
    assert len(pareto_plots._staircase(stored["coupled"])[0]) == 10
    # pareto.png names the bounds the front designs are on, with their counts.
    assert pareto_plots.bound_counts(stored["kb"]) == "B:upper (10)"
    co_bounds = pareto_plots.bound_counts(stored["coupled"])
    assert co_bounds == "B:upper (10), KP1:lower (3), B:lower (1)"
    path = pareto_plots.plot_fronts(stored, tmp_path / "fronts.png")
    assert_figure(path)


def test_a_design_that_is_several_levels_design_is_checked_once(monkeypatch):
    """The levels above the fastest design's own GSN share it: its re-solve and rollouts
    run once (``check_rows`` before the records, one batch of the distinct designs), and
    every level's record holds them; ``design_record`` then checks nothing again."""
    from inerjax.design import _records
    from inerjax.design._problem import DesignProblem
    from inerjax.design._result import Iterate

    calls = []

    def check(problem, thetas, zs, max_size, say=None, ahead=None):
        calls.append([tuple(t) for t in thetas])
        return [{"same_gait": True, "step_down_tolerance": 0.05} for _ in thetas]

    monkeypatch.setattr(_records, "check_designs", check)
    row = Iterate._make([0] * len(Iterate._fields))._replace(
        variables=("K", "B"), theta=(1611.0, 0.006), z=(0.1,) * 6, speed=1.4, floquet_max=0.98
    )
    other = row._replace(theta=(1620.0, 0.006))
    problem, checked = DesignProblem(), {}
    levels = ((16.0, row), (15.0, row), (14.0, other), (13.0, None))
    _records.check_rows(problem, [r for _, r in levels], 0.1, checked)
    records = [
        _records.design_record(problem, limit, r, "fast", False, 0.1, 0.002, checked)
        for limit, r in levels
    ]
    assert calls == [[(1611.0, 0.006), (1620.0, 0.006)]]
    assert not records[3]["found"] and records[3]["same_gait"] is None
    records = records[:3]
    assert all(r["passes_step_down"] and r["same_gait"] for r in records)
