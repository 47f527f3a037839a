"""Maps of the designs over two of the variables, the references an optimum is
compared with: :func:`grid_search` solves every design of a grid as ``find_gait``
solves it (from the paper's initial state); :func:`branch_map` follows the stable gait
branch through a seed design by continuation (the speed map the optimiser sees).
:func:`grid_records` is a map as the records of grid.csv and branch_map.csv.

A map is over two variables, ``axes`` (default :func:`map_axes`: the problem's first
two, K and B for the default problem), each spanning its range; with more than two
variables every other variable is held at one value, ``at`` (the grid) or the seed's
(the branch map): the optimum, in ``inerjax optimise``. The values held are the map's
``fixed``. A problem of one variable has no map (:func:`map_axes` is None).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from inerjax import gait
from inerjax.results import Result

from ._problem import (
    DEFAULT_SETTINGS,
    DesignProblem,
    OptimiserSettings,
    Probe,
    ProbeFn,
    branch_test,
    feasible,
    trial_verdict,
)


class GridResult(NamedTuple):
    """Gaits on a ``len(first) x len(second)`` grid of designs over the variables
    ``axes`` (arrays indexed ``[i, j]``: ``first[i]``, ``second[j]``), the other
    variables at ``fixed``. ``K`` and ``B`` are the axes of those names."""

    axes: tuple[str, str]  # the two variables mapped
    first: np.ndarray  # (n0,) values of axes[0] [SI]
    second: np.ndarray  # (n1,) values of axes[1] [SI]
    status: np.ndarray  # (n0, n1) gait status code, or -1 where not solved
    reason: np.ndarray  # (n0, n1) readable status (object array)
    speed: np.ndarray  # (n0, n1), NaN where no gait
    floquet_max: np.ndarray
    max_compression: np.ndarray
    feasible: np.ndarray  # converged, stable with the margin, compression within the limit
    z: np.ndarray  # (n0, n1, 6)
    method: str  # "fresh" (find_gait's default guess) or "continuation"
    fixed: dict[str, float]  # the other variables' values (empty with two variables)

    def axis(self, name: str) -> np.ndarray:
        """The values of the axis ``name``."""
        if name not in self.axes:
            raise ValueError(f"{name} is not an axis of this map {self.axes}")
        return (self.first, self.second)[self.axes.index(name)]

    K = property(lambda self: self.axis("K"))
    B = property(lambda self: self.axis("B"))

    def best_feasible(self) -> tuple[float, float, float] | None:
        """``(first, second, speed)`` of the fastest feasible design of the grid (for
        the default axes ``(K, B, speed)``), or None."""
        if not np.any(self.feasible):
            return None
        speed = np.where(self.feasible, self.speed, -np.inf)
        i, j = np.unravel_index(np.argmax(speed), speed.shape)
        return float(self.first[i]), float(self.second[j]), float(self.speed[i, j])


def map_axes(problem: DesignProblem, axes: Sequence[str] | None = None) -> tuple[str, str] | None:
    """The two variables a map is over: ``axes``, by default the problem's first two
    (None for a problem of one variable). ``ValueError`` unless two distinct variables."""
    if axes is None:
        return tuple(problem.variables[:2]) if len(problem.variables) >= 2 else None
    axes = tuple(axes)
    if len(axes) != 2 or axes[0] == axes[1]:
        raise ValueError(f"a map is over two distinct variables, got {axes}")
    for name in axes:
        if name not in problem.variables:
            raise ValueError(f"map axis {name} is not a variable {problem.variables}")
    return axes


def _plane(problem: DesignProblem, axes, n0: int, n1: int, at):
    """The map's axes' indices, their values (one for a fixed variable) and the design
    (d,) the other variables are taken from (``at``, default the base design's)."""
    axes = map_axes(problem, axes)
    if axes is None:
        raise ValueError(f"a map needs two variables; the problem has {problem.variables}")
    idx = tuple(problem.variables.index(a) for a in axes)
    values = tuple(
        np.linspace(problem.lower[j], problem.upper[j], n)
        if problem.free[j]
        else np.array([problem.lower[j]])
        for j, n in zip(idx, (n0, n1))
    )
    at = problem.base_theta() if at is None else np.asarray(at, float).copy()
    if at.shape != (len(problem.variables),):
        raise ValueError(f"a design has {len(problem.variables)} values, got {at.shape}")
    at[list(idx)] = problem.lower[list(idx)]  # the axes' own values are the grid's
    problem.check_inside(at, "the map's other variables")
    return axes, idx, values, at


def _node_theta(at, idx, values, node) -> np.ndarray:
    theta = np.array(at, float)
    theta[idx[0]], theta[idx[1]] = values[0][node[0]], values[1][node[1]]
    return theta


def _fixed(problem: DesignProblem, idx, at) -> dict[str, float]:
    return {n: float(at[j]) for j, n in enumerate(problem.variables) if j not in idx}


def grid_axes(problem: DesignProblem, n_K: int, n_B: int, axes=None):
    """``n_K`` values of the first axis and ``n_B`` of the second (by default K and B)
    spanning their ranges (one for a fixed variable)."""
    return _plane(problem, axes, n_K, n_B, None)[2]


def grid_search(
    problem: DesignProblem,
    probe: ProbeFn,
    n_K: int,
    n_B: int,
    *,
    axes: Sequence[str] | None = None,
    at=None,
) -> GridResult:
    """Every design of an ``n_K x n_B`` grid over the ``axes`` (default
    :func:`map_axes`: K and B) solved as ``find_gait`` solves it (from the paper's
    initial state, independent of the optimiser): the reference a result must beat.

    Args:
        problem: the design problem (its variables, ranges and constraints, SI units).
        probe: the evaluation of a batch of designs (:data:`ProbeFn`, e.g.
            :func:`model_probe`).
        n_K: the number of values of the first axis (one for a fixed variable).
        n_B: the number of values of the second axis.
        axes: the two variables mapped (default :func:`map_axes`: K and B).
        at: a design (d,) [SI] whose other variables, if any, the map holds (default
            the base design's).

    Returns:
        The :class:`GridResult` (``method`` ``"fresh"``).

    Raises:
        ValueError: for axes that are not two distinct variables (or a problem of one
            variable), or an ``at`` of the wrong shape or outside the box.
    """
    axes, idx, (first, second), at = _plane(problem, axes, n_K, n_B, at)
    nodes = [(i, j) for i in range(len(first)) for j in range(len(second))]
    theta = np.array([_node_theta(at, idx, (first, second), n) for n in nodes])
    pr = probe(theta, np.zeros((len(theta), 6)), np.ones(len(theta), bool))
    shape = (len(first), len(second))
    return GridResult(
        axes=axes,
        first=first,
        second=second,
        status=pr.status.reshape(shape),
        reason=np.array(pr.reason, dtype=object).reshape(shape),
        speed=pr.values[:, 0].reshape(shape),
        floquet_max=pr.values[:, 1].reshape(shape),
        max_compression=pr.values[:, 2].reshape(shape),
        feasible=feasible(problem, pr.status, pr.values).reshape(shape),
        z=pr.z.reshape(shape + (6,)),
        method="fresh",
        fixed=_fixed(problem, idx, at),
    )


# -- the branch map: continuation over the grid ----------------------------------------


class _Nodes(NamedTuple):
    """The grid's nodes as the continuation reaches them (filled in place)."""

    status: np.ndarray  # (n0, n1), -1 where not solved
    verdict: np.ndarray  # (n0, n1) Result of the optimiser's verdict, NOT_REACHED
    reason: np.ndarray  # (n0, n1) object: its reason (history.csv's)
    values: np.ndarray  # (n0, n1, 3)
    z: np.ndarray  # (n0, n1, 6)
    on_branch: np.ndarray  # (n0, n1) bool


def _empty_nodes(shape: tuple[int, int]) -> _Nodes:
    return _Nodes(
        status=np.full(shape, -1),
        verdict=np.full(shape, Result.NOT_REACHED),
        reason=np.full(shape, Result.NOT_REACHED.message, dtype=object),
        values=np.full(shape + (3,), np.nan),
        z=np.full(shape + (6,), np.nan),
        on_branch=np.zeros(shape, bool),
    )


class _Plane(NamedTuple):
    """The map's plane: the axes' indices in the variables, their values, the design
    the other variables are taken from."""

    idx: tuple[int, int]
    values: tuple[np.ndarray, np.ndarray]
    at: np.ndarray  # (d,)

    def theta(self, node) -> np.ndarray:
        return _node_theta(self.at, self.idx, self.values, node)


def _node_x(problem: DesignProblem, plane: _Plane, node) -> np.ndarray:
    return problem.to_box(plane.theta(node))


def _nearest_node(problem: DesignProblem, plane: _Plane, seed_theta) -> tuple[int, int]:
    """The grid node nearest ``seed_theta`` in box units (max norm; the first on ties)."""
    seed_x = problem.to_box(seed_theta)
    dist = [
        (float(np.max(np.abs(_node_x(problem, plane, (i, j)) - seed_x))), (i, j))
        for i in range(len(plane.values[0]))
        for j in range(len(plane.values[1]))
    ]
    return min(dist)[1]


def _solve_batch(probe: ProbeFn, test: gait.BranchTest, plane: _Plane, batch):
    """One batched solve of queued nodes ``(node, guess, predicted floquet_max, fold
    indicator continued from)``, warm from their guesses, with the branch test."""
    theta = np.array([plane.theta(node) for node, *_ in batch])
    guesses = np.array([gz for _, gz, _, _ in batch])
    pr = probe(theta, guesses, np.zeros(len(batch), bool))
    det = pr.extra.get("fold_indicator", np.full(len(batch), np.nan))
    same, why = gait.same_branch(
        test,
        pr.status,
        pr.z,
        guesses,
        det,
        np.array([d for *_, d in batch]),
        pr.values[:, 1],
        np.array([f for _, _, f, _ in batch]),
    )
    return pr, same, why, det


def _record_node(nodes: _Nodes, node, pr: Probe, m: int, jump: bool, why: str) -> bool:
    """Store design ``m`` of ``pr`` at ``node``; whether it is on the branch (the
    optimiser's verdict: converged, stable, finite gradients, no branch jump)."""
    nodes.status[node] = pr.status[m]
    nodes.values[node] = pr.values[m]
    nodes.z[node] = pr.z[m]
    stable = bool(pr.values[m, 1] < 1.0)
    verdict = trial_verdict(pr, m, stable, bool(np.all(np.isfinite(pr.jac[m]))), jump, why)
    nodes.verdict[node] = verdict.result
    if verdict.result != Result.ACCEPTED:
        nodes.reason[node] = verdict.reason
        return False
    nodes.reason[node] = Result.CONVERGED.message
    nodes.on_branch[node] = True
    return True


def _continuations(problem, plane, nodes: _Nodes, node, pr: Probe, m: int, det, pending, tried):
    """The queue entries for the neighbours of ``node`` (on the branch, design ``m`` of
    ``pr``) that are to be continued from it: each predicted along its implicit tangent.
    Skips neighbours on the branch, queued, unstable (off the stable branch) or already
    tried from ``node``; adds the others to ``pending`` and ``tried``."""
    i, j = node
    shape = nodes.on_branch.shape
    dzx, dfx = pr.dz[m] * problem.span, pr.jac[m, 1] * problem.span
    entries = []
    for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
        inside = 0 <= a < shape[0] and 0 <= b < shape[1]
        if not inside or nodes.on_branch[a, b] or (a, b) in pending:
            continue
        if nodes.verdict[a, b] == Result.UNSTABLE or ((a, b), (i, j)) in tried:
            continue
        tried.add(((a, b), (i, j)))
        pending.add((a, b))
        dx = _node_x(problem, plane, (a, b)) - _node_x(problem, plane, (i, j))
        entries.append(((a, b), pr.z[m] + dzx @ dx, float(pr.values[m, 1] + dfx @ dx), det))
    return entries


def branch_map(
    problem: DesignProblem,
    probe: ProbeFn,
    seed_theta,
    seed_z,
    n_K: int,
    n_B: int,
    batch_size: int,
    settings: OptimiserSettings = DEFAULT_SETTINGS,
    axes: Sequence[str] | None = None,
) -> GridResult:
    """The stable gait branch through ``seed_theta`` (d,) (its fixed point ``seed_z``)
    on an ``n_K x n_B`` grid over the ``axes`` (default :func:`map_axes`: K and B), the
    other variables at the seed's values, by continuation: the grid node nearest the seed is solved from
    ``seed_z``, then every node from a solved neighbour's fixed point, predicted along its
    implicit tangent, in queue order, ``batch_size`` queued nodes a call (the map does
    not depend on ``batch_size``: a node leaves the queue's pending set only when its
    result is recorded, so every node sees what it would see one call a node). A node is on the branch
    when its gait converges, is stable and passes the optimiser's branch-jump tests;
    only such nodes are continued from, and a node that failed from one neighbour (but
    not as unstable) is tried again from each other neighbour that reaches the branch.
    The speed map that the optimiser sees.

    Args:
        problem: the design problem (its variables, ranges and constraints, SI units).
        probe: the evaluation of a batch of designs (:data:`ProbeFn`).
        seed_theta: the seed design (d,) [SI].
        seed_z: its fixed point (6,) [rad, m, rad/s, m/s].
        n_K: the number of values of the first axis (one for a fixed variable).
        n_B: the number of values of the second axis.
        batch_size: the queued nodes solved a call.
        settings: the optimiser's settings (its branch-jump tolerances).
        axes: the two variables mapped (default :func:`map_axes`: K and B).

    Returns:
        The :class:`GridResult` (``method`` ``"continuation"``): NaN speed, floquet_max,
        max_compression and ``z`` off the branch.

    Raises:
        ValueError: for axes that are not two distinct variables (or a problem of one
            variable), or a seed of the wrong shape or outside the box.
    """
    seed_theta = np.asarray(seed_theta, float)
    axes, idx, (first, second), at = _plane(problem, axes, n_K, n_B, seed_theta)
    plane = _Plane(idx, (first, second), seed_theta.copy())
    nodes = _empty_nodes((len(first), len(second)))
    start = _nearest_node(problem, plane, seed_theta)
    # queue entries: node, guess, predicted floquet and the fold indicator of the node
    # continued from (NaN: no prediction)
    queue = [(start, np.asarray(seed_z, float), np.nan, np.nan)]
    pending = {start}  # nodes in the queue
    tried: set = set()  # (node, neighbour it was continued from)
    test = branch_test(settings)
    while queue:
        batch, queue = queue[:batch_size], queue[batch_size:]
        pr, same, why, det = _solve_batch(probe, test, plane, batch)
        for m, (node, *_) in enumerate(batch):
            pending.discard(node)
            jump = not same[m] and node != start
            if _record_node(nodes, node, pr, m, jump, why[m]):
                queue += _continuations(problem, plane, nodes, node, pr, m, det[m], pending, tried)
    on = nodes.on_branch
    values = np.where(on[..., None], nodes.values, np.nan)
    return GridResult(
        axes=axes,
        first=first,
        second=second,
        status=nodes.status,
        reason=nodes.reason,
        speed=values[..., 0],
        floquet_max=values[..., 1],
        max_compression=values[..., 2],
        feasible=on & feasible(problem, nodes.status, values),
        z=np.where(on[..., None], nodes.z, np.nan),
        method="continuation",
        fixed=_fixed(problem, idx, at),
    )


def grid_records(grid: GridResult) -> list[dict[str, Any]]:
    """grid.csv or branch_map.csv as records: one row per design of the map, the two
    axes' values first (K, B for the default map; the other variables' values are
    ``grid.fixed``, in result.json)."""
    return [
        {
            grid.axes[0]: float(grid.first[i]),
            grid.axes[1]: float(grid.second[j]),
            "status": str(grid.reason[i, j]),
            "speed": float(grid.speed[i, j]),
            "floquet_max": float(grid.floquet_max[i, j]),
            "max_compression": float(grid.max_compression[i, j]),
            "feasible": bool(grid.feasible[i, j]),
        }
        for i in range(len(grid.first))
        for j in range(len(grid.second))
    ]
