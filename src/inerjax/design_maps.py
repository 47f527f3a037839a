"""Maps of the designs over the box ``K_range x B_range``, the references an optimum is
compared with: :func:`grid_search` solves every design of a grid as ``find_gait``
solves it (from the paper's initial state); :func:`branch_map` follows the stable gait
branch through a seed design by continuation (the speed map the optimiser sees).
:func:`grid_records` is a map as the records of grid.csv and branch_map.csv.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from inerjax import continuation
from inerjax.design import (
    ACCEPTED,
    DEFAULT_SETTINGS,
    UNSTABLE,
    DesignProblem,
    OptimiserSettings,
    Probe,
    ProbeFn,
    branch_test,
    feasible,
    trial_verdict,
)


class GridResult(NamedTuple):
    """Gaits on a ``len(K) x len(B)`` grid of designs (arrays indexed ``[iK, iB]``)."""

    K: np.ndarray  # (nK,) [N/m]
    B: np.ndarray  # (nB,) [kg]
    status: np.ndarray  # (nK, nB) gait status code, or -1 where not solved
    reason: np.ndarray  # (nK, nB) readable status (object array)
    speed: np.ndarray  # (nK, nB), NaN where no gait
    floquet_max: np.ndarray
    max_compression: np.ndarray
    feasible: np.ndarray  # converged, stable with the margin, compression within the limit
    z: np.ndarray  # (nK, nB, 6)
    method: str  # "fresh" (find_gait's default guess) or "continuation"

    def best_feasible(self) -> tuple[float, float, float] | None:
        """``(K, B, speed)`` of the fastest feasible design of the grid, or None."""
        if not np.any(self.feasible):
            return None
        speed = np.where(self.feasible, self.speed, -np.inf)
        i, j = np.unravel_index(np.argmax(speed), speed.shape)
        return float(self.K[i]), float(self.B[j]), float(self.speed[i, j])


def grid_axes(problem: DesignProblem, n_K: int, n_B: int) -> tuple[np.ndarray, np.ndarray]:
    """``n_K`` values of K and ``n_B`` of B spanning the box (one for a fixed variable)."""
    K = np.linspace(*problem.K_range, n_K) if problem.free[0] else np.array([problem.K_range[0]])
    B = np.linspace(*problem.B_range, n_B) if problem.free[1] else np.array([problem.B_range[0]])
    return K, B


def grid_search(problem: DesignProblem, probe: ProbeFn, n_K: int, n_B: int) -> GridResult:
    """Every design of an ``n_K x n_B`` grid over the box solved as ``find_gait`` solves
    it (from the paper's initial state, independent of the optimiser): the reference a
    result must beat."""
    K, B = grid_axes(problem, n_K, n_B)
    theta = np.stack(np.meshgrid(K, B, indexing="ij"), -1).reshape(-1, 2)
    pr = probe(theta, np.zeros((len(theta), 6)), np.ones(len(theta), bool))
    shape = (len(K), len(B))
    return GridResult(
        K=K,
        B=B,
        status=pr.status.reshape(shape),
        reason=np.array(pr.reason, dtype=object).reshape(shape),
        speed=pr.values[:, 0].reshape(shape),
        floquet_max=pr.values[:, 1].reshape(shape),
        max_compression=pr.values[:, 2].reshape(shape),
        feasible=feasible(problem, pr.status, pr.values).reshape(shape),
        z=pr.z.reshape(shape + (6,)),
        method="fresh",
    )


# -- the branch map: continuation over the grid ----------------------------------------


class _Nodes(NamedTuple):
    """The grid's nodes as the continuation reaches them (filled in place)."""

    status: np.ndarray  # (nK, nB), -1 where not solved
    reason: np.ndarray  # (nK, nB) object
    values: np.ndarray  # (nK, nB, 3)
    z: np.ndarray  # (nK, nB, 6)
    on_branch: np.ndarray  # (nK, nB) bool


def _empty_nodes(shape: tuple[int, int]) -> _Nodes:
    return _Nodes(
        status=np.full(shape, -1),
        reason=np.full(shape, "not reached", dtype=object),
        values=np.full(shape + (3,), np.nan),
        z=np.full(shape + (6,), np.nan),
        on_branch=np.zeros(shape, bool),
    )


def _node_x(problem: DesignProblem, K, B, node) -> np.ndarray:
    return problem.to_box([K[node[0]], B[node[1]]])


def _nearest_node(problem: DesignProblem, K, B, seed_theta) -> tuple[int, int]:
    """The grid node nearest ``seed_theta`` in box units (max norm; the first on ties)."""
    seed_x = problem.to_box(seed_theta)
    dist = [
        (float(np.max(np.abs(_node_x(problem, K, B, (i, j)) - seed_x))), (i, j))
        for i in range(len(K))
        for j in range(len(B))
    ]
    return min(dist)[1]


def _solve_batch(probe: ProbeFn, test: continuation.BranchTest, K, B, batch):
    """One batched solve of queued nodes ``(node, guess, predicted floquet_max, fold
    indicator continued from)``, warm from their guesses, with the branch test."""
    theta = np.array([[K[i], B[j]] for (i, j), *_ in batch])
    guesses = np.array([gz for _, gz, _, _ in batch])
    pr = probe(theta, guesses, np.zeros(len(batch), bool))
    det = pr.extra.get("fold_indicator", np.full(len(batch), np.nan))
    same, why = continuation.same_branch(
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
    if verdict != ACCEPTED:
        nodes.reason[node] = verdict
        return False
    nodes.reason[node] = "converged"
    nodes.on_branch[node] = True
    return True


def _continuations(problem, K, B, nodes: _Nodes, node, pr: Probe, m: int, det, pending, tried):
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
        if nodes.reason[a, b] == UNSTABLE or ((a, b), (i, j)) in tried:
            continue
        tried.add(((a, b), (i, j)))
        pending.add((a, b))
        dx = _node_x(problem, K, B, (a, b)) - _node_x(problem, K, B, (i, j))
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
) -> GridResult:
    """The stable gait branch through ``seed_theta`` (its fixed point ``seed_z``) on an
    ``n_K x n_B`` grid, by continuation: the grid node nearest the seed is solved from
    ``seed_z``, then every node from a solved neighbour's fixed point, predicted along its
    implicit tangent, wave by wave in batches of ``batch_size``. A node is on the branch
    when its gait converges, is stable and passes the optimiser's branch-jump tests;
    only such nodes are continued from, and a node that failed from one neighbour (but
    not as unstable) is tried again from each other neighbour that reaches the branch.
    The speed map that the optimiser sees."""
    K, B = grid_axes(problem, n_K, n_B)
    nodes = _empty_nodes((len(K), len(B)))
    start = _nearest_node(problem, K, B, seed_theta)
    # queue entries: node, guess, predicted floquet and the fold indicator of the node
    # continued from (NaN: no prediction)
    queue = [(start, np.asarray(seed_z, float), np.nan, np.nan)]
    pending = {start}  # nodes in the queue
    tried: set = set()  # (node, neighbour it was continued from)
    test = branch_test(settings)
    while queue:
        batch, queue = queue[:batch_size], queue[batch_size:]
        pr, same, why, det = _solve_batch(probe, test, K, B, batch)
        pending -= {node for node, *_ in batch}
        for m, (node, *_) in enumerate(batch):
            jump = not same[m] and node != start
            if _record_node(nodes, node, pr, m, jump, why[m]):
                queue += _continuations(problem, K, B, nodes, node, pr, m, det[m], pending, tried)
    on = nodes.on_branch
    values = np.where(on[..., None], nodes.values, np.nan)
    return GridResult(
        K=K,
        B=B,
        status=nodes.status,
        reason=nodes.reason,
        speed=values[..., 0],
        floquet_max=values[..., 1],
        max_compression=values[..., 2],
        feasible=on & feasible(problem, nodes.status, values),
        z=np.where(on[..., None], nodes.z, np.nan),
        method="continuation",
    )


def grid_records(grid: GridResult) -> list[dict[str, Any]]:
    """grid.csv or branch_map.csv as records: one row per design of the map."""
    return [
        {
            "K": float(grid.K[i]),
            "B": float(grid.B[j]),
            "status": str(grid.reason[i, j]),
            "speed": float(grid.speed[i, j]),
            "floquet_max": float(grid.floquet_max[i, j]),
            "max_compression": float(grid.max_compression[i, j]),
            "feasible": bool(grid.feasible[i, j]),
        }
        for i in range(len(grid.K))
        for j in range(len(grid.B))
    ]
