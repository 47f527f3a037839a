"""The optimiser's state (:mod:`inerjax.design`'s gradient projection): what a run does
not change (:class:`Setup`), and per start its accepted iterate, its next trial and the
start it continues from; :class:`OptimiserState` holds them all, and ``step`` takes it
to the next iteration. Host arrays, one row a start."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from ._active_set import StepPlan
from ._problem import DesignProblem, OptimiserSettings, ProbeFn
from ._result import Iterate


class Setup(NamedTuple):
    """What a run of the optimiser does not change."""

    problem: DesignProblem
    settings: OptimiserSettings
    starts: np.ndarray  # (n, d) [SI]
    probe: ProbeFn
    update: Callable  # the optax update of all starts (see _optimizer_update)


class Iterates(NamedTuple):
    """Per start: the accepted iterate (box units), its gait, the step proposed there
    and the optax state (arrays (n, ...); NaN until a start has an accepted iterate)."""

    x: np.ndarray  # (n, d)
    has: np.ndarray  # (n,) bool: the start has an accepted iterate
    z: np.ndarray  # (n, 6) its fixed point
    dz_dx: np.ndarray  # (n, 6, d) and its tangent in box units
    floquet: np.ndarray  # (n,) its floquet_max
    dfloquet_dx: np.ndarray  # (n, d) and d floquet_max / dx
    fold: np.ndarray  # (n,) its fold indicator det(I - P_z)
    step: np.ndarray  # (n, d) the step proposed there (box units)
    optax: Any  # the optax state, batched over the starts


class Trials(NamedTuple):
    """Per start: the design evaluated next, its warm start and its step halvings."""

    x: np.ndarray  # (n, d) box units
    guess: np.ndarray  # (n, 6) fixed point predicted there
    fresh: np.ndarray  # (n,) bool: solved as find_gait does (the starts themselves)
    fraction: np.ndarray  # (n,) fraction of the proposed step (halved on rejection)
    halvings: np.ndarray  # (n,) consecutive rejections
    small: np.ndarray  # (n,) consecutive accepted steps below xtol


class Donors(NamedTuple):
    """Per start without a gait: the start it continues from (-1: none yet) and that
    start's accepted iterate at the time."""

    index: np.ndarray  # (n,)
    x: np.ndarray  # (n, d)
    z: np.ndarray  # (n, 6)
    dz_dx: np.ndarray  # (n, 6, d)
    fold: np.ndarray  # (n,)


class OptimiserState(NamedTuple):
    """The whole state of a run: ``step`` takes it to the next iteration."""

    setup: Setup
    iteration: int  # the iteration the next step evaluates (0: the starts)
    status: np.ndarray  # (n,) Result: RUNNING, CONVERGED, AT_EDGE, STALLED, NO_GAIT
    iterates: Iterates
    trials: Trials
    donors: Donors
    counts: np.ndarray  # (n, 3) evaluations, accepted, rejected
    log: tuple  # (rows, the log before them), () at the start: appended without a copy
    rows: tuple[Iterate, ...]  # those of the last iteration
    best_rows: tuple[Iterate | None, ...]  # best feasible accepted iterate of each start
    last_rows: tuple[Iterate | None, ...]  # last accepted iterate of each start
    best: Iterate | None  # best feasible accepted iterate over all starts
    best_start: int | None
    best_plan: StepPlan | None

    @property
    def history(self) -> tuple[Iterate, ...]:
        """Every evaluated design so far, in order (the log flattened)."""
        chunks, log = [], self.log
        while log:
            chunks.append(log[0])
            log = log[1]
        return tuple(row for chunk in reversed(chunks) for row in chunk)
