"""The continuation of a sweep along a chunk of K lines: the state of the chunk and the
steps that move it (the method is described in ``_sweep``).

- :class:`Solver` solves a batch of designs ``(K, B)`` with the gait engine's one
  compiled program (:func:`inerjax.gait.solve`) and returns the gaits with their
  tangents in (K, B), the fold indicator and the dominant multiplier;
- :class:`Chunk` holds the state of a chunk of K lines as NumPy arrays (the last
  accepted gait of every line, the grid's results so far, the recorded crossings of
  ``floquet_max = 1`` and their located roots), saved to and loaded from an ``.npz``;
- :func:`solve_anchor`, :func:`start_lines`, :func:`grid_column` and
  :func:`root_solve` are the steps of the driver (:func:`inerjax.sweep.run_sweep`):
  the anchor gait, the lines from the anchor to the grid's first B, one B column of
  the grid, and the location of every crossing.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from inerjax import gait, runs
from inerjax.results import Result
from inerjax.robot import batch_params

from ._spec import SweepSpec

__all__ = [
    "CUR_FIELDS",
    "GRID_FIELDS",
    "Chunk",
    "Solver",
    "grid_column",
    "root_solve",
    "solve_anchor",
    "start_lines",
]

_MAX_CROSSINGS = 4  # crossings of floquet_max = 1 recorded per line
# Of a chunk's state file: a file of another version is refused. 2: the gait statuses
# are Result codes (inerjax.results).
_STATE_VERSION = 2


# -- the solve: the engine's program, with the tangents in (K, B) ----------------------


class Solver:
    """Solves a batch of designs (K, B) from guesses (or afresh) with the engine's one
    compiled program (:func:`inerjax.gait.solve`: padded, chunked and sharded over the
    devices). ``calls`` counts the program's calls, ``designs`` the designs solved."""

    def __init__(self, spec: SweepSpec):
        self.spec = spec
        self.devices = jax.devices()
        self.size = gait.programs(gait.DEFAULT_NAMES, spec.settings).size
        self.calls = 0
        self.designs = 0

    def __call__(self, K: np.ndarray, B: np.ndarray, guess, fresh=None) -> dict[str, np.ndarray]:
        n = K.shape[0]
        p = batch_params(self.spec.base, K=K, B=B)
        sol = gait.solve(p, guess, fresh, settings=self.spec.settings, options=self.spec.options)
        self.calls += -(-n // self.size)
        self.designs += n
        host = dict(sol.gait._asdict())
        host["dz"] = sol.dz
        host["dspeed"] = sol.doutputs[:, gait.DERIVATIVE_OUTPUTS.index("speed")]
        host["dfloquet_max"] = sol.doutputs[:, gait.DERIVATIVE_OUTPUTS.index("floquet_max")]
        fl = host["floquet"]
        host["det"] = gait.fold_indicator(fl)
        host["dominant"] = gait.dominant(fl)
        return host


# -- the state of a chunk of K lines ------------------------------------------------------

# Per-line arrays saved in a chunk's state file; "cur_*" is the last accepted gait.
CUR_FIELDS = {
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
GRID_FIELDS = {k: v for k, v in CUR_FIELDS.items() if k not in ("dz", "status")}


class Chunk:
    """The continuation state and results of a chunk of n K lines (NumPy arrays).

    ``a`` maps names to arrays, the names and shapes of the chunk's state file
    (:meth:`save`, :meth:`load`; its layout is ``_STATE_VERSION``): ``line_K`` (n,) the
    lines; ``K``, ``B`` and ``cur_<CUR_FIELDS>`` the last accepted gait of each line;
    ``alive``, and where a line ended ``reason``, ``fail_K``, ``fail_B``;
    ``grid_<GRID_FIELDS>`` (n, nB, ...) and ``grid_status`` (n, nB) the results on the
    grid; ``cross_*`` (n, 4, 2, ...) the brackets of the crossings of ``floquet_max =
    1`` (``cross_n`` per line) and ``root_*`` (n, 4, ...) where they were located;
    ``next_col`` and ``boundary_done`` how far the chunk has got (also properties).
    """

    def __init__(self, K: np.ndarray, nB: int):
        n = K.shape[0]
        self.a: dict[str, np.ndarray] = {"line_K": K.astype(float)}
        a = self.a
        a["K"] = np.full(n, np.nan)  # (K, B) of the last accepted gait
        a["B"] = np.full(n, np.nan)
        for name, (shape, dtype) in CUR_FIELDS.items():
            fill = 0 if np.dtype(dtype).kind == "i" else np.nan
            a["cur_" + name] = np.full((n, *shape), fill, dtype)
        a["alive"] = np.zeros(n, bool)
        a["reason"] = np.full(n, "", dtype="<U400")
        a["fail_K"] = np.full(n, np.nan)
        a["fail_B"] = np.full(n, np.nan)
        for name, (shape, dtype) in GRID_FIELDS.items():
            fill = 0 if np.dtype(dtype).kind == "i" else np.nan
            a["grid_" + name] = np.full((n, nB, *shape), fill, dtype)
        a["grid_status"] = np.full((n, nB), Result.PENDING.message, dtype="<U400")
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

    @property
    def next_col(self) -> int:
        """The next B column to compute: -1 before the lines reach the grid, nB when
        every column is done."""
        return int(self.a["next_col"])

    @next_col.setter
    def next_col(self, col: int) -> None:
        self.a["next_col"] = np.array(int(col))

    @property
    def boundary_done(self) -> bool:
        """Whether the crossings have been located: the chunk is finished."""
        return bool(self.a["boundary_done"])

    @boundary_done.setter
    def boundary_done(self, done: bool) -> None:
        self.a["boundary_done"] = np.array(bool(done))

    def accept(self, mask: np.ndarray, K, B, sol: dict[str, np.ndarray]) -> None:
        a = self.a
        a["K"] = np.where(mask, K, a["K"])
        a["B"] = np.where(mask, B, a["B"])
        for name in CUR_FIELDS:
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
        runs.savez(path, state_version=np.array(_STATE_VERSION), **self.a)

    @classmethod
    def load(cls, path: Path, K: np.ndarray, nB: int) -> Chunk:
        c = cls(K, nB)
        with np.load(path, allow_pickle=False) as f:
            if int(f["state_version"]) != _STATE_VERSION or f["line_K"].shape != K.shape:
                raise ValueError(f"{path}: not a state file of this sweep")
            for k in c.a:
                if k in f.files:  # a key added later keeps its default
                    c.a[k] = f[k]
        return c


# -- continuation -------------------------------------------------------------------------


def _walk(solve: Solver, c: Chunk, K_t, B_t, spec: SweepSpec, track: bool) -> None:
    """Move every live line of ``c`` from its last gait to (K_t, B_t) by the
    continuation's predictor-corrector steps (:func:`inerjax.gait.walk`); a
    line whose step falls below the resolution ends there, with the reason."""
    a = c.a

    def accept(ok, theta, sol):
        if track:
            _track_crossings(c, ok, theta[:, 1], sol)
        c.accept(ok, theta[:, 0], theta[:, 1], sol)

    def end(mask, reasons, theta):
        c.end(mask, reasons, theta[:, 0], theta[:, 1])

    gait.walk(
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
        test=gait.BranchTest(jump_tol=spec.jump_tol),
        accept=accept,
        end=end,
    )


def _track_crossings(c: Chunk, ok: np.ndarray, B_new, sol) -> None:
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


def _record_column(c: Chunk, col: int) -> None:
    a = c.a
    alive = a["alive"]
    for name in GRID_FIELDS:
        a["grid_" + name][:, col] = np.where(
            alive.reshape((-1,) + (1,) * (a["cur_" + name].ndim - 1)),
            a["cur_" + name],
            np.nan if a["grid_" + name].dtype.kind in "fc" else 0,
        )
    ended = np.char.add("branch ended: ", a["reason"])
    a["grid_status"][:, col] = np.where(alive, Result.CONVERGED.message, ended)


def start_lines(solve: Solver, c: Chunk, anchor: dict[str, np.ndarray], spec: SweepSpec):
    """From the anchor gait to each line's (K, B[0]): continuation in K at B = 0,
    then in B up to the grid's first value."""
    a = c.a
    if int(anchor["status"]) != Result.CONVERGED:
        reason = (
            f"no branch: the anchor design (K = {spec.anchor_K:g}, B = 0) has no gait "
            f"({gait.status_name(anchor['status'], anchor['step_status'])})"
        )
        a["reason"][:] = reason
        a["grid_status"][:] = reason
        c.next_col = len(spec.B)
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
    a["grid_status"][:, 0] = np.where(a["alive"], Result.CONVERGED.message, a["reason"])
    # Lines that never reached the grid keep their "no branch" reason on every row.
    for col in range(1, len(spec.B)):
        a["grid_status"][:, col] = np.where(a["alive"], Result.PENDING.message, a["reason"])
    c.next_col = 1


def grid_column(solve: Solver, c: Chunk, col: int, spec: SweepSpec) -> None:
    a = c.a
    was_alive = a["alive"].copy()
    _walk(solve, c, a["line_K"], np.full(c.n, spec.B[col]), spec, track=True)
    _record_column(c, col)
    # Lines that ended before the grid keep their own status.
    a["grid_status"][:, col] = np.where(
        was_alive | a["alive"], a["grid_status"][:, col], a["grid_status"][:, col - 1]
    )
    c.next_col = col + 1


def root_solve(solve: Solver, c: Chunk, spec: SweepSpec) -> None:
    """Locate every recorded crossing of floquet_max = 1 along B to ``spec.resolution``
    (:func:`inerjax.gait.locate_crossings`), all crossings of the chunk in one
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

    found = gait.locate_crossings(
        solve_B,
        a["cross_B"][idx],
        a["cross_f"][idx],
        a["cross_df"][idx],
        a["cross_z"][idx],
        a["cross_dz"][idx],
        spec.resolution,
    )
    for k, (i, j) in enumerate(pairs):
        a["root_B"][i, j] = found.root[k]
        a["root_err"][i, j] = found.error[k]
        a["root_dominant"][i, j] = found.dominant[k]
        a["root_speed"][i, j] = found.speed[k]
        a["root_z"][i, j] = found.z[k]


def solve_anchor(spec: SweepSpec, solve: Solver) -> dict[str, np.ndarray]:
    # Solved afresh, as find_gait solves it: the rollout of the paper's initial state.
    sol = solve(np.array([spec.anchor_K]), np.array([0.0]), None, np.array([True]))
    return {k: v[0] for k, v in sol.items()}
