"""Traced programs kept on disk (``jax.export``), so that a rerun of a command in a new
process skips tracing as the persistent compilation cache skips XLA.

A first run traces the gait engine's programs (about 20 s, longer than running them)
and XLA compiles them; JAX's persistent compilation cache keeps only the compiled part.
:func:`load_or_export` (used by the gait engine) also keeps the traced part: the
program's StableHLO, from ``jax.export``, under ``<cache dir>/exported``. The file's name is a hash of everything the program depends
on: the name given, the shapes and dtypes of the arguments, the jax version, float64,
and the source of the subpackages the program is made of (``TRACED_PACKAGES``: an
edit of any of their modules traces afresh). A file that cannot be read is traced again and replaced."""

from __future__ import annotations

import functools
import hashlib
import os
import threading
import uuid
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
from jax import export

from inerjax import runs

#: The subpackages a traced gait program is made of (the model and the gait engine; the
#: command line, plots, sweeps and the optimiser are not part of it): an edit of any of
#: their modules traces afresh.
#: ``results``: the outcome codes compiled into the programs.
TRACED_PACKAGES = ("results", "robot", "gait")


@functools.cache
def _source_hash() -> str:
    return runs.source_digest(runs.source_files(TRACED_PACKAGES))


def _key(name: str, args: Sequence[jax.Array]) -> str:
    h = hashlib.sha256()
    for part in (
        name,
        jax.__version__,
        str(jax.config.jax_enable_x64),
        _source_hash(),
        *(f"{a.shape}:{a.dtype}" for a in args),
    ):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:32]


def cache_dir() -> Path | None:
    """``<jax compilation cache dir>/exported``, or None when that cache is off."""
    base = jax.config.jax_compilation_cache_dir
    return Path(base) / "exported" if base else None


def _path(name: str, args) -> Path | None:
    folder = cache_dir()
    return None if folder is None else folder / f"{name}-{_key(name, args)}.jaxexport"


def is_cached(name: str, *args) -> bool:
    """Whether the traced program ``name`` for these argument shapes is on disk."""
    path = _path(name, args)
    return path is not None and path.exists()


def load_or_export(name: str, fn: Callable, *args) -> export.Exported:
    """The traced program of ``jax.jit(fn)`` for ``args`` (arrays or
    ``jax.ShapeDtypeStruct``), read from the disk cache or traced and written there. A
    file that cannot be read is traced again and replaced. Needs a cache dir
    (``cache_dir()``); call the result with ``exp.call(*args)``."""
    path = _path(name, args)
    if path is None:
        raise ValueError("no compilation cache dir is set")
    if path.exists():
        try:
            return export.deserialize(bytearray(path.read_bytes()))
        except Exception:  # a truncated or foreign file: trace again
            pass
    exp = export.export(jax.jit(fn))(*args)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
        tmp.write_bytes(exp.serialize())
        os.replace(tmp, path)  # atomic: a concurrent reader sees all or nothing
    except (OSError, ImportError) as exc:  # a read-only cache, or no flatbuffers
        warnings.warn(f"traced program not cached ({exc})", stacklevel=2)
    return exp


def settings_tag(settings) -> str:
    """A short tag of the step map's settings for a program's name (8 hex digits)."""
    return f"{hash(settings) & 0xFFFFFFFF:08x}"


class _Entry:
    """One program of :func:`program`: its compiled form once built, and the lock its
    first caller holds while tracing and compiling it (a second caller, on another
    thread, waits for that build instead of compiling the program again)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.call: Callable | None = None


_CALLS: dict[tuple, _Entry] = {}
_CALLS_LOCK = threading.Lock()  # guards _CALLS itself


def program(name: str, fn: Callable, out_tree, *args) -> Callable:
    """``jax.jit(fn)`` for arguments shaped as ``args`` (arrays or
    ``jax.ShapeDtypeStruct``), traced and compiled here, on first use (a caller on
    another thread meanwhile waits for this build), its traced form kept on disk where a
    cache dir is set (:func:`load_or_export`: a new process then does not trace it
    again); :func:`inerjax.gait.prepare` builds one before its first call. ``name`` must
    name everything ``fn`` closes over (its static configuration). ``fn`` may return
    any pytree of arrays whose structure is ``out_tree`` (a ``jax.tree.structure``):
    what is kept is its flat list of leaves, and the callable returned unflattens it.
    The traced program is the same either way, so are its results, to the bit."""
    specs = tuple(jax.ShapeDtypeStruct(a.shape, a.dtype) for a in args)
    key = (name, tuple((s.shape, str(s.dtype)) for s in specs))
    with _CALLS_LOCK:
        entry = _CALLS.setdefault(key, _Entry())
    with entry.lock:
        if entry.call is None:
            flat = lambda *a: tuple(jax.tree.leaves(fn(*a)))
            if cache_dir() is not None and jax.process_count() == 1:
                flat = load_or_export(name, flat, *specs).call
            entry.call = jax.jit(flat).lower(*specs).compile()
        call = entry.call
    return lambda *a: jax.tree.unflatten(out_tree, call(*a))
