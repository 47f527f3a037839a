"""How a call of the gait engine is cut up: its designs into chunks of the compiled
batch, a chunk's designs over the devices, and the chunks over host threads.

:mod:`inerjax.engine` solves any number of designs with one compiled program of a fixed
batch: :func:`chunks` splits a call into the fewest chunks of even sizes, :func:`layout`
places a chunk's designs in the padded batch (spread over the local devices), and
:data:`THREADS` chunks run at once (XLA runs two calls of one compiled program
concurrently, each on its own core).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import contextvars
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

__all__ = ["THREADS", "chunks", "in_threads", "layout", "one_thread"]


def _threads() -> int:
    text = os.environ.get("INERJAX_THREADS", "").strip()
    if text:
        try:
            return max(int(text), 1)
        except ValueError:
            raise ValueError(f"INERJAX_THREADS must be an integer >= 1, got {text!r}") from None
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not Linux
        return max(os.cpu_count() or 1, 1)


#: Host threads that run a call's chunks at once: ``$INERJAX_THREADS``, by default one a
#: core this process may use. Every chunk is one call of the same compiled program, and
#: a design's result does not depend on its chunk (``tests/test_gait.py``).
THREADS = _threads()


def chunks(n: int, size: int) -> list[np.ndarray]:
    """The designs ``0 .. n-1`` as the fewest chunks of at most ``size``, of even sizes
    (a batch waits for its slowest member: 3 + 2, not 4 + 1). A call of ``size`` or
    fewer stays one chunk: split in two, each half costs about what the whole does (a
    vmapped member costs little beside the batch's loops), so a second thread would
    gain nothing."""
    return np.array_split(np.arange(n), -(-n // size))


def layout(m: int, size: int, devices: int) -> tuple[np.ndarray, np.ndarray]:
    """Where the ``m <= size`` designs of a chunk go in the padded batch of ``size``
    slots, ``size / devices`` a device: spread evenly over the devices (4 designs on 2
    devices are 2 and 2, so both work), each device's spare slots a copy of its last
    design (no slower member than its own). Returns ``src`` (size,), the design each
    slot solves, and ``slots`` (m,), the slot of each design."""
    per_device, share = size // devices, -(-m // devices)
    slots = np.array([i // share * per_device + i % share for i in range(m)])
    src = np.full(size, m - 1)
    for k in range(devices):
        mine = np.arange(k * share, min((k + 1) * share, m))
        if mine.size:
            src[k * per_device : (k + 1) * per_device] = mine[-1]
            src[k * per_device : k * per_device + mine.size] = mine
    return src, slots


_ONE_THREAD = contextvars.ContextVar("inerjax_one_thread", default=False)


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Inside, :func:`in_threads` runs its calls one after the other on the calling
    thread (the same calls, the same results): for work that should take one core only,
    beside a run that has the others (a front's checks made ahead)."""
    token = _ONE_THREAD.set(True)
    try:
        yield
    finally:
        _ONE_THREAD.reset(token)


def in_threads(fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
    """``[fn(item) for item in items]``, on up to :data:`THREADS` host threads at once
    (each ``fn`` a call of a compiled program that waits for its result: XLA runs calls
    from different threads concurrently, one a core; one thread inside
    :func:`one_thread`). The order is kept, and a result does not depend on the thread
    it ran on."""
    items = list(items)
    if len(items) <= 1 or THREADS == 1 or _ONE_THREAD.get():
        return [fn(item) for item in items]
    with concurrent.futures.ThreadPoolExecutor(min(THREADS, len(items))) as pool:
        return list(pool.map(fn, items))
