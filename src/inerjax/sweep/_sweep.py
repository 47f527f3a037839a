"""Batched sweeps over the spring constant K and the inertance B: continuation along
B, the stability boundary, resumable run folders (the paper's Figs 7-15, and beyond).

A sweep is a grid of designs ``K x B`` (every other ``Params`` field fixed). Along each
K line it follows one branch of periodic gaits, the one that starts at the B = 0 gait
of the paper's branch, by natural-parameter continuation:

- the *anchor* is the gait of the design ``(anchor_K, B = 0)`` (default the paper's
  K = 1500 N/m), solved afresh from the rollout of the paper's initial state;
- each K line reaches its own B = 0 gait by continuation in K from the anchor (steps
  of at most ``max_dK``), then walks up the B grid in order (and from 0 to the grid's
  first B, if that is positive);
- every step predicts the new gait from the last one with the implicit tangent,
  ``z_guess = z* + dz*/dK dK + dz*/dB dB`` (first order, ``dz*/dp = (I - P_z)^-1 P_p``),
  and corrects it by Newton's method (the gait engine, :mod:`inerjax.gait`);
- a step is accepted when Newton converges, ``det(I - P_z)`` keeps its sign (no
  Floquet multiplier crossed +1: the gait did not jump over a fold onto another
  branch) and the correction is small (``jump_tol``). A rejected step is halved and
  retried from the last gait; when the step falls below ``resolution`` (1e-6 kg) the
  branch *ends* there, with the reason. Ends are reported, never hidden: the designs
  beyond an end are rows with the status ``branch ended: <reason>``.

Where ``floquet_max`` crosses 1 between two gaits of a branch, the crossing is located
to ``resolution`` by a safeguarded Newton iteration on ``floquet_max(B) - 1`` (with
its implicit derivative), each trial gait warm-started from the nearer end of the
bracket; the crossing multiplier names the bifurcation (-1: period doubling, a
complex pair: Neimark-Sacker, +1). A branch that stays stable up to a fold loses
stability at the fold (a multiplier reaches +1 there): the fold is then reported as
the stability boundary.

Every solve is a call of the gait engine (:func:`inerjax.gait.solve`: the one
compiled program that every entry point shares, padded, chunked and sharded over the
JAX devices) on the live lines of a chunk of K lines (``chunk``). With a run folder the state
of each chunk is saved after every B column, so a killed sweep rerun with the same
arguments resumes where it stopped and recomputes nothing finished; a folder holding
a sweep with other arguments is refused.

This module holds the driver; ``_spec`` the spec and the grid grammar, ``_lines`` the
state of a chunk of K lines and the continuation along them, ``_files`` the result, the
CSV files and the saved state (:mod:`inerjax.sweep` exports the names a user needs).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from inerjax import runs
from inerjax.results import Result
from inerjax.robot import require_float64

from ._files import (
    SweepResult,
    anchor_path,
    anchor_record,
    assemble,
    check_folder,
    chunk_lines,
    chunk_path,
    has_state,
    load_anchor,
    load_states,
    state_dir,
    write_boundary_csv,
    write_sweep_csv,
)
from ._lines import Chunk, Solver, grid_column, root_solve, solve_anchor, start_lines
from ._spec import SweepSpec, spec_from_record

__all__ = ["load_sweep", "record_result", "run_sweep", "summary"]


def load_sweep(out: str | Path) -> SweepResult:
    """The results stored in a sweep's run folder (complete or not), without solving.

    Args:
        out: the run folder (its config.json and ``state/``).

    Returns:
        The :class:`SweepResult` (SI units; empty ``stats``); the designs of a chunk
        with no saved state yet are pending.

    Raises:
        FileNotFoundError: where ``out`` has no config.json.
        ValueError: where a state file is not one of this sweep.
    """
    out = Path(out)
    config = json.loads((out / "config.json").read_text())
    spec = spec_from_record(config["sweep"])
    return assemble(spec, *load_states(out, spec))


# -- the driver ------------------------------------------------------------------------------

ProgressFn = Callable[[dict[str, Any]], None]


def run_sweep(
    spec: SweepSpec,
    out: str | Path | None = None,
    progress: ProgressFn | None = None,
    config: dict[str, Any] | None = None,
) -> SweepResult:
    """Run (or resume) the sweep ``spec``. Needs float64.

    Args:
        spec: the grid (K [N/m] x B [kg]), the parameters held fixed and the
            continuation's steps.
        out: a run folder that keeps the sweep's state, sweep.csv and boundary.csv,
            updated after every B column of every chunk (a rerun resumes from it); an
            existing folder whose ``"sweep"`` differs from ``spec`` is refused
            (``ValueError``). None: nothing is written.
        progress: called after every column with a dict (``done``, ``total``, ``rate``
            designs/s, ``eta`` s, ``message``).
        config: JSON-able, written to ``out/config.json`` with the spec under the key
            ``"sweep"``, and the result and the run's statistics when it ends.

    Returns:
        The :class:`SweepResult`: every design's status and outputs over the grid, and
        each K line's stability boundary in B.
    """
    require_float64()
    writer = jax.process_index() == 0
    out = None if out is None else Path(out)
    chunks = _open_folder(spec, out, config, writer)
    t0 = time.perf_counter()
    run = _Run(spec, out, writer, chunks, progress)
    done_before = run.report.done()
    for ci in range(len(chunks)):
        run.finish_chunk(ci)
    stats = run.stats(time.perf_counter() - t0, done_before)
    result = run.result(stats)
    if out is not None and writer:
        write_sweep_csv(result, out / "sweep.csv")
        write_boundary_csv(result, out / "boundary.csv")
        record_result(out / "config.json", result)
    return result


def _open_folder(
    spec: SweepSpec, out: Path | None, config: dict[str, Any] | None, writer: bool
) -> list[Chunk | None]:
    """The chunks' states saved in ``out`` (None for a chunk not started), after
    refusing a folder of another run and writing config.json with the spec."""
    if out is None:
        return [None] * len(chunk_lines(spec))
    record = spec.record()
    check_folder(out, record)
    chunks, _, _, _ = load_states(out, spec)
    if writer:
        state_dir(out).mkdir(parents=True, exist_ok=True)
        old = json.loads((out / "config.json").read_text()) if has_state(out) else {}
        cfg = {**old, **(config or {}), "command": "sweep", "sweep": record}
        # Atomic, under a name of this process: other processes may be reading it.
        runs.write_json(out / "config.json", cfg)
    return chunks


class _Run:
    """One call of :func:`run_sweep`: the spec, the run folder (None: nothing is saved),
    the chunks' states, the solver, the progress report, and the anchor gait (solved,
    or loaded from the folder, when a chunk first needs it)."""

    def __init__(self, spec: SweepSpec, out: Path | None, writer: bool, chunks, progress):
        self.spec, self.out, self.writer, self.chunks = spec, out, writer, chunks
        self.lines = chunk_lines(spec)
        self.solver = Solver(spec)
        self.report = _Progress(progress, chunks, self.lines, len(spec.K) * len(spec.B))
        self.anchor_gait: dict[str, np.ndarray] | None = None

    def anchor(self) -> dict[str, np.ndarray]:
        """The anchor gait: loaded from the folder, or solved (and saved) the first time."""
        if self.anchor_gait is None:
            saved = None if self.out is None else load_anchor(self.out)
            if saved is not None:
                self.anchor_gait = saved
            else:
                self.report(
                    "solving the anchor gait (the first solve compiles the batched "
                    "solver: minutes on a small CPU)"
                )
                self.anchor_gait = solve_anchor(self.spec, self.solver)
                if self.out is not None and self.writer:
                    runs.savez(anchor_path(self.out), **self.anchor_gait)
        return self.anchor_gait

    def save(self, ci: int) -> None:
        """Chunk ``ci``'s state and sweep.csv as they stand."""
        if self.out is None or not self.writer:
            return
        self.chunks[ci].save(chunk_path(self.out, ci))
        write_sweep_csv(assemble(self.spec, self.chunks, {}, False, {}), self.out / "sweep.csv")

    def finish_chunk(self, ci: int) -> None:
        """Take chunk ``ci`` from where it stands to its end: the lines onto the grid,
        every B column left, the crossings located; saved after each step."""
        c = self.chunks[ci]
        if c is None:
            c = self.chunks[ci] = Chunk(self.lines[ci], len(self.spec.B))
        if c.next_col < 0:
            start_lines(self.solver, c, self.anchor(), self.spec)
            self.save(ci)
            self.report.column(ci)
        for col in range(c.next_col, len(self.spec.B)):
            grid_column(self.solver, c, col, self.spec)
            self.save(ci)
            self.report.column(ci)
        if not c.boundary_done:
            root_solve(self.solver, c, self.spec)
            c.boundary_done = True
            self.save(ci)

    def stats(self, elapsed: float, done_before: int) -> dict[str, Any]:
        """The run's statistics (config.json's ``runs``)."""
        return {
            "elapsed_s": elapsed,
            "solver_calls": self.solver.calls,
            "designs_solved": self.solver.designs,
            "batch_size": self.solver.size,
            "devices": len(self.solver.devices),
            "designs_computed_this_run": self.report.total - done_before,
        }

    def result(self, stats: dict[str, Any]) -> SweepResult:
        """The complete result, with the anchor's record and ``stats``."""
        anchor = self.anchor_gait
        if anchor is None and self.out is not None:
            anchor = load_anchor(self.out)  # a resumed run that did not need it
        return assemble(self.spec, self.chunks, anchor_record(anchor), True, stats)


def summary(result: SweepResult) -> dict[str, Any]:
    """The sweep's result in brief.

    Args:
        result: the :class:`SweepResult`.

    Returns:
        A JSON-able dict: ``designs``, ``converged`` and ``stable`` (counts), the
        ``anchor``, the ``boundary`` rows (SI units) and the run's ``stats``.
    """
    on = result.status == Result.CONVERGED.message
    return {
        "designs": int(result.status.size),
        "converged": int(on.sum()),
        "stable": int(np.asarray(result.values["stable"]).sum()),
        "anchor": result.anchor,
        "boundary": result.boundary,
        "stats": result.stats,
    }


def record_result(path: Path, result: SweepResult) -> None:
    """config.json gets the result (the boundary is in boundary.csv) and one entry in
    ``runs`` per invocation: a resumed sweep keeps the timings of the earlier runs."""
    config = json.loads(path.read_text())
    config["result"] = {k: v for k, v in summary(result).items() if k != "boundary"}
    config.setdefault("runs", []).append(result.stats)
    runs.write_json(path, config)


class _Progress:
    """Designs done, rate and time left, reported through the user's callback. The
    rate is measured from the first column finished in this run, so that the
    compilation before it does not count."""

    def __init__(self, callback: ProgressFn | None, chunks, lines, total: int):
        self.callback, self.chunks, self.lines, self.total = callback, chunks, lines, total
        self.t0 = time.perf_counter()
        self.first: tuple[float, int] | None = None

    def done(self) -> int:
        return sum(
            (0 if c is None else max(c.next_col, 0)) * len(k)
            for c, k in zip(self.chunks, self.lines)
        )

    def __call__(self, message: str, column: bool = False) -> None:
        if self.callback is None:
            return
        now, done = time.perf_counter(), self.done()
        rate = eta = float("nan")
        if self.first is None:
            if column:
                self.first = (now, done)
        elif done > self.first[1] and now > self.first[0]:
            rate = (done - self.first[1]) / (now - self.first[0])
            eta = (self.total - done) / rate
        self.callback(
            {
                "done": done,
                "total": self.total,
                "rate": rate,
                "eta": eta,
                "elapsed": now - self.t0,
                "message": message,
            }
        )

    def column(self, ci: int) -> None:
        c = self.chunks[ci]
        cols = max(c.next_col, 0)
        nB = c.a["grid_status"].shape[1]
        self(f"chunk {ci + 1}/{len(self.lines)}, B column {cols}/{nB}", column=True)
