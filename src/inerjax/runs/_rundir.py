"""Run folders: the one writer of every file a command or a sweep puts in a run folder.

Every file is written atomically: first to a temporary name in its own folder,
``.<stem>.<pid>.<token>.tmp<suffix>`` (unique per process and per write, so concurrent
writers never collide; the suffix is kept, so matplotlib and NumPy see the format), then
renamed over its name with ``os.replace``. A reader sees the old file or the new one,
whole, never a torn one; two runs writing the same file: the last rename wins, and the
file is one of them, whole.

:class:`RunFolder` writes a command's files together. It is built before any
computation (:func:`prepare`: the folder is created and a file written and removed in
it, and none of the run's names may be a folder), so a folder that cannot be written is
an error (:class:`RunFolderError`) before anything is computed. :meth:`RunFolder.save`
then writes every file to its temporary name and renames them all only when all have
been written: a failure while writing leaves none of them (and the folder as it was),
and a failure while renaming (rare: the folder changed under the run) says which files
were written and which were not (:class:`WriteError`).
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
import secrets
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "RunFolder",
    "RunFolderError",
    "WriteError",
    "prepare",
    "package_version",
    "csv_cell",
    "records_table",
    "run_record",
    "savez",
    "temporary_path",
    "write_bytes",
    "write_csv",
    "write_json",
    "write_text",
    "write_with",
]


class RunFolderError(Exception):
    """The run folder cannot be created or written (found before computing)."""


class WriteError(OSError):
    """Writing a run's files failed: ``written`` and ``not_written`` name them."""

    def __init__(
        self, folder: Path, written: Sequence[str], not_written: Sequence[str], reason: str
    ):
        self.folder, self.reason = Path(folder), reason
        self.written, self.not_written = list(written), list(not_written)
        super().__init__(
            f"could not write the run folder {self.folder}/ ({reason}); "
            f"written: {' '.join(self.written) or 'none'}; "
            f"not written: {' '.join(self.not_written) or 'none'}"
        )

    def also_written(self, names: Sequence[str]) -> WriteError:
        """The same error, with ``names`` (written before, by other means) as written."""
        return WriteError(self.folder, [*names, *self.written], self.not_written, self.reason)


def _reason(err: BaseException) -> str:
    if isinstance(err, OSError) and err.strerror:
        name = f": {err.filename}" if err.filename else ""
        return f"{err.strerror}{name}"
    return str(err) or type(err).__name__


def temporary_path(path: str | Path) -> Path:
    """A fresh temporary name for ``path`` in the same folder (same file system, so the
    final rename is atomic), unique per process and per call."""
    path = Path(path)
    return path.with_name(f".{path.stem}.{os.getpid()}.{secrets.token_hex(4)}.tmp{path.suffix}")


def _sync(path: Path) -> None:
    # The data reach the disk before the rename makes them the file: a crash leaves the
    # old file or the new one, not an empty one.
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_with(path: str | Path, write: Callable[[Path], Any]) -> Path:
    """Atomically write ``path`` by ``write(tmp)``, which writes the file ``tmp`` (for
    writers that take a file name, such as matplotlib's ``savefig``)."""
    path = Path(path)
    tmp = temporary_path(path)
    try:
        write(tmp)
        _sync(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_bytes(path: str | Path, data: bytes) -> Path:
    return write_with(path, lambda tmp: tmp.write_bytes(data))


def write_text(path: str | Path, text: str) -> Path:
    return write_with(path, lambda tmp: tmp.write_text(text))


def strict(obj: Any) -> Any:
    """``obj`` with every float that is not finite (NaN: a number not available; an
    infinity, such as an unstable gait's GSN, whose record's status says why) replaced
    by ``None``, NumPy scalars and arrays as Python numbers and lists: what strict JSON
    (RFC 8259, JavaScript's ``JSON.parse``) can hold."""
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


#: The version of the shape of the JSON a command prints (``--json``) and of the results
#: files (``result.json``, ``results.json``): their first key, ``schema_version``. It is
#: raised when a key is removed, renamed or changes meaning.
SCHEMA_VERSION = 1


def versioned(obj: dict[str, Any]) -> dict[str, Any]:
    """``obj`` with ``schema_version`` (:data:`SCHEMA_VERSION`) as its first key.

    Args:
        obj: a JSON-able dict (a ``schema_version`` of its own is kept, in first place).

    Returns:
        A new dict.
    """
    return {"schema_version": SCHEMA_VERSION, **obj}


def json_text(obj: Any, indent: int | None = None) -> str:
    """``obj`` as strict JSON (:func:`strict`: ``null`` for numbers that are not finite).

    Args:
        obj: JSON-able data (NumPy scalars and arrays too).
        indent: the indent of ``json.dumps``; None: one line.

    Returns:
        The JSON text.
    """
    return json.dumps(strict(obj), indent=indent, allow_nan=False)


def _json_file_text(obj: Any) -> str:
    return json_text(obj, indent=2) + "\n"


def write_json(path: str | Path, obj: Any) -> Path:
    """``obj`` as indented strict JSON (:func:`json_text`) and a final newline, written
    atomically.

    Args:
        path: the file.
        obj: JSON-able data.

    Returns:
        ``path``, as a Path.
    """
    return write_text(path, _json_file_text(obj))


def _csv_file(path: Path, header: Sequence[str] | None, rows: Iterable[Sequence[Any]]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        if header:
            writer.writerow(header)
        writer.writerows(rows)


def write_csv(path: str | Path, header: Sequence[str] | None, rows: Iterable[Sequence[Any]]):
    """A CSV file: ``header`` (none if empty or None) and ``rows`` (any iterable, written
    as it is consumed), values as given (format floats first: ``repr`` keeps every
    digit), written atomically.

    Args:
        path: the file.
        header: the column names, or None.
        rows: the rows, each a sequence of values.

    Returns:
        ``path``, as a Path.
    """
    return write_with(path, lambda tmp: _csv_file(tmp, header, rows))


def savez(path: str | Path, **arrays: Any) -> Path:
    """``numpy.savez`` to ``path`` (the name is kept as given), written atomically.

    Args:
        path: the file.
        **arrays: the arrays, by name.

    Returns:
        ``path``, as a Path.
    """
    import numpy as np

    def write(tmp: Path) -> None:
        with tmp.open("wb") as f:
            np.savez(f, **arrays)

    return write_with(path, write)


def prepare(folder: str | Path, names: Iterable[str] = ()) -> Path:
    """Create ``folder`` if missing and check that files can be written in it and that
    none of ``names`` (the run's files; a name ending in ``/`` is a subfolder) is in the
    way. Raises :class:`RunFolderError` with a one-line reason naming the folder."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise RunFolderError(f"cannot use {folder} as the run folder: it is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunFolderError(f"cannot create the run folder {folder}: {_reason(err)}") from None
    probe = temporary_path(folder / "write-check")
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        probe.unlink(missing_ok=True)
        raise RunFolderError(f"cannot write in the run folder {folder}: {_reason(err)}") from None
    for name in names:
        target = folder / name.rstrip("/")
        if name.endswith("/"):
            if target.exists() and not target.is_dir():
                raise RunFolderError(
                    f"cannot use the run folder {folder}: {target} is a file where the run "
                    "keeps a folder"
                )
        elif target.is_dir():
            raise RunFolderError(
                f"cannot use the run folder {folder}: {target} is a folder where the run "
                f"writes its file {name}"
            )
    return folder


def check_kind(folder: str | Path, kind: str) -> None:
    """Refuse ``folder`` when its ``config.json`` is not that of a ``kind`` run."""
    config = Path(folder) / "config.json"
    if not config.is_file():
        return
    try:
        old = json.loads(config.read_text()).get("command")
    except (OSError, ValueError, AttributeError):
        old = None
    if old != kind:
        what = f"a '{old}' run" if isinstance(old, str) else "a config.json that is not a run's"
        raise RunFolderError(f"{folder} holds {what}, not a '{kind}' run: use another --out")


#: The file of a run folder that says what each column of its CSV files holds.
COLUMNS_FILE = "columns.csv"
#: ``describe(file, header)``: (column, unit, meaning) of each column of a CSV
#: (:func:`inerjax.columns.describe`, which the command line and the library pass).
Describe = Callable[[str, Sequence[str]], list[tuple[str, str, str]]]


def _described(describe: Describe, name: str, header: Sequence[str]):
    # An unknown column is written as not described, not a failed run (tests check all).
    try:
        return describe(name, header)
    except KeyError:
        return [(c, "", "(not described)") for c in header]


class RunFolder:
    """A command's run folder, checked when built (:func:`prepare`), written by
    :meth:`save`: all of the run's files appear, or none, or the error names which did.

    ``names`` are the files the run may write (checked beforehand, and named in an
    error as not written). ``kind``, the command, is what its ``config.json`` records:
    a folder whose ``config.json`` records another (or none that can be read) is
    refused, so that one kind of run never overwrites another's."""

    def __init__(
        self,
        folder: str | Path,
        names: Iterable[str] = (),
        kind: str | None = None,
        describe: Describe | None = None,
    ):
        self.names, self.describe = list(names), describe
        csvs = any(n.endswith(".csv") for n in self.names)
        if describe is not None and csvs and COLUMNS_FILE not in self.names:
            self.names.append(COLUMNS_FILE)
        if kind is not None:
            check_kind(folder, kind)
        self.path = prepare(folder, self.names)
        self._staged: list[tuple[str, Path]] = []

    # -- staging: each file written to its temporary name ------------------------------

    def write_with(self, name: str, write: Callable[[Path], Any]) -> None:
        """Stage ``name``, written by ``write(tmp)`` to a temporary file."""
        tmp = temporary_path(self.path / name)
        self._staged.append((name, tmp))
        write(tmp)
        _sync(tmp)

    def text(self, name: str, text: str) -> None:
        self.write_with(name, lambda tmp: tmp.write_text(text))

    def json(self, name: str, obj: Any) -> None:
        self.text(name, _json_file_text(obj))

    def csv(self, name: str, header: Sequence[str] | None, rows: Iterable[Sequence[Any]]):
        self.write_with(name, lambda tmp: _csv_file(tmp, header, rows))

    def columns(self, written: Sequence[str] = ()) -> None:
        """Stage :data:`COLUMNS_FILE`: what each column of every CSV staged holds, and of
        the CSVs ``written`` already in the folder (a sweep writes its own as it goes),
        read from their headers, by ``describe`` (nothing without one). :meth:`save`
        calls it after staging, unless staged."""
        staged = [(n, tmp) for n, tmp in self._staged if n.endswith(".csv")]
        tables = [(n, self.path / n) for n in written if n not in dict(staged)] + staged
        done = any(n == COLUMNS_FILE for n, _ in self._staged)
        if self.describe is None or not tables or done:
            return
        rows = []
        for name, tmp in tables:
            with tmp.open(newline="") as f:
                header = next(csv.reader(f), [])
            rows += [(name, *d) for d in _described(self.describe, name, header)]
        self.csv(COLUMNS_FILE, ["file", "column", "unit", "meaning"], rows)

    def discard(self) -> None:
        """Remove the staged temporary files (nothing of this run appears)."""
        for _, tmp in self._staged:
            tmp.unlink(missing_ok=True)
        self._staged = []

    # -- the whole run --------------------------------------------------------------------

    def save(self, stage: Callable[[RunFolder], Any], expected: Iterable[str] | None = None):
        """Run ``stage(self)``, which stages the run's files, then rename them all into
        place; return their names in order. Raises :class:`WriteError` (with the names
        written and not written) if writing fails; ``expected`` (default ``names``) are
        the files the run meant to write, named as not written when staging fails."""
        planned = list(self.names if expected is None else expected)
        try:
            stage(self)
            self.columns()
        except OSError as err:
            names = [n for n, _ in self._staged]
            self.discard()
            not_written = names + [n for n in planned if n not in names]
            raise WriteError(self.path, [], not_written, _reason(err)) from err
        except BaseException:
            self.discard()
            raise
        names = [n for n, _ in self._staged]
        blocked = [n for n in names if (self.path / n).is_dir()]
        if blocked:
            self.discard()
            reason = f"{self.path / blocked[0]} is a folder"
            raise WriteError(self.path, [], names, reason)
        written: list[str] = []
        failures: list[tuple[str, BaseException]] = []
        for name, tmp in self._staged:
            try:
                os.replace(tmp, self.path / name)
                written.append(name)
            except OSError as err:
                tmp.unlink(missing_ok=True)
                failures.append((name, err))
        self._staged = []
        if failures:
            not_written = [n for n, _ in failures]
            raise WriteError(self.path, written, not_written, _reason(failures[0][1]))
        return written


# -- what a run records about itself ----------------------------------------------------------


PACKAGE_ROOT = Path(__file__).resolve().parents[1]  #: inerjax (this is inerjax.runs)


def source_digest(paths: list[Path]) -> str:
    """The SHA-256 of the files' names (relative to the package) and contents, in order."""
    import hashlib

    h = hashlib.sha256()
    for path in paths:
        h.update(path.relative_to(PACKAGE_ROOT).as_posix().encode() + path.read_bytes())
    return h.hexdigest()


@functools.cache
def source_sha256() -> str:
    """The SHA-256 of the package's source files (paths and contents), every module."""
    return source_digest(sorted(PACKAGE_ROOT.rglob("*.py")))


def _package_source() -> dict[str, Any]:
    """The package's commit (with ``dirty`` when the checkout has edits) where it runs
    from a git checkout, and always the SHA-256 of its source files, so that a run can be
    traced to the code that made it even from an installed copy."""
    import subprocess

    record: dict[str, Any] = {"source_sha256": source_sha256()}
    try:
        git = ["git", "-C", str(PACKAGE_ROOT)]
        commit = subprocess.run(
            [*git, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        status = [*git, "status", "--porcelain", "--", "."]
        edits = subprocess.run(status, capture_output=True, text=True, timeout=10, check=True)
        record.update(commit=commit, dirty=bool(edits.stdout.strip()))
    except (OSError, subprocess.SubprocessError):
        record.update(commit=None, dirty=None)
    return record


def package_version() -> str:
    """inerjax's installed version ("unknown" when it is not installed)."""
    from importlib import metadata

    try:
        return metadata.version("inerjax")
    except metadata.PackageNotFoundError:
        return "unknown"


def run_record(options: dict[str, Any], **extra: Any) -> dict[str, Any]:
    """What a run's ``config.json`` holds: the command line (``argv``), the parsed
    ``options`` (paths as strings, no handler), ``extra`` (the command, its parameters,
    its result), and the provenance: versions of inerjax, JAX, NumPy and Python, x64, and
    the package's commit or source hash.

    Args:
        options: the parsed options (e.g. ``vars(args)``).
        **extra: more JSON-able entries.

    Returns:
        The record, a JSON-able dict (``extra`` over an option of the same name, the
        provenance over both).
    """
    import platform
    import sys

    import jax
    import numpy as np

    version = package_version()
    parsed = {k: (str(v) if isinstance(v, Path) else v) for k, v in options.items()}
    parsed.pop("handler", None)
    return {
        **parsed,
        **extra,
        "argv": list(sys.argv),
        "inerjax_version": version,
        "jax_version": jax.__version__,
        "numpy_version": np.__version__,
        "python_version": platform.python_version(),
        "jax_enable_x64": bool(jax.config.jax_enable_x64),
        "source": _package_source(),
    }


def records_table(rows: Sequence[dict[str, Any]]):
    """A CSV table of records (the first one's keys as the header; floats by repr, so
    every digit is kept; booleans as ``true``/``false``, as every CSV of inerjax writes
    them); no header and no rows for no records.

    Args:
        rows: the records, dicts (a key the first lacks is left out; one a record lacks
            is an empty cell).

    Returns:
        ``(header, rows)`` for :meth:`RunFolder.csv` or :func:`write_csv`: the column
        names and a generator of one list of cells a record.
    """
    if not rows:
        return None, []
    header = list(rows[0])
    return header, ([csv_cell(row.get(k, "")) for k in header] for row in rows)


def csv_cell(value: Any) -> Any:
    """One value as a CSV cell, as every CSV of inerjax spells it: a float by ``repr``
    (every digit), NaN (not available) empty as ``None``, a boolean ``true``/``false``."""
    import numpy as np

    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if not isinstance(value, float):
        return value
    # float(): a NumPy float64 is a float, but its repr is np.float64(...).
    return "" if math.isnan(value) else repr(float(value))
