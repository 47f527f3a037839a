"""Two fronts compared at their designs (``inerjax.fronts``), and ``pareto.csv`` read
back with its types."""

import pytest

from inerjax import fronts, rundir


def _front(*designs):
    """Records as pareto_front makes them: (speed, gsn, tolerance) a found level, None
    a level without a design."""
    out = []
    for level, d in enumerate(designs):
        found = d is not None
        speed, gsn, tol = d if found else (None, None, None)
        out.append(
            {
                "level": level,
                "max_gsn": 20.0 - level,
                "found": found,
                "source_end": "fast" if found else None,
                "speed": speed,
                "gsn_step_down": gsn,
                "step_down_tolerance": tol,
                "same_gait": found,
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


def test_read_front_gives_the_records_back(tmp_path):
    folder = rundir.RunFolder(tmp_path / "run", ["pareto.csv"])
    folder.save(lambda run: run.csv("pareto.csv", *rundir.records_table(OTHER)))
    back = fronts.read_front(tmp_path / "run" / "pareto.csv")
    assert back == OTHER
