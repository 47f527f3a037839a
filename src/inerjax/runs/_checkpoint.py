"""Resumable runs: the costly calls of a run kept in its run folder as they finish.

A run of ``inerjax optimise`` or ``inerjax pareto`` is a deterministic program of host
logic around a few costly, pure computations: the gait engine's solves
(``inerjax.gait._engine.solve_vectors``), the gait sensitivity norm and its gradients
(:func:`inerjax.gait.sensitivity_gradients`, :func:`~inerjax.gait.gait_sensitivity`)
and the disturbed rollouts of the step-down checks (``inerjax.gait._robustness.rollouts``).
Those functions are :func:`memoised`: inside :func:`kept_in` ``(folder)`` every call's
result is written to ``folder/state/calls/`` as soon as it returns, under a key that
is the SHA-256 of the function's name, all of its arguments (arrays to the bit) and the
source of the subpackages it computes with (:data:`COMPUTING_PACKAGES`, with the JAX and
NumPy versions: results of other code are never reused; an edit of the host logic
around the calls, the optimiser's say, keeps them). Rerunning the same command in the
same folder replays the host logic and takes every call it finished before from the
folder, so it resumes where a kill (Ctrl-C or SIGKILL) stopped it and ends with the
same files as a run that was never stopped; a finished run rerun computes nothing.
Outside :func:`kept_in` the functions run as they are. A folder copied to another
machine resumes with that machine's calls after the copied ones (the same computations,
equal to round-off, not necessarily to the bit).

A result is stored as it is returned, moved to the host (NumPy arrays), and the same
host copy is what the run goes on with, so a stored and a computed result are the same
objects to the bit. Each file is written whole (a temporary file renamed into place); a
file that cannot be read back (a torn write, another version's classes) is computed
again. The files are pickles read with a loader that admits only NumPy's and inerjax's
own types. Delete ``state/`` to recompute a run.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import functools
import hashlib
import io
import pickle
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jax
import numpy as np

from . import _rundir as rundir

#: Where a run folder keeps its calls.
CALLS_FOLDER = Path("state") / "calls"

#: The subpackages whose code the kept functions compute with (the model, the gait
#: engine, its chunking and the robustness measures): the source of every module of
#: each, with this module's, is part of every key.
#: ``results``: the outcome codes the traced programs and the kept results carry.
COMPUTING_PACKAGES = ("results", "robot", "gait")
_PACKAGE = rundir.PACKAGE_ROOT


def source_files(packages: tuple[str, ...]) -> list[Path]:
    """Every module of the named subpackages of inerjax (or the named top-level module,
    ``"results"`` for ``results.py``), in a fixed order.

    Args:
        packages: the subpackages' or modules' names (e.g. :data:`COMPUTING_PACKAGES`).

    Returns:
        The modules' paths, sorted.
    """
    paths = []
    for name in packages:
        module = _PACKAGE / f"{name}.py"
        paths += [module] if module.is_file() else list((_PACKAGE / name).glob("*.py"))
    return sorted(paths)


@functools.cache
def computing_source() -> str:
    """The SHA-256 of the computing modules' source and of the JAX, jaxlib and NumPy
    versions: a kept call is reused only by the code and libraries that made it."""
    import jaxlib

    h = hashlib.sha256()
    digest = rundir.source_digest([*source_files(COMPUTING_PACKAGES), Path(__file__).resolve()])
    h.update(digest.encode())
    h.update(f"jax {jax.__version__} jaxlib {jaxlib.__version__} numpy {np.__version__}".encode())
    return h.hexdigest()


_STORE: contextvars.ContextVar[Store | None] = contextvars.ContextVar("inerjax_store", default=None)


class Unkeyable(TypeError):
    """An argument that has no canonical encoding (the call is then not kept)."""


def _encode(h, x: Any) -> None:
    """Feed a canonical encoding of ``x`` to the hash ``h``: arrays by dtype, shape and
    bytes; numbers by ``repr`` (every digit); containers, dataclasses and NamedTuples by
    their type's name and their items in order."""
    if x is None or isinstance(x, (bool, int, float, complex, str, bytes)):
        h.update(f"{type(x).__name__}:{x!r};".encode())
    elif isinstance(x, (np.ndarray, np.generic, jax.Array)):
        a = np.ascontiguousarray(np.asarray(x))
        if a.dtype == object:
            raise Unkeyable("object arrays have no canonical encoding")
        h.update(f"array:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    elif isinstance(x, tuple) and hasattr(x, "_fields"):
        h.update(f"namedtuple:{type(x).__qualname__}:{len(x)};".encode())
        for item in x:
            _encode(h, item)
    elif isinstance(x, (tuple, list)):
        h.update(f"{type(x).__name__}:{len(x)};".encode())
        for item in x:
            _encode(h, item)
    elif isinstance(x, dict):
        h.update(f"dict:{len(x)};".encode())
        for k in sorted(x, key=repr):
            _encode(h, k)
            _encode(h, x[k])
    elif dataclasses.is_dataclass(x) and not isinstance(x, type):
        h.update(f"dataclass:{type(x).__qualname__};".encode())
        for f in dataclasses.fields(x):
            _encode(h, f.name)
            _encode(h, getattr(x, f.name))
    else:
        raise Unkeyable(f"no canonical encoding of a {type(x).__qualname__}")


class _Loader(pickle.Unpickler):
    """Unpickles NumPy's and inerjax's types and Python's plain containers only."""

    _BUILTINS = frozenset(
        {"tuple", "list", "dict", "set", "frozenset", "int", "float", "complex", "bool", "str"}
    )

    def find_class(self, module: str, name: str):
        top = module.split(".")[0]
        if top in ("numpy", "inerjax") or (module == "builtins" and name in self._BUILTINS):
            return super().find_class(module, name)
        if module == "collections" and name == "OrderedDict":
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"{module}.{name} is not a type a run keeps")


class Store:
    """The calls of one run folder (see the module docstring); ``hits`` and ``misses``
    count the calls taken from it and computed since it was opened."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder) / CALLS_FOLDER
        self.source = computing_source()
        self.hits = 0
        self.misses = 0
        # A run that starts with no kept calls is not a resumed one, though it takes its
        # own repeated calls (the same design solved by two of its runs) from the folder.
        self.resumed = self.folder.is_dir() and any(self.folder.iterdir())
        # Calls may come from several threads (a front's two ends run at once): whether
        # a thread is inside a kept call is its own, and the counts are locked.
        self._thread = threading.local()
        self._lock = threading.Lock()

    def path(self, name: str, args: tuple, kwargs: dict[str, Any]) -> Path:
        """The file of the call ``name(*args, **kwargs)``; :class:`Unkeyable` if an
        argument has no canonical encoding."""
        h = hashlib.sha256()
        _encode(h, (self.source, name, args, kwargs))
        return self.folder / f"{name}-{h.hexdigest()[:32]}.pkl"

    def load(self, path: Path) -> tuple[bool, Any]:
        """``(True, result)`` if ``path`` holds a result that can be read back."""
        try:
            return True, _Loader(io.BytesIO(path.read_bytes())).load()
        except Exception:  # missing, torn or foreign: computed again
            return False, None

    def call(self, name: str, fn: Callable, args: tuple, kwargs: dict[str, Any]) -> Any:
        """``fn(*args, **kwargs)``, from the folder when it holds it, else computed and
        kept. Calls made inside a kept call are not kept again (they are part of it)."""
        if getattr(self._thread, "inside", False):
            return fn(*args, **kwargs)
        try:
            path = self.path(name, args, kwargs)
        except Unkeyable:
            return fn(*args, **kwargs)
        found, result = self.load(path)
        if found:
            with self._lock:
                self.hits += 1
            return result
        self._thread.inside = True
        try:
            result = jax.device_get(fn(*args, **kwargs))
        finally:
            self._thread.inside = False
        with self._lock:
            self.misses += 1
        try:
            data = pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL)
        except (pickle.PicklingError, TypeError, AttributeError):
            return result  # a result that cannot be kept is computed again on a rerun
        self.folder.mkdir(parents=True, exist_ok=True)
        rundir.write_bytes(path, data)
        return result


def memoised(name: str) -> Callable[[Callable], Callable]:
    """Keep the decorated function's calls in the open :class:`Store` (:func:`kept_in`);
    without one it is the function itself.

    Args:
        name: the function's name in its files' keys (and their names).

    Returns:
        The decorator (``functools.wraps`` keeps the function's name and docstring).
    """

    def decorate(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def kept(*args, **kwargs):
            store = _STORE.get()
            if store is None:
                return fn(*args, **kwargs)
            return store.call(name, fn, args, kwargs)

        return kept

    return decorate


class Cancelled(Exception):
    """Raised inside a :class:`Background` part that was asked to stop."""


class Background:
    """``fn(stop)`` on a thread of its own, begun at once with a copy of the caller's
    context (so the open :class:`Store` keeps its calls as it keeps the caller's); for
    two independent parts of one run on a 2-core machine, where each part's calls
    leave a core idle. ``stop`` is a ``threading.Event`` that ``fn`` checks between its
    calls (raising :class:`Cancelled` once it is set). :meth:`result` waits for it;
    :meth:`cancel` (on Ctrl-C or an error in the caller) sets ``stop`` and waits for
    ``fn`` to end, so that no computation outlives the command."""

    def __init__(self, fn: Callable[[threading.Event], Any]):
        self._value: Any = None
        self._error: BaseException | None = None
        self.stop = threading.Event()
        context = contextvars.copy_context()

        def run() -> None:
            try:
                self._value = context.run(fn, self.stop)
            except BaseException as error:  # raised again in the caller by result()
                self._error = error

        self._thread = threading.Thread(target=run, name="inerjax-background")
        self._thread.start()

    def result(self) -> Any:
        """``fn``'s value, once it has returned; its exception, if it raised one."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value

    def cancel(self) -> None:
        """Ask ``fn`` to stop, and wait until it has (its result is dropped)."""
        self.stop.set()
        self._thread.join()


@contextlib.contextmanager
def kept_in(folder: str | Path | None) -> Iterator[Store | None]:
    """Keep the memoised calls made inside in ``folder``.

    Args:
        folder: the run folder (its ``state/calls/``); None: keep nothing.

    Returns:
        A context manager that yields the :class:`Store` (None without a folder), whose
        ``hits`` say how much of the run came from the folder.
    """
    if folder is None:
        yield None
        return
    store = Store(folder)
    token = _STORE.set(store)
    try:
        yield store
    finally:
        _STORE.reset(token)


def resumed_text(store: Store | None) -> str | None:
    """One line on how much of a run its folder held.

    Args:
        store: the :class:`Store` of :func:`kept_in`, or None.

    Returns:
        The line, or None when nothing came from the folder, or the run began with no
        calls kept there (a fresh run that takes its own repeated calls is no resume).
    """
    if store is None or store.hits == 0 or not store.resumed:
        return None
    total = store.hits + store.misses
    return (
        f"resumed: {store.hits} of {total} computations taken from {store.folder} "
        f"({store.misses} computed now)"
    )
