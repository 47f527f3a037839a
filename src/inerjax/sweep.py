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
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from inerjax import continuation, engine, rundir
from inerjax import gait as gait_mod
from inerjax.gait import NewtonOptions
from inerjax.params import (
    PAPER_VALUES,
    PARAM_FIELDS,
    Params,
    Settings,
    batch_params,
    require_float64,
)

__all__ = [
    "SWEEP_COLUMNS",
    "BOUNDARY_COLUMNS",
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

#: Columns of sweep.csv, one row a design (SI units; derivatives implicit).
SWEEP_COLUMNS = {
    "K": "N/m",
    "B": "kg",
    "status": "text",
    "speed": "m/s",
    "step_length": "m",
    "step_time": "s",
    "stance_time": "s",
    "flight_time": "s",
    "max_compression": "m",
    "floquet_max": "1",
    "stable": "bool",
    "dspeed_dK": "(m/s)/(N/m)",
    "dspeed_dB": "(m/s)/kg",
    "dfloquet_max_dB": "1/kg",
    "floquet_dominant_re": "1",
    "floquet_dominant_im": "1",
    "residual": "rad, m, rad/s, m/s",
    "iterations": "1",
    "z_th1": "rad",
    "z_th2": "rad",
    "z_l1": "m",
    "z_th1dot": "rad/s",
    "z_th2dot": "rad/s",
    "z_l1dot": "m/s",
}

#: Columns of boundary.csv, one row a K line.
BOUNDARY_COLUMNS = {
    "K": "N/m",
    "stable_at_first_B": "bool",
    "B_boundary": "kg",
    "B_boundary_error": "kg",
    "boundary_kind": "text",
    "boundary_change": "text",
    "boundary_multiplier_re": "1",
    "boundary_multiplier_im": "1",
    "speed_at_boundary": "m/s",
    "crossings": "1",
    "other_crossings_B": "kg",
    "branch_end_B": "kg",
    "branch_failed_B": "kg",
    "branch_end_reason": "text",
    "end_multiplier_nearest_1_re": "1",
    "end_multiplier_nearest_1_im": "1",
}

_Z_NAMES = ("th1", "th2", "l1", "th1dot", "th2dot", "l1dot")

#: The complex multipliers of SweepResult (``values`` and ``boundary`` rows), each
#: written as two float columns ``<name>_re`` and ``<name>_im`` (every digit kept).
COMPLEX_COLUMNS = ("floquet_dominant", "boundary_multiplier", "end_multiplier_nearest_1")

_OUTPUTS = gait_mod.GAIT_OUTPUTS  # speed, step_length, step_time, stance/flight, compression
_MAX_CROSSINGS = 4
_STATE_VERSION = 1
_PENDING = "pending"
_CONVERGED = "converged"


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


# -- the solve: the engine's program, with the tangents in (K, B) ----------------------


class _Solver:
    """Solves a batch of designs (K, B) from guesses (or afresh) with the engine's one
    compiled program (:func:`inerjax.engine.solve`: padded, chunked and sharded over the
    devices). ``calls`` counts the program's calls, ``designs`` the designs solved."""

    def __init__(self, spec: SweepSpec):
        self.spec = spec
        self.devices = jax.devices()
        self.size = engine.programs(engine.DEFAULT_NAMES, spec.settings).size
        self.calls = 0
        self.designs = 0

    def __call__(self, K: np.ndarray, B: np.ndarray, guess, fresh=None) -> dict[str, np.ndarray]:
        n = K.shape[0]
        p = batch_params(self.spec.base, K=K, B=B)
        sol = engine.solve(p, guess, fresh, settings=self.spec.settings, options=self.spec.options)
        self.calls += -(-n // self.size)
        self.designs += n
        host = dict(sol.gait._asdict())
        host["dz"] = sol.dz
        host["dspeed"] = sol.doutputs[:, engine.DERIVATIVE_OUTPUTS.index("speed")]
        host["dfloquet_max"] = sol.doutputs[:, engine.DERIVATIVE_OUTPUTS.index("floquet_max")]
        fl = host["floquet"]
        host["det"] = continuation.fold_indicator(fl)
        host["dominant"] = continuation.dominant(fl)
        return host


# -- the state of a chunk of K lines ------------------------------------------------------

# Per-line arrays saved in a chunk's state file; "cur_*" is the last accepted gait.
_CUR_FIELDS = {
    "status": ((), np.int32),
    "speed": ((), float),
    "step_length": ((), float),
    "step_time": ((), float),
    "stance_time": ((), float),
    "flight_time": ((), float),
    "max_compression": ((), float),
    "floquet_max": ((), float),
    "residual": ((), float),
    "iterations": ((), np.int32),
    "z": ((6,), float),
    "dz": ((6, 2), float),
    "dspeed": ((2,), float),
    "dfloquet_max": ((2,), float),
    "floquet": ((6,), complex),
    "dominant": ((), complex),
    "det": ((), float),
}
# Per-design results on the grid, (lines, nB, ...).
_GRID_FIELDS = {k: v for k, v in _CUR_FIELDS.items() if k not in ("dz", "status")}


class _Chunk:
    """The continuation state and results of a chunk of K lines (NumPy arrays)."""

    def __init__(self, K: np.ndarray, nB: int):
        n = K.shape[0]
        self.a: dict[str, np.ndarray] = {"line_K": K.astype(float)}
        a = self.a
        a["K"] = np.full(n, np.nan)  # (K, B) of the last accepted gait
        a["B"] = np.full(n, np.nan)
        for name, (shape, dtype) in _CUR_FIELDS.items():
            fill = 0 if np.dtype(dtype).kind == "i" else np.nan
            a["cur_" + name] = np.full((n, *shape), fill, dtype)
        a["alive"] = np.zeros(n, bool)
        a["reason"] = np.full(n, "", dtype="<U400")
        a["fail_K"] = np.full(n, np.nan)
        a["fail_B"] = np.full(n, np.nan)
        for name, (shape, dtype) in _GRID_FIELDS.items():
            fill = 0 if np.dtype(dtype).kind == "i" else np.nan
            a["grid_" + name] = np.full((n, nB, *shape), fill, dtype)
        a["grid_status"] = np.full((n, nB), _PENDING, dtype="<U400")
        m = _MAX_CROSSINGS
        a["cross_n"] = np.zeros(n, np.int32)
        a["cross_B"] = np.full((n, m, 2), np.nan)  # bracket ends
        a["cross_f"] = np.full((n, m, 2), np.nan)  # floquet_max - 1 there
        a["cross_df"] = np.full((n, m, 2), np.nan)  # its derivative in B
        a["cross_z"] = np.full((n, m, 2, 6), np.nan)
        a["cross_dz"] = np.full((n, m, 2, 6), np.nan)  # dz*/dB
        a["root_B"] = np.full((n, m), np.nan)
        a["root_err"] = np.full((n, m), np.nan)
        a["root_dominant"] = np.full((n, m), np.nan, complex)
        a["root_speed"] = np.full((n, m), np.nan)
        a["root_z"] = np.full((n, m, 6), np.nan)  # the gait at the located crossing
        a["next_col"] = np.array(-1)  # -1: the lines have not reached the grid yet
        a["boundary_done"] = np.array(False)

    @property
    def n(self) -> int:
        return self.a["line_K"].shape[0]

    def accept(self, mask: np.ndarray, K, B, sol: dict[str, np.ndarray]) -> None:
        a = self.a
        a["K"] = np.where(mask, K, a["K"])
        a["B"] = np.where(mask, B, a["B"])
        for name in _CUR_FIELDS:
            m = mask.reshape((-1,) + (1,) * (sol[name].ndim - 1))
            a["cur_" + name] = np.where(m, sol[name], a["cur_" + name]).astype(
                a["cur_" + name].dtype
            )

    def end(self, mask: np.ndarray, reasons: np.ndarray, K, B) -> None:
        a = self.a
        a["alive"] = a["alive"] & ~mask
        a["reason"] = np.where(mask, reasons, a["reason"])
        a["fail_K"] = np.where(mask, K, a["fail_K"])
        a["fail_B"] = np.where(mask, B, a["fail_B"])

    def save(self, path: Path) -> None:
        rundir.savez(path, state_version=np.array(_STATE_VERSION), **self.a)

    @classmethod
    def load(cls, path: Path, K: np.ndarray, nB: int) -> _Chunk:
        c = cls(K, nB)
        with np.load(path, allow_pickle=False) as f:
            if int(f["state_version"]) != _STATE_VERSION or f["line_K"].shape != K.shape:
                raise ValueError(f"{path}: not a state file of this sweep")
            for k in c.a:
                if k in f.files:  # a key added later keeps its default
                    c.a[k] = f[k]
        return c


# -- continuation -------------------------------------------------------------------------


def _walk(solve: _Solver, c: _Chunk, K_t, B_t, spec: SweepSpec, track: bool) -> None:
    """Move every live line of ``c`` from its last gait to (K_t, B_t) by the
    continuation's predictor-corrector steps (:func:`inerjax.continuation.walk`); a
    line whose step falls below the resolution ends there, with the reason."""
    a = c.a

    def accept(ok, theta, sol):
        if track:
            _track_crossings(c, ok, theta[:, 1], sol)
        c.accept(ok, theta[:, 0], theta[:, 1], sol)

    def end(mask, reasons, theta):
        c.end(mask, reasons, theta[:, 0], theta[:, 1])

    continuation.walk(
        lambda theta, guess: solve(theta[:, 0], theta[:, 1], guess),
        np.stack([a["K"], a["B"]], axis=1),
        np.stack([np.broadcast_to(K_t, c.n), np.broadcast_to(B_t, c.n)], axis=1),
        a["cur_z"],
        a["cur_dz"],
        a["cur_det"],
        a["alive"],
        max_step=np.array([spec.max_dK, spec.step_B]),
        # the resolution in K units: the same fraction of a step as in B
        resolution=np.array([spec.resolution * spec.max_dK / spec.step_B, spec.resolution]),
        test=continuation.BranchTest(jump_tol=spec.jump_tol),
        accept=accept,
        end=end,
    )


def _track_crossings(c: _Chunk, ok: np.ndarray, B_new, sol) -> None:
    a = c.a
    f_old = a["cur_floquet_max"] - 1.0
    f_new = sol["floquet_max"] - 1.0
    crossed = ok & (f_old * f_new < 0)
    for i in np.flatnonzero(crossed):
        j = int(a["cross_n"][i])
        if j >= _MAX_CROSSINGS:
            continue
        a["cross_n"][i] = j + 1
        a["cross_B"][i, j] = (a["B"][i], B_new[i])
        a["cross_f"][i, j] = (f_old[i], f_new[i])
        a["cross_df"][i, j] = (a["cur_dfloquet_max"][i, 1], sol["dfloquet_max"][i, 1])
        a["cross_z"][i, j] = (a["cur_z"][i], sol["z"][i])
        a["cross_dz"][i, j] = (a["cur_dz"][i, :, 1], sol["dz"][i, :, 1])


def _record_column(c: _Chunk, col: int) -> None:
    a = c.a
    alive = a["alive"]
    for name in _GRID_FIELDS:
        a["grid_" + name][:, col] = np.where(
            alive.reshape((-1,) + (1,) * (a["cur_" + name].ndim - 1)),
            a["cur_" + name],
            np.nan if a["grid_" + name].dtype.kind in "fc" else 0,
        )
    ended = np.char.add("branch ended: ", a["reason"])
    a["grid_status"][:, col] = np.where(alive, _CONVERGED, ended)


def _start_lines(solve: _Solver, c: _Chunk, anchor: dict[str, np.ndarray], spec: SweepSpec):
    """From the anchor gait to each line's (K, B[0]): continuation in K at B = 0,
    then in B up to the grid's first value."""
    a = c.a
    if int(anchor["status"]) != gait_mod.CONVERGED:
        reason = (
            f"no branch: the anchor design (K = {spec.anchor_K:g}, B = 0) has no gait "
            f"({gait_mod.status_name(anchor['status'], anchor['step_status'])})"
        )
        a["reason"][:] = reason
        a["grid_status"][:] = reason
        a["next_col"] = np.array(len(spec.B))
        return
    sol = {k: np.repeat(np.asarray(anchor[k])[None], c.n, axis=0) for k in anchor}
    a["alive"][:] = True
    c.accept(a["alive"], np.full(c.n, spec.anchor_K), np.zeros(c.n), sol)
    _walk(solve, c, a["line_K"], np.zeros(c.n), spec, track=False)
    walked = a["alive"].copy()
    a["reason"] = np.where(
        a["alive"],
        a["reason"],
        np.char.add(
            f"no branch: the B = 0 continuation in K from the anchor (K = {spec.anchor_K:g}) "
            "ended near K = ",
            np.char.add(np.char.mod("%.6g", a["fail_K"]), np.char.add(": ", a["reason"])),
        ),
    )
    B0 = spec.B[0]
    if B0 > 0:
        _walk(solve, c, a["line_K"], np.full(c.n, B0), spec, track=False)
        before = walked & ~a["alive"]
        a["reason"] = np.where(
            before,
            np.char.add(
                "no branch on the grid: it ended near B = ",
                np.char.add(np.char.mod("%.7g", a["fail_B"]), np.char.add(": ", a["reason"])),
            ),
            a["reason"],
        )
    _record_column(c, 0)
    a["grid_status"][:, 0] = np.where(a["alive"], _CONVERGED, a["reason"])
    # Lines that never reached the grid keep their "no branch" reason on every row.
    for col in range(1, len(spec.B)):
        a["grid_status"][:, col] = np.where(a["alive"], _PENDING, a["reason"])
    a["next_col"] = np.array(1)


def _grid_column(solve: _Solver, c: _Chunk, col: int, spec: SweepSpec) -> None:
    a = c.a
    was_alive = a["alive"].copy()
    _walk(solve, c, a["line_K"], np.full(c.n, spec.B[col]), spec, track=True)
    _record_column(c, col)
    # Lines that ended before the grid keep their own status.
    a["grid_status"][:, col] = np.where(
        was_alive | a["alive"], a["grid_status"][:, col], a["grid_status"][:, col - 1]
    )
    a["next_col"] = np.array(col + 1)


def _root_solve(solve: _Solver, c: _Chunk, spec: SweepSpec) -> None:
    """Locate every recorded crossing of floquet_max = 1 along B to ``spec.resolution``
    (:func:`inerjax.continuation.locate_crossings`), all crossings of the chunk in one
    batch per iteration."""
    a = c.a
    pairs = [(i, j) for i in range(c.n) for j in range(int(a["cross_n"][i]))]
    if not pairs:
        return
    idx = tuple(np.array(x) for x in zip(*pairs))
    K = a["line_K"][idx[0]]

    def solve_B(B, guess):
        sol = solve(K, B, guess)
        return {**sol, "dfloquet_dt": sol["dfloquet_max"][:, 1], "dz_dt": sol["dz"][:, :, 1]}

    found = continuation.locate_crossings(
        solve_B, a["cross_B"][idx], a["cross_f"][idx], a["cross_df"][idx],
        a["cross_z"][idx], a["cross_dz"][idx], spec.resolution,
    )  # fmt: skip
    for k, (i, j) in enumerate(pairs):
        a["root_B"][i, j] = found.root[k]
        a["root_err"][i, j] = found.error[k]
        a["root_dominant"][i, j] = found.dominant[k]
        a["root_speed"][i, j] = found.speed[k]
        a["root_z"][i, j] = found.z[k]


def _anchor(spec: SweepSpec, solve: _Solver) -> dict[str, np.ndarray]:
    # Solved afresh, as find_gait solves it: the rollout of the paper's initial state.
    sol = solve(np.array([spec.anchor_K]), np.array([0.0]), None, np.array([True]))
    return {k: v[0] for k, v in sol.items()}


# -- results -------------------------------------------------------------------------------


class SweepResult(NamedTuple):
    """A sweep's results: ``values[name]`` has shape (len(K), len(B)) for every
    column of ``SWEEP_COLUMNS`` but K, B, status (``status`` is its own (nK, nB)
    array of text; ``values["z"]`` and ``values["floquet"]`` have a trailing axis of
    6); ``boundary`` one dict a K line with the ``BOUNDARY_COLUMNS`` ("" where not
    applicable) and, where a boundary was found, ``z_at_boundary``: the gait there, a
    guess for :func:`inerjax.gait.find_gait`. ``stats``: solver calls, time, devices."""

    spec: SweepSpec
    K: np.ndarray
    B: np.ndarray
    status: np.ndarray
    values: dict[str, np.ndarray]
    boundary: list[dict[str, Any]]
    anchor: dict[str, Any]
    complete: bool
    stats: dict[str, Any]


def _boundary_rows(c: _Chunk, spec: SweepSpec) -> list[dict[str, Any]]:
    a = c.a
    rows = []
    for i in range(c.n):
        on_branch = a["grid_status"][i] == _CONVERGED
        row: dict[str, Any] = dict.fromkeys(_complex_merged(BOUNDARY_COLUMNS), "")
        row["K"] = float(a["line_K"][i])
        row["crossings"] = int(a["cross_n"][i])
        if on_branch[0]:
            row["stable_at_first_B"] = bool(a["grid_floquet_max"][i, 0] < 1.0)
        if not on_branch.any():
            row["boundary_kind"] = "no branch"
            row["branch_end_reason"] = str(a["grid_status"][i, 0])
            rows.append(row)
            continue
        ended = not on_branch[-1]
        fold = False
        if ended:
            fold, near1 = continuation.is_fold(a["cur_floquet"][i])
            row["branch_end_B"] = float(a["B"][i])
            row["branch_failed_B"] = float(a["fail_B"][i])
            reason = str(a["reason"][i])
            row["branch_end_reason"] = f"fold ({reason} beyond it)" if fold else reason
            row["end_multiplier_nearest_1"] = complex(near1)
        else:
            row["branch_end_reason"] = "none: the branch reaches the last B of the grid"
        n_cross = int(a["cross_n"][i])
        if n_cross:
            row["B_boundary"] = float(a["root_B"][i, 0])
            row["B_boundary_error"] = float(a["root_err"][i, 0])
            row["boundary_kind"] = continuation.bifurcation_kind(a["root_dominant"][i, 0])
            lost = a["cross_f"][i, 0, 0] < 0
            row["boundary_change"] = "loses stability" if lost else "gains stability"
            row["boundary_multiplier"] = complex(a["root_dominant"][i, 0])
            row["speed_at_boundary"] = float(a["root_speed"][i, 0])
            row["z_at_boundary"] = [float(x) for x in a["root_z"][i, 0]]
            row["other_crossings_B"] = ";".join(
                f"{float(b):.9g}" for b in a["root_B"][i, 1:n_cross]
            )
        elif fold and a["cur_floquet_max"][i] < 1.0:
            # A branch stable up to a fold loses stability there (a multiplier at +1).
            row["B_boundary"] = float(a["B"][i])
            row["B_boundary_error"] = float(abs(a["fail_B"][i] - a["B"][i]))
            row["boundary_kind"] = "fold (multiplier +1, the branch ends)"
            row["boundary_change"] = "loses stability"
            row["boundary_multiplier"] = row["end_multiplier_nearest_1"]
            row["speed_at_boundary"] = float(a["cur_speed"][i])
            row["z_at_boundary"] = [float(x) for x in a["cur_z"][i]]
        else:
            row["boundary_kind"] = "none on the branch" if ended else "none in the grid"
        rows.append(row)
    return rows


def _assemble(spec: SweepSpec, chunks: list[_Chunk | None], anchor, complete, stats):
    nK, nB = len(spec.K), len(spec.B)
    status = np.full((nK, nB), _PENDING, dtype=object)
    shapes = {name: shape for name, (shape, _) in _GRID_FIELDS.items()}
    grid = {
        name: np.full(
            (nK, nB, *shape), np.nan, complex if name in ("floquet", "dominant") else float
        )
        for name, shape in shapes.items()
    }
    boundary: list[dict[str, Any]] = []
    for ci, c in enumerate(chunks):
        lines = slice(ci * spec.chunk, min((ci + 1) * spec.chunk, nK))
        if c is None:
            boundary.extend({"K": k} for k in spec.K[lines])
            continue
        status[lines] = c.a["grid_status"]
        for name in grid:
            grid[name][lines] = c.a["grid_" + name]
        boundary.extend(
            _boundary_rows(c, spec)
            if bool(c.a["boundary_done"])
            else [{"K": float(k)} for k in c.a["line_K"]]
        )
    on = status == _CONVERGED
    values = {
        "speed": grid["speed"],
        "step_length": grid["step_length"],
        "step_time": grid["step_time"],
        "stance_time": grid["stance_time"],
        "flight_time": grid["flight_time"],
        "max_compression": grid["max_compression"],
        "floquet_max": grid["floquet_max"],
        "stable": on & (grid["floquet_max"] < 1.0),
        "dspeed_dK": grid["dspeed"][..., 0],
        "dspeed_dB": grid["dspeed"][..., 1],
        "dfloquet_max_dB": grid["dfloquet_max"][..., 1],
        "floquet_dominant": grid["dominant"],
        "residual": grid["residual"],
        "iterations": grid["iterations"],
        "z": grid["z"],
        "floquet": grid["floquet"],
    }
    return SweepResult(
        spec, np.asarray(spec.K), np.asarray(spec.B), status, values, boundary, anchor,
        complete, stats,
    )  # fmt: skip


# -- files -----------------------------------------------------------------------------------


def _fmt(v: Any) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, bool | np.bool_):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    return repr(float(v))


def _complex_merged(columns) -> list[str]:
    """The column names with each ``<name>_re``, ``<name>_im`` pair as one ``<name>``."""
    names: list[str] = []
    for c in columns:
        name = c.removesuffix("_re").removesuffix("_im")
        if name not in COMPLEX_COLUMNS:
            names.append(c)
        elif name not in names:
            names.append(name)
    return names


def _cells(name: str, v) -> list:
    """A row's value as its CSV cells: a complex multiplier as two floats (two empty
    cells where there is none)."""
    if name not in COMPLEX_COLUMNS:
        return [v]
    return ["", ""] if v == "" else [complex(v).real, complex(v).imag]


def write_sweep_csv(result: SweepResult, path: str | Path) -> Path:
    """sweep.csv: one row a computed design (pending ones are left out)."""
    v = result.values

    def rows():
        for i, K in enumerate(result.K):
            for j, B in enumerate(result.B):
                status = result.status[i, j]
                if status == _PENDING:
                    continue
                dominant = complex(v["floquet_dominant"][i, j])
                it = v["iterations"][i, j]
                row = {"K": K, "B": B, "status": status}
                row.update({c: v[c][i, j] for c in SWEEP_COLUMNS if c in v})
                row.update(floquet_dominant_re=dominant.real, floquet_dominant_im=dominant.imag,
                           iterations=int(it) if np.isfinite(it) else "nan")  # fmt: skip
                row.update({f"z_{n}": x for n, x in zip(_Z_NAMES, v["z"][i, j])})
                row = [row[c] for c in SWEEP_COLUMNS]
                yield [_fmt(x) for x in row]

    return rundir.write_csv(Path(path), list(SWEEP_COLUMNS), rows())


def write_boundary_csv(result: SweepResult, path: str | Path) -> Path:
    """boundary.csv: per K line, the stability boundary and the end of the branch."""
    names = _complex_merged(BOUNDARY_COLUMNS)
    rows = (
        [_fmt(x) for c in names for x in _cells(c, row.get(c, ""))] for row in result.boundary
    )
    return rundir.write_csv(Path(path), list(BOUNDARY_COLUMNS), rows)


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """The rows of a CSV written by a sweep, as dicts of strings."""
    import csv

    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


def _state_dir(out: Path) -> Path:
    return out / "state"


def _has_state(out: Path) -> bool:
    return (out / "config.json").exists() and _state_dir(out).exists()


def _check_folder(out: Path, record: dict[str, Any]) -> None:
    """Refuse a folder that holds another run or a sweep with other arguments."""
    config = out / "config.json"
    if not config.exists():
        if _state_dir(out).exists() and any(_state_dir(out).iterdir()):
            raise ValueError(f"{out} holds sweep state but no config.json: use another --out")
        return
    try:
        old = json.loads(config.read_text())
    except json.JSONDecodeError:
        raise ValueError(f"{config} is not readable JSON: use another --out") from None
    if old.get("command") != "sweep" or "sweep" not in old:
        raise ValueError(
            f"{out} holds a '{old.get('command', 'unknown')}' run, not a sweep: use another --out"
        )
    if old["sweep"] != json.loads(json.dumps(record)):
        diff = sorted(k for k in set(old["sweep"]) | set(record)
                      if old["sweep"].get(k) != json.loads(json.dumps(record)).get(k))  # fmt: skip
        raise ValueError(
            f"{out} holds a sweep with other arguments (they differ in: {', '.join(diff)}); "
            "rerun with the same arguments to resume it, or use another --out"
        )


def load_sweep(out: str | Path) -> SweepResult:
    """The results stored in a sweep's run folder (complete or not), without solving."""
    out = Path(out)
    config = json.loads((out / "config.json").read_text())
    spec = spec_from_record(config["sweep"])
    return _assemble(spec, *_load_states(out, spec))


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


def _chunk_lines(spec: SweepSpec) -> list[np.ndarray]:
    K = np.asarray(spec.K)
    return [K[i : i + spec.chunk] for i in range(0, K.size, spec.chunk)]


def _load_states(out: Path, spec: SweepSpec):
    sd = _state_dir(out)
    chunks: list[_Chunk | None] = []
    for ci, K in enumerate(_chunk_lines(spec)):
        path = sd / f"chunk_{ci:04d}.npz"
        chunks.append(_Chunk.load(path, K, len(spec.B)) if path.exists() else None)
    anchor = None
    if (sd / "anchor.npz").exists():
        with np.load(sd / "anchor.npz", allow_pickle=False) as f:
            anchor = {k: f[k] for k in f.files}
    complete = all(c is not None and bool(c.a["boundary_done"]) for c in chunks)
    return chunks, _anchor_record(anchor), complete, {}


def _anchor_record(anchor) -> dict[str, Any]:
    if anchor is None:
        return {}
    return {
        "status": gait_mod.status_name(anchor["status"], anchor["step_status"]),
        "speed": float(anchor["speed"]),
        "floquet_max": float(anchor["floquet_max"]),
        "z": [float(x) for x in anchor["z"]],
    }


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
    record = spec.record()
    nK, nB = len(spec.K), len(spec.B)
    lines = _chunk_lines(spec)
    if out is not None:
        out = Path(out)
        _check_folder(out, record)
        chunks, _, _, _ = _load_states(out, spec)
        if writer:
            _state_dir(out).mkdir(parents=True, exist_ok=True)
            old = json.loads((out / "config.json").read_text()) if _has_state(out) else {}
            cfg = {**old, **(config or {}), "command": "sweep", "sweep": record}
            # Atomic, under a name of this process: other processes may be reading it.
            rundir.write_json(out / "config.json", cfg)
    else:
        chunks = [None] * len(lines)

    t0 = time.perf_counter()
    solver = _Solver(spec)
    total = nK * nB
    report = _Progress(progress, chunks, lines, total)
    done_before = report.done()
    state = {"anchor": None}

    def anchor():
        if state["anchor"] is None:
            path = None if out is None else _state_dir(out) / "anchor.npz"
            if path is not None and path.exists():
                with np.load(path, allow_pickle=False) as f:
                    state["anchor"] = {k: f[k] for k in f.files}
            else:
                report("solving the anchor gait (the first solve compiles the batched "
                       "solver: minutes on a small CPU)")  # fmt: skip
                state["anchor"] = _anchor(spec, solver)
                if path is not None and writer:
                    rundir.savez(path, **state["anchor"])
        return state["anchor"]

    def save(ci: int, c: _Chunk) -> None:
        if out is None or not writer:
            return
        c.save(_state_dir(out) / f"chunk_{ci:04d}.npz")
        write_sweep_csv(_assemble(spec, chunks, {}, False, {}), out / "sweep.csv")

    for ci, K in enumerate(lines):
        c = chunks[ci]
        if c is None:
            c = _Chunk(K, nB)
            chunks[ci] = c
        if int(c.a["next_col"]) < 0:
            _start_lines(solver, c, anchor(), spec)
            save(ci, c)
            report.column(ci)
        for col in range(int(c.a["next_col"]), nB):
            _grid_column(solver, c, col, spec)
            save(ci, c)
            report.column(ci)
        if not bool(c.a["boundary_done"]):
            _root_solve(solver, c, spec)
            c.a["boundary_done"] = np.array(True)
            save(ci, c)
    elapsed = time.perf_counter() - t0
    stats = {
        "elapsed_s": elapsed,
        "solver_calls": solver.calls,
        "designs_solved": solver.designs,
        "batch_size": solver.size,
        "devices": len(solver.devices),
        "designs_computed_this_run": total - done_before,
    }
    if state["anchor"] is None and out is not None and (_state_dir(out) / "anchor.npz").exists():
        anchor()
    result = _assemble(spec, chunks, _anchor_record(state["anchor"]), True, stats)
    if out is not None and writer:
        write_sweep_csv(result, out / "sweep.csv")
        write_boundary_csv(result, out / "boundary.csv")
        _record_result(out / "config.json", result)
    return result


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


def _record_result(path: Path, result: SweepResult) -> None:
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
        return sum((0 if c is None else max(int(c.a["next_col"]), 0)) * len(k)
                   for c, k in zip(self.chunks, self.lines))  # fmt: skip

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
        self.callback({"done": done, "total": self.total, "rate": rate, "eta": eta,
                       "elapsed": now - self.t0, "message": message})  # fmt: skip

    def column(self, ci: int) -> None:
        c = self.chunks[ci]
        cols = max(int(c.a["next_col"]), 0)
        nB = c.a["grid_status"].shape[1]
        self(f"chunk {ci + 1}/{len(self.lines)}, B column {cols}/{nB}", column=True)
