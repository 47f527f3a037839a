"""Constrained design optimisation of the leg (its spring ``K`` and inerter ``B`` by default).

Maximise the speed of the periodic gait over the problem's variables (``(K, B)`` by
default; any float ``Params`` leaves) subject to

- ``K`` and ``B`` within their ranges (a box),
- the gait exists and is stable with a margin, ``floquet_max <= margin``,
- the leg's maximum compression within its limit, ``max_compression <= limit``.

The names a user needs are :mod:`inerjax.design`'s; the parts are its modules: the
problem (``_problem``: :class:`DesignProblem`, the starts, the probe through the gait
engine, the verdict on a trial), the constraint geometry at an iterate (``_active_set``:
:func:`plan_step`), the optimiser, optax style (``_gradient_projection``: :func:`init`,
:func:`step`, the driver :func:`optimise`), the references a result is compared with
(``_maps``: :func:`grid_search`, :func:`branch_map`) and the result and its report
(``_result``: :class:`OptimisationResult`, :func:`history_records`, :func:`summarise`).

This module adds :func:`reevaluate` (the fresh re-solve of the optimum),
:func:`design_gaits` (the optimum's gait and the paper design's, for the figures and the
comparison) and :func:`run_optimisation`, the whole run of ``inerjax optimise``
(optimisation, re-evaluation, grid, branch map, gaits and the run folder).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from inerjax import columns, gait, runs
from inerjax.results import Result
from inerjax.robot import PARAM_FIELDS, UNITS

from ._gaits import (
    GAIT_FIGURES,
    DesignGait,
    design_gaits,
    gaits_summary,
)
from ._gradient_projection import (
    optimise,
)
from ._maps import GridResult, branch_map, grid_records, grid_search, map_axes
from ._problem import (
    CONSTRAINT_SCALES,
    CONSTRAINTS,
    DEFAULT_SETTINGS,
    VARIABLES,
    DesignProblem,
    OptimiserSettings,
    ProbeFn,
    feasible,
    model_probe,
)
from ._result import (
    SAME_GAIT_TOL,
    Iterate,
    OptimisationResult,
    history_records,
    summarise,
)

#: The figures of a run folder, and every file a run may write (with any probe).
FIGURES = ("paths.png", "progress.png")
RUN_FILES = (
    "config.json",
    "result.json",
    "history.csv",
    "grid.csv",
    "branch_map.csv",
    *FIGURES,
    runs.COLUMNS_FILE,
)


# -- re-evaluation ----------------------------------------------------------------------


def reevaluate(problem: DesignProblem, probe: ProbeFn, theta, z) -> dict[str, Any]:
    """The design ``theta`` solved afresh as ``find_gait(p)`` solves it (from the
    paper's initial state) and, for comparison, warm from the optimiser's fixed point
    ``z``.

    Args:
        problem: the design problem (its constraints).
        probe: the evaluation of a batch (:data:`ProbeFn`).
        theta: the design (d,), the problem's variables [SI].
        z: the optimiser's fixed point (6,) [rad, m, rad/s, m/s].

    Returns:
        ``{"fresh": ..., "warm": ..., "same_gait": bool}``: both gaits with their
        constraint values (status, residual, feasible, and speed [m/s], floquet_max,
        max_compression [m], step_length [m], step_time [s] and z, None where not
        converged), and whether they are the same gait (within ``SAME_GAIT_TOL``).
    """
    theta = np.asarray(theta, float).reshape(-1)
    theta = np.stack([theta, theta])
    guess = np.stack([np.zeros(6), np.asarray(z, float)])
    pr = probe(theta, guess, np.array([True, False]))
    out = {}
    for m, name in enumerate(("fresh", "warm")):
        v = pr.values[m]
        ok = pr.status[m] == Result.CONVERGED
        out[name] = {
            "status": pr.reason[m],
            "speed": float(v[0]) if ok else None,
            "floquet_max": float(v[1]) if ok else None,
            "max_compression": float(v[2]) if ok else None,
            "step_length": float(pr.extra["step_length"][m]) if ok else None,
            "step_time": float(pr.extra["step_time"][m]) if ok else None,
            "residual": float(pr.extra["residual"][m]),
            "z": [float(a) for a in pr.z[m]] if ok else None,
            "feasible": bool(feasible(problem, pr.status[m : m + 1], v[None])[0]),
        }
    fresh, warm = out["fresh"], out["warm"]
    same = fresh["z"] is not None and warm["z"] is not None
    out["same_gait"] = bool(
        same and np.max(np.abs(np.subtract(fresh["z"], warm["z"]))) < SAME_GAIT_TOL
    )
    return out


def _row_design(row: Iterate) -> dict[str, Any]:
    out = {"start": row.start, "iteration": row.iteration, **dict(zip(row.variables, row.theta))}
    keys = ("speed", "floquet_max", "max_compression")
    return {**out, **{k: getattr(row, k) for k in keys}}


def verified_best(
    problem: DesignProblem,
    probe: ProbeFn,
    result: OptimisationResult,
    reevaluation: dict[str, Any] | None,
    batch: int,
    max_checks: int = 64,
) -> dict[str, Any] | None:
    """The fastest feasible accepted iterate that is *verified*: solved afresh from the
    paper's initial state (as ``find_gait`` solves it) it is the same gait (within
    SAME_GAIT_TOL) and feasible, so a robot started there runs it. The optimiser's best
    is verified by ``reevaluation``; where it is not, the next fastest distinct feasible
    iterates are re-solved, ``batch`` a call, until one is (at most ``max_checks``
    designs in all). Returns the design with ``same_as_best``, ``checked`` and ``found``
    (None without a best)."""
    best = result.best
    if best is None or reevaluation is None:
        return None
    if reevaluation["same_gait"] and reevaluation["fresh"]["feasible"]:
        return {"found": True, "same_as_best": True, "checked": 1, **_row_design(best)}
    rows, seen = [], {best.theta}
    for r in sorted((r for r in result.history if r.feasible), key=lambda r: -r.speed):
        if r.theta not in seen and len(rows) < max_checks - 1:
            seen.add(r.theta)
            rows.append(r)
    checked = 1
    for i in range(0, len(rows), batch):
        chunk = rows[i : i + batch]
        n = len(chunk)
        pr = probe(np.array([r.theta for r in chunk]), np.zeros((n, 6)), np.ones(n, bool))
        checked += n
        ok = feasible(problem, pr.status, pr.values)
        for m, r in enumerate(chunk):
            same = (
                pr.status[m] == Result.CONVERGED and np.max(np.abs(pr.z[m] - r.z)) < SAME_GAIT_TOL
            )
            if same and ok[m]:
                return {"found": True, "same_as_best": False, "checked": checked, **_row_design(r)}
    return {"found": False, "same_as_best": False, "checked": checked}


# -- the whole run: optimisation, references, run folder --------------------------------

#: A progress callback: called with a dict (``stage``: "optimise", "grid" or
#: "branch_map"; ``message``: one readable line; ``elapsed`` [s] since the run began;
#: for "optimise" also ``iteration``, ``steps``, ``rows`` and ``best``).
ProgressFn = Callable[[dict[str, Any]], None]


class OptimisationRun(NamedTuple):
    """What :func:`run_optimisation` computed and wrote."""

    summary: dict[str, Any]  # result.json
    written: list[str]  # the files written (none without a run folder)
    error: runs.WriteError | None  # why the run folder could not be written, if so
    result: OptimisationResult
    reevaluation: dict[str, Any] | None
    grid: GridResult | None
    branch: GridResult | None
    gaits: dict[str, DesignGait] | None = None  # the optimum's and the paper design's


def optimisation_record(
    problem: DesignProblem, starts, settings: OptimiserSettings
) -> dict[str, Any]:
    """What config.json records of a run: the command, every Params field of the
    problem's base, the starts, and the optimiser's, Newton's and the gait's settings."""
    return {
        "command": "optimise",
        "params": {f: float(getattr(problem.base, f)) for f in PARAM_FIELDS},
        "starts": [[float(a) for a in s] for s in np.atleast_2d(starts)],
        "optimiser": settings._asdict(),
        "newton": problem.newton._asdict(),
        "settings": dataclasses.asdict(problem.settings),
        "constraint_scales": dict(zip(CONSTRAINTS, CONSTRAINT_SCALES)),
    }


def _design_text(best: Iterate) -> str:
    """The design of ``best`` on one line: K in N/m and B in g for the (K, B) problem."""
    if best.variables == VARIABLES:
        return f"K = {best.K:.3f} N/m, B = {best.B * 1e3:.4f} g"
    return ", ".join(f"{n} = {v:.6g} {UNITS[n]}" for n, v in zip(best.variables, best.theta))


def iteration_message(k: int, steps: int, rows: list[Iterate], best: Iterate | None) -> str:
    """The progress line of iteration ``k`` (0: the starts) of ``steps``: the best
    feasible design so far, and how many of the trials were accepted and why not."""
    accepted = sum(r.accepted for r in rows)
    reasons: dict[str, int] = {}
    for r in rows:
        if not r.accepted:
            reasons[r.reason] = reasons.get(r.reason, 0) + 1
    rejected = ", ".join(f"{n} {why}" for why, n in reasons.items()) or "none"
    head = "starts" if k == 0 else f"iteration {k}/{steps}"
    best_text = (
        f"best feasible {best.speed:.5f} m/s at {_design_text(best)} (start {best.start})"
        if best is not None
        else "no feasible design yet"
    )
    return f"{head}: {best_text}; {len(rows)} evaluated, {accepted} accepted, rejected: {rejected}"


def _references(problem, probe, result, settings, grid_points, map_points, report, timing):
    """The re-evaluation of the optimum, the comparison grid and the branch map (each
    None where not asked for or without an optimum), their times into ``timing``."""
    best, batch = result.best, len(result.starts)
    reevaluation = grid = branch = None
    if best is not None:
        t = time.perf_counter()
        reevaluation = reevaluate(problem, probe, best.theta, best.z)
        verified = verified_best(problem, probe, result, reevaluation, batch)
        reevaluation = {**reevaluation, "verified_best": verified}
        timing["reevaluation"] = time.perf_counter() - t
    if map_axes(problem) is None:  # one variable: no map (result.json's maps_skipped)
        grid_points = map_points = 0
    # More than two variables: the maps are over the first two, the others held at the
    # optimum (at the first start without one).
    at = result.starts[0] if best is None else best.theta
    if grid_points:
        t = time.perf_counter()
        report("grid", f"solving the {grid_points}x{grid_points} comparison grid ...")
        grid = grid_search(problem, probe, grid_points, grid_points, at=at)
        timing["grid"] = time.perf_counter() - t
    if map_points and best is not None:
        t = time.perf_counter()
        report("branch_map", f"mapping the optimum's branch on {map_points}x{map_points} ...")
        branch = branch_map(
            problem,
            probe,
            best.theta,
            best.z,
            map_points,
            map_points,
            # a chunk of the engine's batch for every thread (the map does not depend on it)
            batch_size=gait.DEFAULT_BATCH * gait.THREADS,
            settings=settings,
        )
        timing["branch_map"] = time.perf_counter() - t
    return reevaluation, grid, branch


def draws_paths(problem: DesignProblem) -> bool:
    """paths.png is drawn over the (K, B) plane: where K and B are the first two
    variables (the maps' axes); otherwise it is left out (result.json says so).

    Args:
        problem: the design problem.

    Returns:
        Whether paths.png is drawn.
    """
    return tuple(problem.variables[:2]) == ("K", "B")


#: The figures a run draws, as {file name: drawer} for an OptimisationRun (the command
#: line's is :func:`inerjax.plots.run_figures.optimisation_figures`; None: no figures).
FiguresFn = Callable[["OptimisationRun"], dict[str, Callable[[Path], Any]]]


def _stage_files(run: runs.RunFolder, config: dict[str, Any], out: OptimisationRun, drawers):
    result, grid, branch = out.result, out.grid, out.branch
    record = optimisation_record(result.problem, result.starts, result.settings)
    run.json("config.json", runs.run_record(config, **record))
    run.json("result.json", runs.versioned(out.summary))
    run.csv("history.csv", *runs.records_table(history_records(result)))
    if grid is not None:
        run.csv("grid.csv", *runs.records_table(grid_records(grid)))
    if branch is not None:
        run.csv("branch_map.csv", *runs.records_table(grid_records(branch)))
    for name, draw in drawers.items():
        run.write_with(name, draw)


def _save(folder: runs.RunFolder | None, config: dict[str, Any], out: OptimisationRun, figures):
    """Write the run folder (config.json: ``config`` with the run's record and its
    provenance) and the figures ``figures`` gives; the names written and the error."""
    if folder is None:
        return [], None
    drawers = {} if figures is None else figures(out)
    expected = ["config.json", "result.json", "history.csv"]
    expected += ["grid.csv"] if out.grid is not None else []
    expected += ["branch_map.csv"] if out.branch is not None else []
    expected += list(drawers)
    try:
        return folder.save(lambda run: _stage_files(run, config, out, drawers), expected), None
    except runs.WriteError as err:
        return err.written, err


def _check_points(**points: int) -> None:
    for name, n in points.items():
        if n < 0 or n == 1:
            raise ValueError(f"{name} must be 0 (none) or >= 2 per axis, got {n}")


def _as_folder(out, gaits: bool) -> runs.RunFolder | None:
    if out is None or isinstance(out, runs.RunFolder):
        return out
    files = (*RUN_FILES, *GAIT_FIGURES) if gaits else RUN_FILES
    return runs.RunFolder(out, files, kind="optimise", describe=columns.describe)


def _compared_gaits(problem, result, trajectories: bool, timing) -> dict[str, DesignGait]:
    """:func:`design_gaits` for the optimum (if any) and the paper design, timed."""
    t = time.perf_counter()
    best = result.best
    optimum = None if best is None else (dict(zip(best.variables, best.theta)), best.z)
    gaits = design_gaits(problem, optimum, trajectories=trajectories)
    timing["gaits"] = time.perf_counter() - t
    return gaits


def run_optimisation(
    problem: DesignProblem,
    starts,
    settings: OptimiserSettings = DEFAULT_SETTINGS,
    *,
    grid_points: int = 7,
    map_points: int = 13,
    out: runs.RunFolder | str | Path | None = None,
    config: dict[str, Any] | None = None,
    progress: ProgressFn | None = None,
    probe: ProbeFn | None = None,
    gaits: bool | None = None,
    figures: FiguresFn | None = None,
) -> OptimisationRun:
    """The whole run of ``inerjax optimise``: :func:`optimise` from ``starts``, the
    fresh re-evaluation of the optimum, a ``grid_points`` x ``grid_points``
    :func:`grid_search` and a ``map_points`` x ``map_points`` :func:`branch_map` through
    the optimum (0: none), and :func:`summarise`'s summary with the times
    (``timing_s``); with ``gaits``, the optimum's and the paper design's gaits
    (:func:`design_gaits`) as the summary's ``optimum_gait`` and ``paper_design``.

    With ``out`` the run writes config.json (``config``, e.g. the parsed command line,
    with :func:`optimisation_record` and the provenance: :func:`inerjax.runs.run_record`),
    result.json, history.csv, grid.csv, branch_map.csv and the figures ``figures`` draws
    (:data:`FiguresFn`; the command line's: paths.png, progress.png and, with ``gaits``
    and an optimum, GAIT_FIGURES); a failure to write is returned as ``error`` (the
    results are returned all the same).

    Args:
        problem: the design problem.
        starts: the starts (n, 2) [N/m, kg] (n, d: the problem's variables [SI]).
        settings: the optimiser's settings.
        grid_points: the comparison grid's values an axis, 0 (none) or >= 2.
        map_points: the branch map's values an axis, 0 (none) or >= 2.
        out: a :class:`inerjax.runs.RunFolder` built with :data:`RUN_FILES` and, with
            ``gaits``, :data:`GAIT_FIGURES`, or a folder, checked before anything is
            computed; None: nothing is written.
        config: JSON-able, written to config.json with the run's record.
        progress: called after every iteration and before each map (see
            :data:`ProgressFn`).
        probe: the evaluation of a batch; defaults to the running model
            (:func:`model_probe`).
        gaits: whether to solve the gaits (default: when ``probe`` is the running model,
            whose designs they are).
        figures: the figures drawn into ``out`` (:data:`FiguresFn`); None: none.

    Returns:
        The :class:`OptimisationRun`: the summary (result.json, SI units), the files
        written, the write error if any, the result, the re-evaluation, the maps and
        the gaits.

    Raises:
        ValueError: for a bad ``grid_points`` or ``map_points``, or bad ``starts``
            (:func:`init`).
        inerjax.runs.RunFolderError: where ``out`` cannot be used as the run folder.
    """
    _check_points(grid_points=grid_points, map_points=map_points)
    starts = np.atleast_2d(np.asarray(starts, float))
    gaits = probe is None if gaits is None else bool(gaits)
    folder = _as_folder(out, gaits)
    # The maps are of speed and stability: with max_gsn they get the probe without the
    # GSN column (branch_map's nodes hold the 3 OBJECTIVE_OUTPUTS; no sensitivity calls).
    plain = dataclasses.replace(problem, max_gsn=None, min_step_down=None)
    map_probe = model_probe(plain) if probe is None and problem.max_gsn is not None else probe
    probe = model_probe(problem) if probe is None else probe  # the engine's shared program
    map_probe = probe if map_probe is None else map_probe
    t0 = time.perf_counter()

    def report(stage: str, message: str, **info: Any) -> None:
        if progress is not None:
            elapsed = time.perf_counter() - t0
            progress({"stage": stage, "message": message, "elapsed": elapsed, **info})

    def callback(k: int, rows: list[Iterate], best: Iterate | None) -> None:
        if progress is not None:
            text = iteration_message(k, settings.steps, rows, best)
            report(
                "optimise",
                f"{text} [{time.perf_counter() - t0:.1f} s]",
                iteration=k,
                steps=settings.steps,
                rows=rows,
                best=best,
            )

    # Every solve is kept in the run folder as it finishes: a rerun resumes (checkpoint).
    with runs.kept_in(None if folder is None else folder.path) as store:
        result = optimise(problem, starts, settings, probe=probe, callback=callback)
        timing = {"optimise": time.perf_counter() - t0}
        refs = _references(
            plain, map_probe, result, settings, grid_points, map_points, report, timing
        )
        drawn = _compared_gaits(problem, result, folder is not None, timing) if gaits else None
    resumed = runs.resumed_text(store)
    if resumed is not None:
        report("resumed", resumed)
    summary = summarise(result, grid=refs[1], reevaluation=refs[0], branch=refs[2])
    if map_axes(problem) is None and (grid_points or map_points):
        summary["maps_skipped"] = f"a map needs two variables; the problem has {problem.variables}"
    if not draws_paths(problem):
        summary["paths_png"] = "not drawn: it is drawn over (K, B) as the first two variables"
    summary.update(gaits_summary(drawn) if drawn is not None else {})
    timing["total"] = time.perf_counter() - t0
    summary["timing_s"] = timing
    if store is not None:
        summary["calls"] = {"from_run_folder": store.hits, "computed": store.misses}
    run = OptimisationRun(summary, [], None, result, *refs, drawn)
    written, error = _save(folder, config or {}, run, figures)
    return run._replace(written=written, error=error)
