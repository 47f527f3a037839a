"""Repair of JAX's persistent compilation cache: an entry that cannot be read is removed,
so that the compilation that follows writes a good one.

JAX (0.10.2) reads an entry in ``jax._src.compiler._cache_read``: any exception from
``compilation_cache.get_executable_and_time`` (a truncated file fails to decompress, a
foreign one to deserialise) becomes the warning "Error reading persistent compilation
cache entry for '<name>'" and a fresh compilation. But its file cache's ``put`` leaves
an existing file alone, so a damaged entry stays damaged: every later run warns and
compiles again. :func:`install_repair` wraps that one function so that a failed read
also deletes the entry's files (``<key>-cache`` and ``<key>-atime``); the compilation
that JAX then runs writes the entry afresh, and the next run reads it. inerjax's own
cache of traced programs (:mod:`inerjax.exported`) replaces its bad files the same way.

This reaches into a private module of JAX; where it has changed (no such function), the
repair is skipped and JAX behaves as it does without it.
"""

from __future__ import annotations

import functools
import os
import warnings
from pathlib import Path

import jax

__all__ = ["enable", "install_repair"]


def _remove_entry(compilation_cache, key: str) -> Path | None:
    cache = getattr(compilation_cache, "_cache", None)
    folder = getattr(cache, "path", None) or jax.config.jax_compilation_cache_dir
    if not folder or "://" in str(folder):  # only a local file cache is repaired
        return None
    entry = Path(str(folder)) / f"{key}-cache"
    try:
        entry.unlink(missing_ok=True)
        (Path(str(folder)) / f"{key}-atime").unlink(missing_ok=True)
    except OSError:
        return None
    return entry


def install_repair() -> bool:
    """Make a failed read of a persistent-cache entry remove that entry (see the module
    docstring). Idempotent; returns whether the repair is installed."""
    try:
        from jax._src import compilation_cache
    except ImportError:
        return False
    original = getattr(compilation_cache, "get_executable_and_time", None)
    if original is None:
        return False
    if getattr(original, "_inerjax_repairs", False):
        return True

    @functools.wraps(original)
    def get_executable_and_time(cache_key, *args, **kwargs):
        try:
            return original(cache_key, *args, **kwargs)
        except Exception:
            entry = _remove_entry(compilation_cache, cache_key)
            if entry is not None:
                warnings.warn(
                    f"inerjax: removed the damaged compilation cache entry {entry}; "
                    "it is written again after this compilation",
                    stacklevel=2,
                )
            raise

    get_executable_and_time._inerjax_repairs = True
    compilation_cache.get_executable_and_time = get_executable_and_time
    return True


def enable() -> None:
    """Keep compiled programs on disk (``$INERJAX_CACHE_DIR``, default
    ``~/.cache/inerjax/jax``; set it empty to disable), so that a second run of a
    command skips most of JAX's compilation; an entry that fails to load is removed,
    so that this run's compilation writes it again (:func:`install_repair`). A cache
    directory set in JAX's own config is kept."""
    path = os.environ.get("INERJAX_CACHE_DIR", str(Path.home() / ".cache" / "inerjax" / "jax"))
    if path and not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    if jax.config.jax_compilation_cache_dir:
        install_repair()
