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
  and corrects it by Newton's method (the gait engine, :mod:`inerjax.engine`);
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

Every solve is a call of the gait engine (:func:`inerjax.engine.solve`: the one
compiled program that every entry point shares, padded, chunked and sharded over the
JAX devices) on the live lines of a chunk of K lines (``chunk``). With a run folder the state
of each chunk is saved after every B column, so a killed sweep rerun with the same
arguments resumes where it stopped and recomputes nothing finished; a folder holding
a sweep with other arguments is refused.

This module holds the spec and the driver; :mod:`inerjax.sweep_lines` the state of a
chunk of K lines and the continuation along them, :mod:`inerjax.sweep_files` the
result, the CSV files and the saved state. The names of the latter that a user needs
(the column tables, :class:`SweepResult`, the CSV writers and reader) are re-exported
here.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from inerjax import rundir
from inerjax.gait import NewtonOptions
from inerjax.params import PAPER_VALUES, PARAM_FIELDS, Params, Settings, require_float64
from inerjax.sweep_files import (
    BOUNDARY_COLUMNS,
    COMPLEX_COLUMNS,
    SWEEP_COLUMNS,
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
    read_csv,
    state_dir,
    write_boundary_csv,
    write_sweep_csv,
)
from inerjax.sweep_lines import Chunk, Solver, grid_column, root_solve, solve_anchor, start_lines

__all__ = [
    "SWEEP_COLUMNS",
    "BOUNDARY_COLUMNS",
    "COMPLEX_COLUMNS",
    "SweepSpec",
    "SweepResult",
    "parse_grid",
    "run_sweep",
    "load_sweep",
    "spec_from_record",
    "write_sweep_csv",
    "write_boundary_csv",
    "read_csv",
]


# -- grids -------------------------------------------------------------------------------


def parse_grid(tokens: str | Sequence[str | float], name: str = "value") -> np.ndarray:
    """Grid values from tokens, each a number or ``START:STOP:N`` (N evenly spaced
    values from START to STOP inclusive; N = 1 gives START). Raises ``ValueError``
    with a readable message for N < 1, STOP < START, or a malformed token."""
    if isinstance(tokens, str | float | int):
        tokens = [tokens]
    values: list[float] = []
    for token in tokens:
        if isinstance(token, str) and ":" in token:
            parts = token.split(":")
            if len(parts) != 3:
                raise ValueError(f"{name} range {token!r} must be START:STOP:N")
            try:
                start, stop = float(parts[0]), float(parts[1])
            except ValueError:
                raise ValueError(
                    f"{name} range {token!r}: START and STOP must be numbers"
                ) from None
            try:
                n = int(parts[2])
            except ValueError:
                raise ValueError(f"{name} range {token!r}: N must be an integer") from None
            if n < 1:
                raise ValueError(f"{name} range {token!r}: N must be >= 1, got {n}")
            if not (math.isfinite(start) and math.isfinite(stop)):
                raise ValueError(f"{name} range {token!r}: START and STOP must be finite")
            if stop < start:
                raise ValueError(f"{name} range {token!r}: STOP ({stop:g}) < START ({start:g})")
            if n > 1 and stop == start:
                raise ValueError(f"{name} range {token!r}: STOP = START with N = {n} > 1")
            values.extend(np.linspace(start, stop, n).tolist() if n > 1 else [start])
        else:
            try:
                values.append(float(token))
            except ValueError:
                raise ValueError(
                    f"{name} value {token!r} is neither a number nor START:STOP:N"
                ) from None
    return np.asarray(values, dtype=float)


#: Newton settings of a sweep: from a predicted guess a gait converges in 3-6
#: iterations, so a step that needs more than 20 is rejected (and halved) early.
SWEEP_NEWTON = NewtonOptions(max_iterations=20)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What a sweep computes; two sweeps with equal specs give equal results.

    ``K`` [N/m] and ``B`` [kg] are the grid (any order of distinct K; B strictly
    increasing, the continuation's order); ``params`` the other ``Params`` fields
    (defaults the paper's). ``anchor_K``: the K of the B = 0 design whose gait starts
    the branch. ``max_dK`` [N/m] and ``max_dB`` [kg] bound a continuation step
    (``max_dB`` defaults to the grid spacing); ``resolution`` [kg] is how precisely
    branch ends and stability boundaries are located; ``jump_tol`` the largest Newton
    correction ``max |z - z_guess|`` accepted as the same branch; ``chunk`` the
    number of K lines solved together (one compiled batch).
    """

    K: tuple[float, ...]
    B: tuple[float, ...]
    params: tuple[tuple[str, float], ...] = ()
    anchor_K: float = PAPER_VALUES["K"]
    max_dK: float = 10.0
    max_dB: float | None = None
    resolution: float = 1e-6
    jump_tol: float = 0.05
    chunk: int = 32
    settings: Settings = Settings()
    options: NewtonOptions = SWEEP_NEWTON

    def __post_init__(self):
        K = parse_grid(list(self.K), "K") if not isinstance(self.K, np.ndarray) else self.K
        B = parse_grid(list(self.B), "B") if not isinstance(self.B, np.ndarray) else self.B
        K, B = np.asarray(K, float).ravel(), np.asarray(B, float).ravel()
        if K.size < 1 or B.size < 1:
            raise ValueError("the grid needs at least one K and one B value")
        if not np.all(np.isfinite(K)) or not np.all(K > 0):
            raise ValueError(f"K must be finite and > 0, got {K.tolist()}")
        if len(set(K.tolist())) != K.size:
            raise ValueError(f"K values must be distinct, got {K.tolist()}")
        if not np.all(np.isfinite(B)):
            raise ValueError(f"B must be finite, got {B.tolist()}")
        if np.any(B < 0):
            raise ValueError(f"B must be >= 0 (an inertance), got {B.min():g}")
        if B.size > 1 and not np.all(np.diff(B) > 0):
            raise ValueError("B values must be strictly increasing (the continuation's order)")
        params = dict(self.params)
        bad = [n for n in params if n not in PARAM_FIELDS or n in ("K", "B")]
        if bad:
            raise ValueError(
                f"params {bad}: give K and B as the grid; other fields: {PARAM_FIELDS}"
            )
        Params(**params)  # validates the values
        if not (self.anchor_K > 0 and math.isfinite(self.anchor_K)):
            raise ValueError(f"anchor_K must be finite and > 0, got {self.anchor_K}")
        for f in ("max_dK", "resolution", "jump_tol"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{f} must be finite and > 0, got {v}")
        if self.max_dB is not None and not (math.isfinite(self.max_dB) and self.max_dB > 0):
            raise ValueError(f"max_dB must be finite and > 0, got {self.max_dB}")
        if int(self.chunk) < 1:
            raise ValueError(f"chunk must be >= 1, got {self.chunk}")
        object.__setattr__(self, "K", tuple(float(k) for k in K))
        object.__setattr__(self, "B", tuple(float(b) for b in B))
        object.__setattr__(self, "params", tuple(sorted((n, float(v)) for n, v in params.items())))
        object.__setattr__(self, "chunk", int(self.chunk))

    @property
    def step_B(self) -> float:
        """The largest continuation step in B [kg]."""
        if self.max_dB is not None:
            return float(self.max_dB)
        if len(self.B) > 1:
            return float(np.min(np.diff(self.B)))
        return 1e-4

    @property
    def base(self) -> Params:
        return Params(**dict(self.params))

    def record(self) -> dict[str, Any]:
        """The spec as JSON-able data: what config.json stores and resume compares."""
        return {
            "K": list(self.K),
            "B": list(self.B),
            "params": {
                n: float(getattr(self.base, n)) for n in PARAM_FIELDS if n not in ("K", "B")
            },
            "anchor_K": self.anchor_K,
            "max_dK": self.max_dK,
            "max_dB": self.step_B,
            "resolution": self.resolution,
            "jump_tol": self.jump_tol,
            "chunk": self.chunk,
            "settings": dataclasses.asdict(self.settings),
            "options": self.options._asdict(),
        }


def spec_from_record(r: dict[str, Any]) -> SweepSpec:
    """The SweepSpec of ``SweepSpec.record()``."""
    return SweepSpec(
        K=tuple(r["K"]),
        B=tuple(r["B"]),
        params=tuple((n, v) for n, v in r["params"].items() if v != PAPER_VALUES[n]),
        anchor_K=r["anchor_K"],
        max_dK=r["max_dK"],
        max_dB=r["max_dB"],
        resolution=r["resolution"],
        jump_tol=r["jump_tol"],
        chunk=r["chunk"],
        settings=Settings(**r["settings"]),
        options=NewtonOptions(**r["options"]),
    )


def load_sweep(out: str | Path) -> SweepResult:
    """The results stored in a sweep's run folder (complete or not), without solving."""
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
    """Run (or resume) the sweep ``spec``; with ``out`` keep its state, sweep.csv and
    boundary.csv in that folder, updated after every B column of every chunk.

    ``config`` (JSON-able) is written to ``out/config.json`` with the spec under the
    key ``"sweep"``, and the result and the run's statistics when it ends (run_sweep is
    that file's one writer); an existing folder whose ``"sweep"`` differs is refused
    (``ValueError``). ``progress`` is called with a dict (``done``, ``total``,
    ``rate`` designs/s, ``eta`` s, ``message``) after every column. Needs float64.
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
        rundir.write_json(out / "config.json", cfg)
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
                    rundir.savez(anchor_path(self.out), **self.anchor_gait)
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
    """The sweep's result in brief: designs, converged and stable counts, the anchor,
    the boundary rows and the run's statistics."""
    on = result.status == "converged"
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
    rundir.write_json(path, config)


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
