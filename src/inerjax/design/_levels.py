"""The levels of a front (:mod:`inerjax.design._pareto`'s steps 3, 4 and 6): their GSN
limits, the one batched optimiser run that solves them all, each level's design and
its checked record, and the verified span's refinement."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from inerjax import runs as runs_pkg
from inerjax.results import Result

from ._fronts import Seed, is_verified, seed_starts
from ._gradient_projection import final_result, finished, init, step
from ._problem import DesignProblem
from ._records import check_ahead, check_rows, design_record
from ._result import Iterate, OptimisationResult


def gsn_levels(g_fast: float, g_low: float, points: int) -> np.ndarray:
    """``points`` limits from ``g_fast`` down to ``g_low`` (evenly spaced)."""
    if points < 1:
        raise ValueError(f"points must be >= 1, got {points}")
    return np.linspace(g_fast, g_low, points) if points > 1 else np.array([g_fast])


def run_levels(
    problem, levels, ends: list[Iterate], settings, say, seeds: Sequence[Seed] = (), ahead=None
) -> OptimisationResult:
    """The problems ``gsn_step_down <= levels[i]`` as the starts of one run, warm from
    the fixed points of ``ends``: ``len(levels)`` starts at each (the fast optimum, then
    the robust end when there is one), then one start a level at its seed
    (:func:`seed_starts`). A seed feasible for its level is a feasible accepted
    iterate of the run (its first evaluation), so the level's design is at least as
    fast (:func:`level_design`): a front seeded with another front never falls below
    it where its seeds verify. A level whose starts have all stopped gives its design so
    far to ``ahead`` (:func:`checks_ahead`) for its step-down check."""
    n = len(levels)
    seeded = seed_starts(levels, seeds)
    limits = tuple(float(v) for v in levels) * len(ends)
    limits += tuple(float(levels[i]) for i, _ in seeded)
    constrained = dataclasses.replace(problem, max_gsn=limits)
    starts = np.concatenate(
        [np.tile(np.asarray(e.theta), (n, 1)) for e in ends]
        + [np.reshape([s.theta for _, s in seeded], (-1, len(problem.variables)))]
    )
    guesses = np.concatenate(
        [np.tile(e.z, (n, 1)) for e in ends] + [np.reshape([s.z for _, s in seeded], (-1, 6))]
    )
    state, t0 = init(constrained, starts, settings, guesses=guesses), time.perf_counter()
    ahead_levels: set[int] = set()
    while not finished(state):
        state = step(state)
        if ahead is not None:
            check_stopped_levels(problem, levels, limits, state, ahead, ahead_levels)
        k, running = state.iteration - 1, int(np.sum(state.status == Result.RUNNING))
        # The most left: every start runs on (the starts, then the iterations).
        left = runs_pkg.time_left(time.perf_counter() - t0, k + 1, settings.steps + 1)
        say(f"constrained run: iteration {k}, {running} running, at most about {left} more")
    return final_result(state)


def check_stopped_levels(problem, levels, limits, state, ahead, done: set[int]) -> None:
    """Each level not in ``done`` whose starts (those with its limit) have all stopped:
    its design so far, given to ``ahead`` (it stays the level's design unless a start
    still running finds a faster one feasible for it) and added to ``done``."""
    running = np.asarray(state.status) == Result.RUNNING
    for i, limit in enumerate(levels):
        if i in done:
            continue
        mine = [j for j, v in enumerate(limits) if v == float(limit)]
        if not running[mine].any():
            done.add(i)
            check_ahead(ahead, level_design(problem, state.history, float(limit)))


def level_design(problem: DesignProblem, history: list[Iterate], limit: float):
    """The fastest accepted row feasible for the limit ``gsn_step_down <= limit``."""
    best = None
    for r in history:
        g = problem.constraints((r.speed, r.floquet_max, r.max_compression, r.gsn_step_down), limit)
        ok = r.accepted and bool(np.all(g <= 0.0))
        if ok and (best is None or r.speed > best.speed):
            best = r
    return best


def level_records(problem, levels, run: OptimisationResult, ends, checks, refined, say, ahead):
    """Each level's design in ``run`` (:func:`level_design`), checked
    (:func:`design_record`, ``checks = (max_size, min_step)``; a check made
    ``ahead`` taken from there): the records and the rows they came from. ``ends``
    names the run's ends in the order of its starts."""
    records, checked = [], {}
    rows = [level_design(problem, run.history, limit) for limit in levels]
    check_rows(problem, rows, checks[0], checked, say, ahead)  # every level's design, one batch
    for limit, row in zip(levels, rows):
        end = None if row is None else ends[row.start // len(levels)]
        records.append(design_record(problem, limit, row, end, refined, *checks, checked))
        say(f"max_gsn {limit:.4f}: " + level_text(records[-1]))
    return records, rows


def refinement_levels(levels: np.ndarray, records: list[dict[str, Any]], points: int):
    """The limits of the verified span's run (module docstring, step 6): ``points``
    limits from ``levels[0]`` (``g_fast``) down to the least limit whose design is
    verified, less the ``levels`` already solved; empty where ``points`` designs are
    verified or none below ``g_fast`` is."""
    verified = [r["max_gsn"] for r in records if is_verified(r)]
    if len(verified) >= points or not verified or min(verified) >= levels[0]:
        return np.array([])
    span = gsn_levels(float(levels[0]), min(verified), points)
    return np.array([v for v in span if not np.any(np.isclose(v, levels, rtol=1e-9, atol=0.0))])


def refine(problem, fast: Iterate, records, rows, points: int, settings, checks, say, ahead):
    """Step 6 of the module docstring: the records of both runs by decreasing limit, and
    the verified span's run (None where :func:`refinement_levels` is empty)."""
    levels = np.array([r["max_gsn"] for r in records])
    refined = refinement_levels(levels, records, points)
    if not refined.size:
        return records, None
    k = min((i for i, r in enumerate(records) if is_verified(r)), key=lambda i: levels[i])
    say(f"{sum(map(is_verified, records))} of {points} designs verified: refining the span")
    say(f"  {levels[0]:.4f} .. {levels[k]:.4f} with {refined.size} more levels")
    run = run_levels(problem, refined, [fast, rows[k]], settings, say)
    more, _ = level_records(problem, refined, run, ("fast", "verified"), checks, True, say, ahead)
    return sorted(records + more, key=lambda r: -r["max_gsn"]), run


def level_text(r: dict[str, Any]) -> str:
    """One level's design on one line."""
    if not r["found"]:
        return "no feasible design"
    tol = r["step_down_tolerance"]
    tol_text = "n/a" if tol is None else f"{tol:.3f} m"
    return (
        f"speed {r['speed']:.5f} m/s, GSN {r['gsn_step_down']:.4f}, step-down tolerance "
        f"{tol_text}, re-solve {r['resolve_status']} (same gait: {r['same_gait']})"
    )
