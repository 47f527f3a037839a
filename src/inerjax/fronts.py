"""Two speed-robustness fronts compared (:mod:`inerjax.pareto`'s records, or its
``pareto.csv`` read back with :func:`read_front`).

A front is read only at its designs, never between them: every number these functions
return belongs to a design that was solved and checked.

- :func:`fastest_within`: the fastest front design whose GSN of a step down is at most
  a given value ("how much faster at equal robustness");
- :func:`most_robust_at`: the front design with the least GSN among those at least as
  fast as a given speed ("how much more robust at equal speed");
- :func:`compare`: both readings of a second front at every design of a first.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

Record = dict[str, Any]


def _value(text: str) -> Any:
    """One CSV cell as records_table wrote it: "" is None, True/False bools, numbers."""
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_front(path: str | Path) -> list[Record]:
    """The records of a ``pareto.csv`` (one a level), with their types back."""
    with open(path, newline="") as f:
        return [{k: _value(v) for k, v in row.items()} for row in csv.DictReader(f)]


def designs(records: Sequence[Record]) -> list[Record]:
    """The levels that found a design."""
    return [r for r in records if r["found"]]


def fastest_within(records: Sequence[Record], gsn: float) -> Record | None:
    """The fastest design with ``gsn_step_down <= gsn`` (None if there is none)."""
    ok = [r for r in designs(records) if r["gsn_step_down"] <= gsn]
    return max(ok, key=lambda r: r["speed"], default=None)


def most_robust_at(records: Sequence[Record], speed: float) -> Record | None:
    """The design with the least ``gsn_step_down`` among those with ``speed >=
    speed`` (None if the front is slower throughout)."""
    ok = [r for r in designs(records) if r["speed"] >= speed]
    return min(ok, key=lambda r: r["gsn_step_down"], default=None)


def compare(base: Sequence[Record], other: Sequence[Record]) -> list[Record]:
    """At each design of ``base``'s front: ``other``'s fastest design at most as
    sensitive (its speed and the gain in %) and ``other``'s most robust design at
    least as fast (its GSN, the ratio to base's, and both step-down tolerances)."""
    out = []
    for r in designs(base):
        fast = fastest_within(other, r["gsn_step_down"])
        robust = most_robust_at(other, r["speed"])
        out.append(
            {
                "level": r["level"],
                "speed": r["speed"],
                "gsn_step_down": r["gsn_step_down"],
                "step_down_tolerance": r["step_down_tolerance"],
                "other_speed_at_gsn": None if fast is None else fast["speed"],
                "speed_gain_percent": None
                if fast is None
                else 100.0 * (fast["speed"] / r["speed"] - 1.0),
                "other_gsn_at_speed": None if robust is None else robust["gsn_step_down"],
                "gsn_ratio": None
                if robust is None
                else robust["gsn_step_down"] / r["gsn_step_down"],
                "other_step_down_tolerance_at_speed": None
                if robust is None
                else robust["step_down_tolerance"],
                "other_level_at_speed": None if robust is None else robust["level"],
            }
        )
    return out
