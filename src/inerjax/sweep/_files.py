"""The files of a sweep: the columns of sweep.csv and boundary.csv, the result
(:class:`SweepResult`) assembled from the chunks' states, the CSV writers and reader,
and the checks and loading of a run folder's saved state (``state/``: a file per chunk
of K lines and the anchor gait).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from inerjax import gait, runs
from inerjax.results import Result

from ._lines import GRID_FIELDS, Chunk
from ._spec import SweepSpec

__all__ = [
    "BOUNDARY_COLUMNS",
    "COMPLEX_COLUMNS",
    "SWEEP_COLUMNS",
    "SweepResult",
    "anchor_path",
    "anchor_record",
    "assemble",
    "check_folder",
    "chunk_lines",
    "chunk_path",
    "has_state",
    "load_anchor",
    "load_states",
    "read_csv",
    "state_dir",
    "write_boundary_csv",
    "write_sweep_csv",
]

# -- the columns ----------------------------------------------------------------------------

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


def _boundary_rows(c: Chunk, spec: SweepSpec) -> list[dict[str, Any]]:
    a = c.a
    rows = []
    for i in range(c.n):
        on_branch = a["grid_status"][i] == Result.CONVERGED.message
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
            fold, near1 = gait.is_fold(a["cur_floquet"][i])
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
            row["boundary_kind"] = gait.bifurcation_kind(a["root_dominant"][i, 0])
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


def assemble(spec: SweepSpec, chunks: list[Chunk | None], anchor, complete, stats):
    """The SweepResult of the chunks' states (a chunk not started yet is None: its
    designs are pending), with the anchor's record, ``complete`` and ``stats``."""
    nK, nB = len(spec.K), len(spec.B)
    status = np.full((nK, nB), Result.PENDING.message, dtype=object)
    shapes = {name: shape for name, (shape, _) in GRID_FIELDS.items()}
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
            _boundary_rows(c, spec) if c.boundary_done else [{"K": float(k)} for k in c.a["line_K"]]
        )
    on = status == Result.CONVERGED.message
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
        spec,
        np.asarray(spec.K),
        np.asarray(spec.B),
        status,
        values,
        boundary,
        anchor,
        complete,
        stats,
    )


# -- files -----------------------------------------------------------------------------------


def _fmt(v: Any) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, bool | np.bool_):
        return runs.csv_cell(v)
    if isinstance(v, int | np.integer):
        return str(int(v))
    return runs.csv_cell(float(v))  # every digit; a number not available as an empty cell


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
                if status == Result.PENDING.message:
                    continue
                dominant = complex(v["floquet_dominant"][i, j])
                it = v["iterations"][i, j]
                row = {"K": K, "B": B, "status": status}
                row.update({c: v[c][i, j] for c in SWEEP_COLUMNS if c in v})
                row.update(
                    floquet_dominant_re=dominant.real,
                    floquet_dominant_im=dominant.imag,
                    iterations=int(it) if np.isfinite(it) else "",
                )
                row.update({f"z_{n}": x for n, x in zip(_Z_NAMES, v["z"][i, j])})
                row = [row[c] for c in SWEEP_COLUMNS]
                yield [_fmt(x) for x in row]

    return runs.write_csv(Path(path), list(SWEEP_COLUMNS), rows())


def write_boundary_csv(result: SweepResult, path: str | Path) -> Path:
    """boundary.csv: per K line, the stability boundary and the end of the branch."""
    names = _complex_merged(BOUNDARY_COLUMNS)
    rows = ([_fmt(x) for c in names for x in _cells(c, row.get(c, ""))] for row in result.boundary)
    return runs.write_csv(Path(path), list(BOUNDARY_COLUMNS), rows)


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """The rows of a CSV written by a sweep, as dicts of strings.

    Args:
        path: the file (sweep.csv or boundary.csv).

    Returns:
        One dict a row, from its column names (:data:`SWEEP_COLUMNS`,
        :data:`BOUNDARY_COLUMNS`) to the text of its cells.
    """
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


# -- the saved state ------------------------------------------------------------------------


def state_dir(out: Path) -> Path:
    """The folder of a run folder's saved state."""
    return out / "state"


def has_state(out: Path) -> bool:
    """Whether ``out`` holds a sweep's config.json and state folder."""
    return (out / "config.json").exists() and state_dir(out).exists()


def check_folder(out: Path, record: dict[str, Any]) -> None:
    """Refuse a folder that holds another run or a sweep with other arguments."""
    config = out / "config.json"
    if not config.exists():
        if state_dir(out).exists() and any(state_dir(out).iterdir()):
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
        diff = sorted(
            k
            for k in set(old["sweep"]) | set(record)
            if old["sweep"].get(k) != json.loads(json.dumps(record)).get(k)
        )
        raise ValueError(
            f"{out} holds a sweep with other arguments (they differ in: {', '.join(diff)}); "
            "rerun with the same arguments to resume it, or use another --out"
        )


def chunk_lines(spec: SweepSpec) -> list[np.ndarray]:
    """The K values of each chunk of ``spec.chunk`` lines, in the grid's order."""
    K = np.asarray(spec.K)
    return [K[i : i + spec.chunk] for i in range(0, K.size, spec.chunk)]


def chunk_path(out: Path, ci: int) -> Path:
    """The state file of chunk ``ci``."""
    return state_dir(out) / f"chunk_{ci:04d}.npz"


def anchor_path(out: Path) -> Path:
    """The state file of the anchor gait."""
    return state_dir(out) / "anchor.npz"


def load_anchor(out: Path) -> dict[str, np.ndarray] | None:
    """The anchor gait saved in ``out`` (None if there is none)."""
    if not anchor_path(out).exists():
        return None
    with np.load(anchor_path(out), allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def load_states(out: Path, spec: SweepSpec):
    """The states saved in ``out`` as :func:`assemble`'s arguments: the chunks (None
    where a chunk has no file yet), the anchor's record, whether the sweep is complete,
    and empty statistics."""
    chunks: list[Chunk | None] = []
    for ci, K in enumerate(chunk_lines(spec)):
        path = chunk_path(out, ci)
        chunks.append(Chunk.load(path, K, len(spec.B)) if path.exists() else None)
    complete = all(c is not None and c.boundary_done for c in chunks)
    return chunks, anchor_record(load_anchor(out)), complete, {}


def anchor_record(anchor) -> dict[str, Any]:
    """The anchor gait as JSON-able data (status, speed, floquet_max, z); {} if none."""
    if anchor is None:
        return {}
    return {
        "status": gait.status_name(anchor["status"], anchor["step_status"]),
        "speed": float(anchor["speed"]),
        "floquet_max": float(anchor["floquet_max"]),
        "z": [float(x) for x in anchor["z"]],
    }
