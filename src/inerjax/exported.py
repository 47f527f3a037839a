"""Traced programs kept on disk (``jax.export``), so that a rerun of a command in a new
process skips tracing as the persistent compilation cache skips XLA.

A command's first run traces its program (for ``inerjax gait`` about 20 s, longer than
running it) and XLA compiles it; JAX's persistent compilation cache keeps only the
compiled part. :func:`call` also keeps the traced part: the program's StableHLO, from
``jax.export``, under ``<cache dir>/exported``. The file's name is a hash of
everything the program depends on: the name given, the shapes and dtypes of the
arguments, the jax version, float64, and the source of this package (any edit of
inerjax traces afresh). A file that cannot be read is traced again and replaced.
"""

from __future__ import annotations

import functools
import hashlib
import os
import warnings
from pathlib import Path
from typing import Callable, Sequence

import jax
from jax import export


@functools.cache
def _source_hash() -> str:
    h = hashlib.sha256()
    for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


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


def call(name: str, fn: Callable, *args: jax.Array):
    """``jax.jit(fn)(*args)``, with the traced program read from (or written to) the
    disk cache. ``fn`` takes and returns arrays (a flat tuple); ``name`` names the
    program, with its static configuration if it has any."""
    args = tuple(jax.numpy.asarray(a) for a in args)
    folder = cache_dir()
    if folder is None:
        return jax.jit(fn)(*args)
    path = folder / f"{name}-{_key(name, args)}.jaxexport"
    exp = None
    if path.exists():
        try:
            exp = export.deserialize(bytearray(path.read_bytes()))
        except Exception:  # a truncated or foreign file: trace again
            exp = None
    if exp is None:
        exp = export.export(jax.jit(fn))(*args)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_bytes(exp.serialize())
            os.replace(tmp, path)  # atomic: a concurrent reader sees all or nothing
        except (OSError, ImportError) as exc:  # a read-only cache, or no flatbuffers
            warnings.warn(f"traced program not cached ({exc})", stacklevel=2)
    return exp.call(*args)
