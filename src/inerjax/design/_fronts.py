"""Two speed-robustness fronts compared (:func:`pareto_front`'s records, or its
``pareto.csv`` read back with :func:`read_front`).

A front is read only at its designs, never between them: every number these functions
return belongs to a design that was solved and checked.

- :func:`fastest_within`: the fastest front design whose GSN of a step down is at most
  a given value ("how much faster at equal robustness");
- :func:`most_robust_at`: the front design with the least GSN among those at least as
  fast as a given speed ("how much more robust at equal speed");
- :func:`compare`: both readings of a second front at every design of a first.

Each takes ``verified_only``: read only the designs :func:`is_verified` accepts (a
front's designs in the sense of :attr:`inerjax.design.ParetoFront.front`).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

Record = dict[str, Any]


def _value(text: str) -> Any:
    """One CSV cell as records_table wrote it: "" is None, true/false bools (True/False
    in the files written before 2026-12-20), numbers."""
    if text == "":
        return None
    if text in ("true", "false", "True", "False"):
        return text in ("true", "True")
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_front(path: str | Path) -> list[Record]:
    """The records of a ``pareto.csv`` (one a level), with their types back.

    Args:
        path: the file.

    Returns:
        One record a row: ``""`` as None, ``true``/``false`` as bools, numbers as int or
        float (SI units, as :func:`pareto_front` wrote them), other text as it is.
    """
    with open(path, newline="") as f:
        return [{k: _value(v) for k, v in row.items()} for row in csv.DictReader(f)]


def designs(records: Sequence[Record], verified_only: bool = False) -> list[Record]:
    """The levels that found a design.

    Args:
        records: a front's records (:func:`read_front`, or :func:`pareto_front`'s).
        verified_only: keep only the verified ones (:func:`is_verified`).

    Returns:
        The records kept, in their order.
    """
    return [r for r in records if (is_verified(r) if verified_only else r["found"])]


def is_verified(record: Record) -> bool:
    """A verified design: found, re-solved from the paper's initial state to the same
    gait (``same_gait``) and surviving the step-down test's first step
    (``passes_step_down``).

    Args:
        record: one record of a front.

    Returns:
        Whether it is verified.
    """
    return bool(record["found"] and record["same_gait"] and record["passes_step_down"])


def in_front(record: Record, robustness: str = "gsn") -> bool:
    """A front design: verified, and for ``robustness="step-down"`` not dominated in
    (speed, step-down tolerance) by another verified design (``non_dominated``).

    Args:
        record: one record of a front.
        robustness: the front's measure, ``"gsn"`` or ``"step-down"``.

    Returns:
        Whether it is a front design.
    """
    return is_verified(record) and (robustness != "step-down" or bool(record["non_dominated"]))


def fastest_within(
    records: Sequence[Record], gsn: float, verified_only: bool = False
) -> Record | None:
    """The fastest design with ``gsn_step_down <= gsn``.

    Args:
        records: a front's records.
        gsn: the largest GSN of a step down [m/m].
        verified_only: read only the verified designs (:func:`is_verified`).

    Returns:
        The design's record (speed in m/s), or None if there is none.
    """
    ok = [r for r in designs(records, verified_only) if r["gsn_step_down"] <= gsn]
    return max(ok, key=lambda r: r["speed"], default=None)


def most_robust_at(
    records: Sequence[Record], speed: float, verified_only: bool = False
) -> Record | None:
    """The design with the least ``gsn_step_down`` among those with ``speed >=
    speed`` (None if the front is slower throughout)."""
    ok = [r for r in designs(records, verified_only) if r["speed"] >= speed]
    return min(ok, key=lambda r: r["gsn_step_down"], default=None)


def compare(
    base: Sequence[Record], other: Sequence[Record], verified_only: bool = False
) -> list[Record]:
    """At each design of ``base``'s front: ``other``'s fastest design at most as
    sensitive (its speed and the gain in %) and ``other``'s most robust design at
    least as fast (its GSN, the ratio to base's, and both step-down tolerances).

    Args:
        base: the first front's records.
        other: the second front's records.
        verified_only: only verified designs (:func:`is_verified`) of both fronts.

    Returns:
        One record a design of ``base``: its ``level``, ``speed`` [m/s],
        ``gsn_step_down`` [m/m] and ``step_down_tolerance`` [m], and ``other``'s
        readings there (None where ``other`` has no such design).
    """
    out = []
    for r in designs(base, verified_only):
        fast = fastest_within(other, r["gsn_step_down"], verified_only)
        robust = most_robust_at(other, r["speed"], verified_only)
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


class Seed(NamedTuple):
    """A design given to the front as a start (another front's design, say): its
    variables (d,) [SI], its fixed point and its GSN of a step down there."""

    theta: np.ndarray
    z: np.ndarray
    gsn: float


def seeded_levels(levels, seeds: Sequence[Seed]) -> np.ndarray:
    """``levels`` (decreasing) with the GSN of every seed inside their span added (a
    value within 1e-9 relative of a level is that level): the front then has a level
    at each seed's own GSN, so at equal GSN it is at least as fast as the seed front."""
    levels = np.asarray(levels, float)
    extra = [
        s.gsn
        for s in seeds
        if levels[-1] <= s.gsn <= levels[0]
        and not np.any(np.isclose(s.gsn, levels, rtol=1e-9, atol=0.0))
    ]
    return np.array(sorted({*levels.tolist(), *extra}, reverse=True))


def seed_starts(levels, seeds: Sequence[Seed]) -> list[tuple[int, Seed]]:
    """Each level's seed: ``(i, seed)`` for every level ``i`` that some seed is feasible
    for by its recorded GSN (``gsn <= levels[i]``), the fastest such seed by the order
    given (``seeds`` fastest first, as a front's designs are); levels without one are
    left out."""
    out = []
    for i, limit in enumerate(levels):
        within = [s for s in seeds if s.gsn <= limit]
        if within:
            out.append((i, within[0]))
    return out


def mark_non_dominated(records: list[dict[str, Any]]) -> None:
    """``non_dominated``: a verified design that no other verified design is at least as
    fast and as tolerant of a step down as, and strictly better in one (equal designs
    are both kept); a design that is not verified is not a candidate (False), so it
    cannot push a verified one off the front."""
    for r in records:
        r["non_dominated"] = False
    found = [r for r in records if is_verified(r) and r["step_down_tolerance"] is not None]
    for r in found:
        s, t = r["speed"], r["step_down_tolerance"]
        r["non_dominated"] = not any(
            o["speed"] >= s
            and o["step_down_tolerance"] >= t
            and (o["speed"] > s or o["step_down_tolerance"] > t)
            for o in found
        )


def front_seeds(records: Sequence[Record], variables: Sequence[str], base: dict[str, float]):
    """A front's verified designs as :class:`Seed` s of a problem over ``variables``,
    fastest first: each record's values of the variables it has, ``base`` (every Params
    field of the problem's base design, e.g. the paper's gains) for the others.

    Args:
        records: the front's records (:func:`read_front`).
        variables: the problem's variables.
        base: every Params field of the problem's base design, by name [SI].

    Returns:
        A list of :class:`Seed` (theta [SI], z, GSN [m/m]), fastest first.

    Raises:
        ValueError: for a front with no verified design, no design variable columns,
            or that varies a field the problem does not.
    """
    found = sorted(designs(records, verified_only=True), key=lambda r: -r["speed"])
    if not found:
        raise ValueError("the seed front has no verified design")
    own = [k for k in found[0] if k in base]
    if not own:
        raise ValueError("the seed front has no design variable columns: not a pareto.csv")
    extra = [k for k in own if k not in variables]
    if extra:
        raise ValueError(f"the seed front varies {extra[0]}, not a variable {tuple(variables)}")
    return [
        Seed(
            theta=np.array([float(r[n]) if n in r else float(base[n]) for n in variables]),
            z=np.array([float(r[f"z{i}"]) for i in range(6)]),
            gsn=float(r["gsn_step_down"]),
        )
        for r in found
    ]
