"""Work estimates: how long a job would take and how much memory it would hold, before
it starts, so that a job that cannot finish is refused at once rather than after hours.

Each estimate is the job's count of units (designs solved, simulated steps, samples)
times a measured cost a unit, plus the memory of its arrays and records. The costs are
constants measured on this project's machine (a 2-core Intel Xeon, no GPU, jax 0.10.2,
float64); each says where it comes from. They are estimates: good to a factor of about
two, which is what a guard against jobs of 70 hours or 40 GB needs.

:func:`check` refuses (:class:`JobTooLarge`, a ``ValueError``: exit status 2 on the
command line) a job over :data:`TIME_LIMIT_S` or over the machine's memory unless
forced, and prints the estimate of every long job (over :data:`LONG_JOB_S`) on stderr.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Sequence
from typing import NamedTuple, TextIO

import numpy as np

__all__ = [
    "Estimate",
    "JobTooLarge",
    "check",
    "machine_memory",
    "optimise_estimate",
    "pareto_estimate",
    "simulate_estimate",
    "sweep_estimate",
    "translational_estimate",
]

#: Jobs estimated to take longer are refused unless forced [s].
TIME_LIMIT_S = 24 * 3600.0

#: Jobs estimated to take longer print their estimate on stderr first [s].
LONG_JOB_S = 60.0

# -- measured costs (2-core CPUs, jax 0.10.2, float64; each says when and where) --------

#: One design's batched gait solve with its implicit gradients [s], a sweep's
#: continuation step (one solve from a predicted guess): set at 27.4 ms a design (16 a
#: call) before the engine's speed-ups; benchmarks/results.json now has 17.3 ms a design
#: (row (a), 2-core AMD EPYC, 2026-12-20), so the estimate errs long.
GAIT_SOLVE_S = 0.030

#: One simulated step of ``inerjax simulate`` (the step map in one ``lax.scan``) [s]:
#: measured here, 400 steps of the paper's design in 2.36 s once compiled (5.9 ms a
#: step); ``inerjax simulate --steps 3000`` took 11 s more than ``--steps 20`` (3.7 ms).
SIMULATE_STEP_S = 0.006

#: Memory a simulated step holds [bytes]: the step's rows (states, StepInfo, the
#: record written to steps.csv). Measured: peak RSS of ``inerjax simulate --steps
#: 3000`` exceeded that of ``--steps 20`` by 11.7 MB, 3.9 KB a step.
SIMULATE_STEP_BYTES = 4096

#: One sample of ``inerjax translational`` (9 conditions, closed form, integration,
#: trajectories.csv and two figures) [s] and [bytes]: measured, ``--t-end 150`` against
#: ``--t-end 1.5`` (148,500 more samples): 3.0 s and 90 MB more.
TRANSLATIONAL_SAMPLE_S = 2.0e-5
TRANSLATIONAL_SAMPLE_BYTES = 650

#: ``inerjax optimise``, per design and call [s], set from the default job before the
#: engine's speed-ups: the optimisation 35 s for 24 calls of 4 designs (0.36 s a design
#: evaluated), the 7 x 7 grid in about 50 s (1.0 s a design), the 13 x 13 branch map in
#: about 50 s (0.3 s). The job now takes 20.8, 10.2 and 17.4 s (result.json's timing_s,
#: 2026-12-20): the estimates err long.
OPTIMISE_EVALUATION_S = 0.36
OPTIMISE_GRID_DESIGN_S = 1.0
OPTIMISE_MAP_DESIGN_S = 0.3

#: One evaluation of a robustness-constrained design [s] (``inerjax pareto``: a fresh
#: solve from the paper's initial state with the GSN and its gradient), its base and its
#: cost a design variable (the GSN's gradient takes two linearisations a variable), and
#: one size of a design's step-down check (a 200-step rollout on the 2 mm grid, with the
#: design's re-solve shared out) [s]. Measured on the stored fronts (2-core AMD EPYC,
#: empty caches, ``timing_s`` in their config.json, 2026-12-21, the two ends at once):
#: the K, B front (2 variables) spent 155 s on its runs (the robust end's, which the
#: fast end's and the paper design's checks ran beside, and the constrained run) for the
#: estimate's 1,148 evaluations (0.135 s each) and 72 s on 12 checks (the estimate's 13
#: of 51 sizes: 0.11 s a size); the co-design front (6 variables) 488 s on its runs for
#: 2,050 evaluations (0.238 s each). The estimate errs long where starts stop early or a
#: front's designs fail small steps (the co-design front: 534 s in all, estimated 589 s).
PARETO_EVALUATION_S = 0.085
PARETO_EVALUATION_VARIABLE_S = 0.025
STEP_DOWN_SIZE_S = 0.11

#: The least a sweep's batched call costs, however few its designs [s]: README, Sweeps,
#: the 3 x 41 sweep's 63 batched solves of 3 designs took 45 s (0.7 s a call; the
#: sweep's program also computes the tangents and the Floquet derivative).
SWEEP_MIN_CALL_S = 0.7

#: Memory of the optimiser [bytes]: a design of the batched call (README, Benchmarks:
#: 1.2 MB of XLA buffers for 16 designs of the gait program, 75 KB a design; the
#: optimiser's program holds more tangents), a row of history.csv (about 45 fields as a
#: Python record and its CSV line) and a grid or map point (7 fields).
OPTIMISE_BATCH_DESIGN_BYTES = 150_000
OPTIMISE_HISTORY_ROW_BYTES = 6_000
OPTIMISE_GRID_POINT_BYTES = 1_500

#: Memory a sweep's design holds [bytes]: the chunk state (``sweep._lines.GRID_FIELDS``: 268
#: bytes of numbers and a 1,600-byte status string a design) and about as much again in
#: the assembled result and its sweep.csv row.
SWEEP_DESIGN_BYTES = 4_000

#: The process itself, JAX and the compiled programs [bytes]: peak RSS measured of
#: ``inerjax simulate --steps 20`` (600 MB) and of the gait benchmark (1.8 GB, README).
PROCESS_BYTES = {
    "simulate": 650e6,
    "translational": 350e6,
    "sweep": 2e9,
    "optimise": 2e9,
    "gait": 1e9,  # peak RSS 0.55 GB (--json) to 0.86 GB (--robustness), measured
}

#: ``inerjax gait`` [s], measured once compiled (2-core AMD EPYC, 2026-12-21, load 0.6):
#: ``--K 1500 --B 0 --json`` 4.9 s; with ``--out`` 12.2 s (3 animated steps) and 14.7 s
#: (20 steps); ``--robustness --json`` 51.6 s (0.86 GB peak RSS), 47 s more.
GAIT_S = 5.0
GAIT_ROBUSTNESS_S = 47.0
GAIT_FIGURES_S = 7.0
GAIT_ANIMATION_STEP_S = 0.15


class JobTooLarge(ValueError):
    """A job refused by :func:`check`: the message gives the estimate and the limit."""


class Estimate(NamedTuple):
    """A job's size: ``what`` it does (e.g. "10,004,569 designs"), ``seconds`` on this
    machine (``at_least``: a lower bound), and the ``bytes`` of memory it holds."""

    what: str
    seconds: float
    bytes: float
    at_least: bool = False

    def describe(self) -> str:
        how = "at least" if self.at_least else "about"
        return (
            f"{self.what}, {how} {format_duration(self.seconds)} on this machine and "
            f"{format_bytes(self.bytes)} of memory"
        )


def format_duration(seconds: float) -> str:
    """A duration as a reader says it: in s under 90 s, in min under 90 min, in h under
    100 h, else in days.

    Args:
        seconds: the duration [s].

    Returns:
        E.g. ``"45 s"``, ``"12 min"``, ``"3 h"``, ``"1,234 days"``; ``"forever"`` where
        it is not finite.
    """
    if not math.isfinite(seconds):
        return "forever"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    if seconds < 100 * 3600:
        return f"{seconds / 3600:.0f} h"
    days = seconds / 86400
    return f"{days:,.0f} days" if days < 1e6 else f"{days:.1e} days"


def time_left(elapsed: float, done: int, total: int) -> str:
    """The time left at the pace so far: what the progress lines of ``optimise`` and
    ``pareto`` say.

    Args:
        elapsed: the time the work done took [s].
        done: the units of work done (an optimiser's evaluations of its starts: the
            starts, then each iteration).
        total: the units of work in all.

    Returns:
        :func:`format_duration` of ``elapsed / done * (total - done)``; ``"unknown"``
        before any unit is done.
    """
    return format_duration(elapsed / done * (total - done)) if done > 0 else "unknown"


def format_bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size:
            value = n / size
            return f"{value:,.0f} {unit}" if value >= 10 else f"{value:.1f} {unit}"
    return f"{n / 1e3:.0f} KB"


def machine_memory() -> int | None:
    """The machine's physical memory [bytes] (``os.sysconf``, else ``/proc/meminfo``),
    or None where neither tells."""
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        if pages > 0 and size > 0:
            return int(pages) * int(size)
    except (AttributeError, OSError, ValueError):
        pass
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check(
    command: str,
    estimate: Estimate,
    force: bool = False,
    stream: TextIO | None = None,
    memory: int | None = None,
    quiet: bool = False,
) -> None:
    """Refuse (:class:`JobTooLarge`) a job estimated to take more than
    :data:`TIME_LIMIT_S` or more memory than the machine has (``memory``, default
    :func:`machine_memory`), unless ``force``; print the estimate of a long job
    (over :data:`LONG_JOB_S`, or forced past a limit) on ``stream``.

    Args:
        command: the command's name, the messages' first word.
        estimate: the job's :class:`Estimate` (seconds [s], memory [bytes]).
        force: run a job over a limit all the same.
        stream: where the estimate is printed (default stderr).
        memory: the machine's memory [bytes] (default :func:`machine_memory`).
        quiet: print nothing (a first, rough check before a finer one).

    Returns:
        None: a job it does not refuse may run.

    Raises:
        JobTooLarge: a ``ValueError``, for a job over a limit unless ``force``.
    """
    stream = sys.stderr if stream is None else stream
    memory = machine_memory() if memory is None else memory
    over = []
    if estimate.seconds > TIME_LIMIT_S:
        over.append(f"more than the {format_duration(TIME_LIMIT_S)} limit")
    if memory is not None and estimate.bytes > memory:
        over.append(f"more memory than this machine's {format_bytes(memory)}")
    if over and not force:
        raise JobTooLarge(
            f"{command}: {estimate.describe()}: {' and '.join(over)}; refused "
            "(a smaller job, or --force to run it anyway)"
        )
    if not quiet and (over or estimate.seconds > LONG_JOB_S):
        forced = f" ({' and '.join(over)}: run because of --force)" if over else ""
        print(f"{command}: estimate: {estimate.describe()}{forced}", file=stream, flush=True)


# -- the estimates ------------------------------------------------------------------------


def _steps(distance, step) -> np.ndarray:
    # As the continuation counts them: ceil(need), at least one a move.
    return np.maximum(np.ceil(np.abs(distance) / step - 1e-9), 1.0)


def sweep_estimate(
    K: Sequence[float] | int,
    B: Sequence[float] | int,
    anchor_K: float | None,
    max_dK: float | None,
    step_B: float | None,
    chunk: int,
) -> Estimate:
    """A sweep over the grid ``K x B``, its continuation as a ``SweepSpec`` states it
    (``anchor_K``, ``max_dK``, ``step_B``, ``chunk``: the caller's spec; the estimate
    keeps no defaults of its own). With only the grid's counts (ints), each design
    counts one solve. With values, the continuation's step rule gives the solves: per
    chunk of ``chunk`` K lines, one batched call for each step of the longest line's walk
    in K at B = 0 from ``anchor_K`` (``|K - anchor_K| / max_dK`` steps), then of the walk
    in B up to each B value (``dB / step_B`` steps: ``SweepSpec.step_B``), each call
    solving the chunk's batch. That is the fewest solves
    the sweep can take (rejected steps near folds and the boundary solves add to it: the
    README's 15 x 31 study takes 10 minutes, estimated at least 29 s), so the estimate
    is a lower bound.

    Args:
        K: the K values [N/m], or their count.
        B: the B values [kg], or their count.
        anchor_K: the anchor's K [N/m] (needed with values).
        max_dK: the largest continuation step in K [N/m] (needed with values).
        step_B: the largest continuation step in B [kg] (needed with values).
        chunk: the K lines solved together.

    Returns:
        The :class:`Estimate` (a lower bound, ``at_least``).

    Raises:
        ValueError: for values without ``anchor_K``, ``max_dK`` or ``step_B``.
    """
    if isinstance(K, int) or isinstance(B, int):
        nK = K if isinstance(K, int) else len(K)
        nB = B if isinstance(B, int) else len(B)
        batch = max(min(int(chunk), nK), 1)
        calls = math.ceil(nK / batch) * float(nB)
    else:
        Kv, Bv = np.asarray(K, float), np.asarray(B, float)
        nK, nB = Kv.size, Bv.size
        if anchor_K is None or max_dK is None or step_B is None:
            raise ValueError("a sweep's estimate from its values needs its spec's steps")
        b_calls = float(np.sum(_steps(np.diff(Bv), step_B))) if nB > 1 else 0.0
        if Bv.size and Bv[0] > 0:
            b_calls += float(_steps(Bv[0], step_B))
        batch = max(min(int(chunk), nK), 1)
        k_walk = np.where(Kv == anchor_K, 0.0, _steps(Kv - anchor_K, max_dK))
        calls = 1.0  # the anchor
        for i in range(0, nK, batch):
            calls += float(np.max(k_walk[i : i + batch])) + b_calls
    designs = float(nK) * float(nB)
    solves = calls * batch
    what = f"{int(designs):,} designs ({nK:,} K x {nB:,} B), {solves:,.0f} gait solves"
    seconds = calls * max(SWEEP_MIN_CALL_S, batch * GAIT_SOLVE_S)
    memory = PROCESS_BYTES["sweep"] + designs * SWEEP_DESIGN_BYTES
    return Estimate(what, seconds, memory, at_least=True)


def step_down_sizes(max_size: float, step: float = 2e-3) -> float:
    """The sizes a step-down check rolls out: ``0, step, ..., max_size``."""
    return math.floor(float(max_size) / step + 1e-9) + 1.0


def optimise_estimate(
    starts: int,
    steps: int,
    grid: int,
    map_n: int,
    reachable: bool = False,
    min_step_down: float | None = None,
) -> Estimate:
    """``inerjax optimise``: ``starts`` designs for up to ``steps`` trial steps each
    (``steps + 1`` batched calls; with ``reachable`` each a fresh solve, as a grid
    design's), a ``grid x grid`` comparison grid, a ``map_n x map_n`` branch map and,
    with ``min_step_down`` [m], one step-down check of the result (the first that
    passes ends the checks; up to 60 are made).

    Args:
        starts: the number of starts.
        steps: the trial steps of each.
        grid: the comparison grid's values an axis (0: none).
        map_n: the branch map's values an axis (0: none).
        reachable: every trial a fresh solve.
        min_step_down: the step-down check's largest step [m], or None (no check).

    Returns:
        The :class:`Estimate` (seconds [s], memory [bytes]).
    """
    evaluations = float(starts) * (float(steps) + 1.0)
    grid_points, map_points = float(grid) ** 2, float(map_n) ** 2
    per_evaluation = OPTIMISE_GRID_DESIGN_S if reachable else OPTIMISE_EVALUATION_S
    sizes = 0.0 if min_step_down is None else step_down_sizes(min_step_down)
    seconds = (
        evaluations * per_evaluation
        + grid_points * OPTIMISE_GRID_DESIGN_S
        + map_points * OPTIMISE_MAP_DESIGN_S
        + sizes * STEP_DOWN_SIZE_S
    )
    memory = (
        PROCESS_BYTES["optimise"]
        + float(starts) * OPTIMISE_BATCH_DESIGN_BYTES
        + evaluations * OPTIMISE_HISTORY_ROW_BYTES
        + (grid_points + map_points) * OPTIMISE_GRID_POINT_BYTES
    )
    parts = [f"{starts:,} starts x {steps + 1:,} calls"]
    if grid:
        parts.append(f"a {grid:,} x {grid:,} grid")
    if map_n:
        parts.append(f"a {map_n:,} x {map_n:,} map")
    if sizes:
        parts.append(f"a step-down check of {sizes:,.0f} sizes")
    what = f"{int(evaluations + grid_points + map_points):,} designs ({', '.join(parts)})"
    return Estimate(what, seconds, memory)


def pareto_estimate(
    points: int, starts: int, steps: int, max_size: float, seeds: int = 0, variables: int = 2
) -> Estimate:
    """``inerjax pareto``: the two ends' runs (``starts`` designs each) and the
    ``points`` levels, one more a seed (``seeds``: a seed front's designs), at two
    starts a level and one more a seeded level, each start up to ``steps + 1`` calls,
    then the step-down check of every level's design and of the three references. A
    refinement of the verified span can add up to ``2 points`` starts more, and starts
    that converge early take fewer calls: about, not a bound.

    Args:
        points: the number of GSN levels.
        starts: the starts of each end's run.
        steps: the trial steps of each start.
        max_size: the largest step down of each step-down check [m].
        seeds: the seed front's designs.
        variables: the design variables (each adds to an evaluation's GSN gradient).

    Returns:
        The :class:`Estimate` (seconds [s], memory [bytes]).
    """
    levels = points + seeds
    n_starts = 2 * starts + 2 * levels + seeds
    evaluations = float(n_starts) * (float(steps) + 1.0)
    sizes = step_down_sizes(max_size)
    checks = float(levels) + 3.0
    evaluation = PARETO_EVALUATION_S + float(variables) * PARETO_EVALUATION_VARIABLE_S
    seconds = evaluations * evaluation + checks * sizes * STEP_DOWN_SIZE_S
    memory = (
        PROCESS_BYTES["optimise"]
        + float(n_starts) * OPTIMISE_BATCH_DESIGN_BYTES
        + evaluations * OPTIMISE_HISTORY_ROW_BYTES
    )
    what = (
        f"{levels:,} levels ({n_starts:,} starts x {steps + 1:,} calls, "
        f"{levels + 3:,} step-down checks of {sizes:,.0f} sizes)"
    )
    return Estimate(what, seconds, memory)


def gait_estimate(robustness: bool, figures: bool, animation_steps: int) -> Estimate:
    """``inerjax gait``: one design's gait and gradients, with ``robustness`` its
    sensitivity norms and three tolerances, with ``figures`` the run folder's figures
    (the animation over ``animation_steps`` steps).

    Args:
        robustness: with the sensitivity norms and tolerances.
        figures: with the run folder's figures.
        animation_steps: the steps animated.

    Returns:
        The :class:`Estimate` (seconds [s], memory [bytes]).
    """
    seconds = GAIT_S + (GAIT_ROBUSTNESS_S if robustness else 0.0)
    if figures:
        seconds += GAIT_FIGURES_S + float(animation_steps) * GAIT_ANIMATION_STEP_S
    parts = ["1 design"] + (["its robustness (3 tolerances)"] if robustness else [])
    what = ", ".join(parts) + (f", figures ({animation_steps} animated steps)" if figures else "")
    return Estimate(what, seconds, PROCESS_BYTES["gait"])


def simulate_estimate(steps: int) -> Estimate:
    """``inerjax simulate --steps N``.

    Args:
        steps: the number of steps N.

    Returns:
        The :class:`Estimate` (seconds [s], memory [bytes]).
    """
    seconds = float(steps) * SIMULATE_STEP_S
    memory = PROCESS_BYTES["simulate"] + float(steps) * SIMULATE_STEP_BYTES
    return Estimate(f"{steps:,} steps", seconds, memory)


def translational_estimate(samples: int) -> Estimate:
    """``inerjax translational`` on ``samples`` time samples.

    Args:
        samples: the number of samples (:func:`inerjax.robot.time_samples`).

    Returns:
        The :class:`Estimate` (seconds [s], memory [bytes]).
    """
    seconds = float(samples) * TRANSLATIONAL_SAMPLE_S
    memory = PROCESS_BYTES["translational"] + float(samples) * TRANSLATIONAL_SAMPLE_BYTES
    return Estimate(f"{samples:,} time samples", seconds, memory)
