"""The front of top speed against robustness: epsilon-constraint problems in one batch.

:func:`pareto_front` traces the trade-off between the gait's speed and its gait
sensitivity norm of a step down (``gsn_step_down`` [m/m], smaller is more robust;
:mod:`inerjax.gait`):

1. **The fast end.** The problem without a robustness limit (``max_gsn=None``) is
   optimised from ``starts`` designs (:func:`inerjax.design.default_starts`: the base
   design, clipped into the box, and Halton points) and, given ``seeds``, from the
   ``FAST_END_SEEDS`` fastest of them as well; its optimum's GSN is ``g_fast``.
2. **The robust end.** The same problem with the objective turned round: minimise
   ``gsn_step_down`` under the same box, stability and compression limits, from the
   same starts (:func:`gsn_objective`: the optimiser maximises ``-gsn``). Its best
   design's GSN is ``g_low``, the other end of the payoff table; ``lower`` overrides
   it. If it is not below ``g_fast``, ``g_low = 0.6 g_fast`` (a level below the most
   robust design of the box leaves its problem without a feasible design: reported,
   not hidden). The two ends do not depend on each other: the robust end runs on a
   thread of its own while the fast end and then the paper design's checks run (each
   run's calls keep one core busy; its result is the same to the bit). Before both,
   the engine and the norm's program are built (:func:`inerjax.gait.prepare`: the
   norm's is traced while XLA compiles the engine's).
3. **The levels and one batched run.** ``points`` limits ``eps_i`` evenly spaced from
   ``g_fast`` down to ``g_low``. The ``points`` problems ``max gsn_step_down <=
   eps_i`` are solved as ``2 points`` starts of ONE optimiser run
   (``DesignProblem(max_gsn=...)``, one limit a start), warm from their fixed points:
   starts ``0 .. points-1`` at the fast optimum (the first is on its constraint, the
   others are pulled into theirs by the restoration step) and starts ``points ..
   2 points - 1`` at the robust end (feasible for every level: they climb in speed
   under their limits). The front is approached from both of its ends. ``seeds``
   (another front's designs, e.g. the K, B front's with the paper's gains for a
   co-design front: ``inerjax pareto --seed-front``) add one start a level, the
   fastest seed within its limit, so the level's design is never slower than it.
4. **The front designs.** Level ``i``'s design is the fastest accepted iterate of the
   whole run (any start) that is feasible for level ``i``'s problem (floquet_max and
   compression within their limits, ``gsn_step_down <= eps_i``): by construction the
   speed does not increase as the limit tightens. ``source_start`` says which start
   found it (``source_end``: "fast" or "robust"; "verified" in step 6's run).
5. **The checks.** Each level's design (once where levels share it) is re-solved
   from the paper's initial state (the fresh solve of :func:`inerjax.gait.find_gait`,
   all levels in one batched call of the problem's own engine program: ``same_gait``
   where ``|z_fresh - z*| < 1e-6``) and its step-down tolerance measured
   at ``z*`` by nonlinear rollouts (:func:`inerjax.gait.tolerance`, 2 mm grid up to
   ``max_size``, rolled out until the first size not survived: ``until_failure``). A design is
   **verified** (:func:`inerjax.design.is_verified`) where the re-solve finds the same
   gait and the gait survives the first step (``min_step_down``): a design whose gait
   exists but is not the one a robot started in the paper's initial state runs (or
   that the re-solve does not find at all) is kept in the records with its status, and
   is not a front design (:attr:`ParetoFront.front`). The step-down checks of designs
   known before the checks are due (each end's design once its run ends, a level's
   design so far once all of its starts have stopped) are made ahead
   (:class:`inerjax.runs.Ahead`: on one core, at the lowest priority, in the time the
   runs leave a core idle); a check finds its result there, the same rollouts to the bit.
6. **The verified span, refined once.** Where fewer than ``points`` designs are
   verified, ``points`` limits evenly spaced from ``g_fast`` down to the least GSN
   limit whose design is verified (the span a robot started in the paper's initial
   state reaches) are solved too, less those already solved, as one more batched run
   from the fast optimum and from that verified design (``refined`` in the records,
   ``source_end`` "verified"). The records of both runs are one list, by decreasing
   limit. If the refined designs are not all verified either, that is reported
   (``verified`` in the summary), not hidden.

**Reachable designs.** Every run takes ``settings``; the default,
:data:`PARETO_SETTINGS` (``inerjax pareto``'s ``--reachable``, on by default), solves
each trial design as step 5's re-solve does, from the paper's initial state, and keeps
it only where that gait is the one the optimiser follows (a fresh solve that lands on
another gait is a branch jump, rejected): every iterate, so every level's design, is a
gait a robot started in the paper's state runs into. Without it
(``OptimiserSettings(reachable=False)``, ``--no-reachable``) trials are warm-started
from the iterate's gait, which can follow a branch to designs whose gait the paper's
initial state never reaches (the co-design front of 2026-12-16: none verified).

``robustness="step-down"`` solves the same GSN-constrained problems (the GSN is the
smooth surrogate the optimiser can differentiate; the tolerance is a rollout test with
no gradient) and then reports the designs not dominated in (speed, step-down
tolerance): ``non_dominated`` in the records, and :attr:`ParetoFront.front`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from inerjax import gait
from inerjax import runs as runs_pkg
from inerjax.results import Result

from ._fronts import Seed, in_front, is_verified, mark_non_dominated, seeded_levels
from ._gradient_projection import optimise
from ._levels import gsn_levels, level_records, refine, run_levels
from ._problem import (
    DesignProblem,
    OptimiserSettings,
    ProbeFn,
    default_starts,
    gsn_columns,
    model_probe,
)
from ._records import (
    check_ahead,
    checks_ahead,
    paper_reference,
    references,
)
from ._result import Iterate, OptimisationResult, start_status

#: The robustness measures a front is drawn against.
ROBUSTNESS_MEASURES = ("gsn", "step-down")

#: ``g_low`` when no design cheaper to find is more robust than the fast optimum.
FALLBACK_FRACTION = 0.6

#: The front's optimiser settings: every trial solved from the paper's initial state.
PARETO_SETTINGS = OptimiserSettings(reachable=True)


#: A progress callback: one readable line.
ProgressFn = Callable[[str], None]


class ParetoFront(NamedTuple):
    """What :func:`pareto_front` computed."""

    problem: DesignProblem  # the problem without a robustness limit
    robustness: str  # "gsn" or "step-down"
    levels: np.ndarray  # max_gsn of each problem [m/m], decreasing (both runs)
    lower_bound: dict[str, Any]  # g_low and where it came from
    fast: Iterate  # the unconstrained optimum
    fast_gsn: float
    unconstrained: OptimisationResult
    constrained: OptimisationResult  # the batched run, one start a level
    records: list[dict[str, Any]]  # one a level (pareto.csv), by decreasing limit
    references: dict[str, dict[str, Any]]  # "paper_design", "fast_optimum"
    timing: dict[str, float]
    robust: OptimisationResult | None = None  # the robust end's run (min GSN)
    refinement: OptimisationResult | None = None  # the verified span's run, if any

    @property
    def front(self) -> list[dict[str, Any]]:
        """The front's records: the verified designs, for "step-down" the
        non-dominated among them (:func:`inerjax.design.in_front`)."""
        return [r for r in self.records if in_front(r, self.robustness)]


def check_measure(robustness_measure: str) -> str:
    if robustness_measure not in ROBUSTNESS_MEASURES:
        raise ValueError(
            f"robustness must be one of {ROBUSTNESS_MEASURES}, got {robustness_measure!r}"
        )
    return robustness_measure


def check_front_arguments(points, starts, max_size, lower) -> None:
    """The front's arguments, checked before its runs (each error names the argument)."""
    for name, value in (("points", points), ("starts", starts)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if not (isinstance(max_size, (int, float)) and math.isfinite(max_size) and max_size > 0):
        raise ValueError(f"max_size must be a finite step-down size > 0 [m], got {max_size!r}")
    if lower is not None and not (math.isfinite(lower) and lower > 0):
        raise ValueError(f"lower must be a finite GSN limit > 0, got {lower!r}")


def row_gsn(problem: DesignProblem, rows: list[Iterate]) -> np.ndarray:
    """The GSN of a step down of history rows (the probe's compiled program)."""
    theta = np.array([r.theta for r in rows])
    status = np.full(len(rows), Result.CONVERGED)
    return gsn_columns(problem, theta, status, np.array([r.z for r in rows]))[0]


def gsn_objective(problem: DesignProblem) -> ProbeFn:
    """The running model's probe with its objective column, the speed,
    replaced by ``-gsn_step_down`` and its implicit gradient (:func:`gsn_columns`): the
    optimiser, which maximises that column, then minimises the GSN under the problem's
    own constraints. The true speed is kept in ``extra["speed"]``; the rows of such a
    run hold ``-gsn`` as their ``speed``."""
    base = model_probe(problem)

    def probe_gsn(theta, guess, fresh):
        out = base(theta, guess, fresh)
        gsn, dgsn = gsn_columns(problem, theta, out.status, out.z, out.values[:, 1])
        values = np.array(out.values, float)
        jac = np.array(out.jac, float)
        extra = {**out.extra, "speed": values[:, 0].copy()}
        values[:, 0], jac[:, 0, :] = -gsn, -dgsn
        return out._replace(values=values, jac=jac, extra=extra)

    return probe_gsn


def run_robust_end(problem, starts: int, settings, say, stop=None) -> OptimisationResult:
    """The robust end: minimise the GSN of a step down under the problem's constraints
    from the starts of the unconstrained run (rows' ``speed`` is ``-gsn``); ``stop`` (a
    ``threading.Event``), once set, ends it at its next probe (``runs.Cancelled``)."""
    say(f"robust end: minimise the GSN from {starts} starts, {settings.steps} steps")
    probe = gsn_objective(problem)

    def probe_or_stop(theta, guess, fresh):
        if stop is not None and stop.is_set():
            raise runs_pkg.Cancelled("the robust end was stopped")
        return probe(theta, guess, fresh)

    return optimise(problem, front_starts(problem, starts), settings, probe_or_stop)


def run_ends(problem, starts, settings, say, seeds, lower, max_size, timing: dict, ahead):
    """Steps 1 and 2 of the module docstring, and the paper design's reference: the
    fast end's run, the paper design's checks and the robust end's run (None with a
    ``lower`` given), each's seconds in ``timing``. They are independent: the robust
    end runs on a thread of its own beside the other two (on a 2-core machine each
    run's calls keep one core busy, not two); Ctrl-C or an error here stops it after
    its current iteration's call. Each end's design is given to ``ahead``
    (:func:`checks_ahead`) as soon as it is found: its step-down check is then made in
    the time the runs after it leave a core idle."""
    # The engine, and the norm's program beside it (every part of a front needs both):
    # the norm's is traced while XLA compiles the engine, not after the robust end's
    # first call of the engine (about 25 s sooner on 2 cores; the same programs).
    _, timing["build"] = timed(gait.prepare, problem.variables, problem.settings)
    robust_end = None
    if lower is None:
        robust_end = runs_pkg.Background(
            lambda stop: timed(run_robust_end, problem, starts, settings, say, stop)
        )
    try:
        fast_result, timing["unconstrained"] = timed(
            run_unconstrained, problem, starts, settings, say, seeds
        )
        check_ahead(ahead, fast_result.best)
        paper, timing["paper_check"] = timed(paper_reference, problem, max_size)
        robust, timing["robust_end"] = (None, 0.0) if robust_end is None else robust_end.result()
        check_ahead(ahead, None if robust is None else robust.best)
    except BaseException:
        if robust_end is not None:
            robust_end.cancel()
        raise
    return fast_result, paper, robust


def timed(fn: Callable[..., Any], *args) -> tuple[Any, float]:
    """``fn(*args)`` and the seconds it took."""
    t = time.perf_counter()
    return fn(*args), time.perf_counter() - t


def front_starts(problem: DesignProblem, n: int) -> np.ndarray:
    """The starts of both ends' runs: the base design clipped into the box, then Halton
    points (:func:`inerjax.design.default_starts`)."""
    first = np.clip(problem.base_theta(), problem.lower, problem.upper)
    return default_starts(problem, n, start=first)


def lower_bound(robust: OptimisationResult | None, g_fast: float, lower=None) -> dict[str, Any]:
    """``g_low`` and where it came from (see the module docstring)."""
    if lower is not None:
        return {"g_low": float(lower), "source": "given"}
    best = None if robust is None else robust.best
    if best is not None and -best.speed < g_fast:
        source = "the robust end: min GSN under the same constraints"
        return {"g_low": float(-best.speed), "source": source, "design": list(best.theta)}
    source = f"{FALLBACK_FRACTION} x g_fast (no feasible design more robust found)"
    return {"g_low": FALLBACK_FRACTION * g_fast, "source": source}


def pareto_front(
    problem: DesignProblem,
    points: int = 10,
    robustness: str = "gsn",
    *,
    starts: int = 4,
    settings: OptimiserSettings = PARETO_SETTINGS,
    lower: float | None = None,
    max_size: float = 0.1,
    min_step_down: float = gait.TOLERANCE_KINDS["step_down"][1],
    progress: ProgressFn | None = None,
    seeds: Sequence[Seed] = (),
) -> ParetoFront:
    """The epsilon-constraint front of speed against the GSN of a step down (see the
    module docstring): one batched optimiser run from both ends over the levels.

    Args:
        problem: the design problem (its own ``max_gsn`` and ``min_step_down`` ignored).
        points: the number of GSN levels, >= 2.
        robustness: the measure drawn against, ``"gsn"`` or ``"step-down"``.
        starts: the optimiser's starts of each end's run.
        settings: the optimiser's settings (default: every trial from the paper's state).
        lower: the least GSN level [m/m]; by default the robust end's optimum.
        max_size: the largest step down of each design's tolerance check [m].
        min_step_down: a design ``passes_step_down`` where its tolerance is at least this
            [m] (default: the first 2 mm step).
        progress: called with one readable line at each stage and level.
        seeds: :class:`Seed` designs (fastest first: another front's, :func:`front_seeds`)
            that start the constrained run too, one a level (:func:`run_levels`).

    Returns:
        The :class:`ParetoFront`: one record a level (``pareto.csv``'s rows: the design,
        speed [m/s], GSN [m/m], the re-solve and step-down checks), the references and
        the runs.

    Raises:
        ValueError: for a bad ``points``, ``starts``, ``max_size`` or ``lower`` (before
            any work), or where the unconstrained problem has no feasible design.
    """
    check_measure(robustness)
    check_front_arguments(points, starts, max_size, lower)
    say = progress or (lambda line: None)
    problem = dataclasses.replace(problem, max_gsn=None, min_step_down=None)
    checks = (max_size, min_step_down)
    ahead = checks_ahead(problem, max_size)
    try:
        return run_front(
            problem, points, robustness, starts, settings, lower, checks, say, seeds, ahead
        )
    finally:
        ahead.close()  # what it still has queued is not needed any more


def run_front(problem, points, robustness, starts, settings, lower, checks, say, seeds, ahead):
    """:func:`pareto_front`'s steps (its module docstring), ``checks = (max_size,
    min_step_down)``, with the step-down checks made ``ahead`` where they can be."""
    max_size = checks[0]
    t0, timing = time.perf_counter(), {}
    fast_result, paper, robust = run_ends(
        problem, starts, settings, say, seeds, lower, max_size, timing, ahead
    )
    fast = fast_result.best
    g_fast = float(row_gsn(problem, [fast])[0])
    low = lower_bound(robust, g_fast, lower)
    levels = seeded_levels(gsn_levels(g_fast, low["g_low"], points), seeds)
    say(
        f"fast optimum {fast.speed:.5f} m/s, GSN {g_fast:.4f}; levels {g_fast:.4f} .. {levels[-1]:.4f}"
    )
    t = time.perf_counter()
    robust_row = robust.best if "design" in low else None
    ends = [fast] if robust_row is None else [fast, robust_row]
    constrained = run_levels(problem, levels, ends, settings, say, seeds, ahead)
    timing["constrained"] = time.perf_counter() - t
    t = time.perf_counter()
    # The checks now have both cores: what ahead has not started, they roll out on two.
    ahead.stop()
    names = ("fast", "robust")[: len(ends)] + ("seed",)
    records, rows = level_records(problem, levels, constrained, names, checks, False, say, ahead)
    timing["checks"] = time.perf_counter() - t
    t = time.perf_counter()
    records, refinement = refine(problem, fast, records, rows, points, settings, checks, say, ahead)
    levels = np.array([r["max_gsn"] for r in records])
    timing.update({"refinement": time.perf_counter() - t} if refinement is not None else {})
    for i, r in enumerate(records):
        r["level"] = i
    t = time.perf_counter()
    mark_non_dominated(records)
    # the robust end's first start: after one start a level at the fast optimum
    firsts = [r for r in constrained.history if r.start == len(rows) and r.iteration == 0]
    robust_start = firsts[0] if robust_row is not None and firsts else None
    refs = references(problem, paper, fast, robust_start, max_size, records, ahead)
    timing["checks"] += time.perf_counter() - t
    timing["total"] = time.perf_counter() - t0
    return ParetoFront(
        problem,
        robustness,
        levels,
        low,
        fast,
        g_fast,
        fast_result,
        constrained,
        records,
        refs,
        timing,
        robust,
        refinement,
    )


#: The seeds that also start the fast end's run (the fastest): the fast end is then at
#: least as fast as the seed front's fastest design where it verifies, and the levels
#: span the front below the fastest design found, not below a slower local optimum.
FAST_END_SEEDS = 4


def run_unconstrained(
    problem, starts: int, settings, say, seeds: Sequence[Seed] = ()
) -> OptimisationResult:
    """The fast end: the problem without a robustness limit from ``starts`` designs and
    the ``FAST_END_SEEDS`` fastest ``seeds`` (fastest first, as :func:`front_seeds`
    gives them)."""
    theta = front_starts(problem, starts)
    extra = [np.asarray(s.theta, float) for s in seeds[:FAST_END_SEEDS]]
    theta = np.concatenate([theta, np.reshape(extra, (-1, theta.shape[1]))])
    seeded = f" (and {len(extra)} seeds)" if extra else ""
    say(f"unconstrained run: {starts} starts{seeded}, {settings.steps} steps")
    result = optimise(problem, theta, settings)
    if result.best is None:
        raise ValueError("the problem without a robustness limit has no feasible design")
    return result


def summary(front: ParetoFront) -> dict[str, Any]:
    """What result.json would say of a front.

    Args:
        front: the :func:`pareto_front` result.

    Returns:
        A JSON-able dict: the measure and variables, the fast optimum's GSN, the lower
        bound and the levels [m/m], counts (designs found, re-solved, verified, on the
        front, distinct, seeded, non-dominated), the references, each run's start
        statuses and the timing [s].
    """
    found = [r for r in front.records if r["found"]]
    runs = {"unconstrained": front.unconstrained, "constrained": front.constrained}
    runs.update({"robust_end": front.robust} if front.robust is not None else {})
    runs.update({"refinement": front.refinement} if front.refinement is not None else {})
    return {
        "robustness": front.robustness,
        "variables": list(front.problem.variables),
        "fast_gsn": front.fast_gsn,
        "lower_bound": front.lower_bound,
        "levels": [float(v) for v in front.levels],
        "found": len(found),
        "resolve_converged": sum(r["resolve_speed"] is not None for r in found),
        "same_gait": sum(bool(r["same_gait"]) for r in found),
        "passes_step_down": sum(bool(r["passes_step_down"]) for r in found),
        "verified": sum(is_verified(r) for r in found),
        "refined_levels": sum(bool(r["refined"]) for r in front.records),
        "front": len(front.front),
        "distinct_front_designs": len(
            {tuple(r[n] for n in front.problem.variables) for r in front.front}
        ),
        "seeded_levels": sum(r["source_end"] == "seed" for r in found),
        "non_dominated": sum(bool(r["non_dominated"]) for r in found),
        "references": front.references,
        "start_status": {name: start_status(run) for name, run in runs.items()},
        "timing_s": front.timing,
    }
