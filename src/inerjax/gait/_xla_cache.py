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
cache of traced programs (``_exported``) replaces its bad files the same way.

Only an entry that was read and then failed to decompress or deserialise counts as
damaged: a read that fails (``OSError``: a permission denied in a shared cache, a cache
folder that cannot be created) removes nothing, and the warning says what was removed
only when a file was.

:func:`cache_hits` counts the programs this process loaded from the cache (JAX's
``/jax/compilation_cache/cache_hits`` event), so that a caller can say whether a
program was compiled or loaded by what happened rather than by what it expected.

This reaches into a private module of JAX; where it has changed (no such function), the
repair is skipped and JAX behaves as it does without it.
"""

from __future__ import annotations

import contextlib
import functools
import os
import warnings
from pathlib import Path

import jax

__all__ = ["cache_hits", "enable_cache", "install_repair", "writable_folder"]

#: JAX's event for a program read from the persistent compilation cache.
CACHE_HIT_EVENT = "/jax/compilation_cache/cache_hits"
_HITS = [0]


def _listen(event: str, **_) -> None:
    if event == CACHE_HIT_EVENT:
        _HITS[0] += 1


jax.monitoring.register_event_listener(_listen)


def cache_hits() -> int:
    """How many compiled programs this process has loaded from the persistent cache."""
    return _HITS[0]


def _local(folder) -> Path | None:
    """``folder`` as a local path; None where none is set or it is remote (``gs://``)."""
    return None if not folder or "://" in str(folder) else Path(str(folder))


def writable_folder() -> Path | None:
    """The persistent cache's folder where it is local, exists and can be written (so
    compiled programs are kept there); None otherwise."""
    path = _local(jax.config.jax_compilation_cache_dir)
    return path if path and path.is_dir() and os.access(path, os.W_OK | os.X_OK) else None


def _remove_entry(compilation_cache, key: str) -> Path | None:
    cache = getattr(compilation_cache, "_cache", None)
    folder = _local(getattr(cache, "path", None) or jax.config.jax_compilation_cache_dir)
    if folder is None:  # only a local file cache is repaired
        return None
    entry = folder / f"{key}-cache"
    try:
        entry.unlink()  # FileNotFoundError: nothing was removed
    except OSError:
        return None
    with contextlib.suppress(OSError):
        (folder / f"{key}-atime").unlink()
    return entry


def repairing(original, compilation_cache):
    """``original`` (JAX's ``get_executable_and_time``), but an entry that was read and
    failed to decompress or deserialise is removed (a warning names it); a read that
    failed (``OSError``) is raised as it is, nothing removed."""

    @functools.wraps(original)
    def get_executable_and_time(cache_key, *args, **kwargs):
        try:
            return original(cache_key, *args, **kwargs)
        except OSError:
            raise  # not read (permissions, I/O): another user's entry may be good
        except Exception:  # read, but it does not decompress or deserialise
            entry = _remove_entry(compilation_cache, cache_key)
            if entry is not None:
                warnings.warn(
                    f"inerjax: removed the damaged compilation cache entry {entry}; "
                    "it is written again after this compilation",
                    stacklevel=2,
                )
            raise

    return get_executable_and_time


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

    get_executable_and_time = repairing(original, compilation_cache)
    get_executable_and_time._inerjax_repairs = True
    compilation_cache.get_executable_and_time = get_executable_and_time
    return True


def enable_cache() -> None:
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
