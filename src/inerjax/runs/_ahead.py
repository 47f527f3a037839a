"""Work done ahead: results a run will ask for later, computed on a thread of their own
at the lowest CPU priority while the run goes on.

A front on a 2-core machine leaves a core idle now and then (a batched optimiser run
whose starts have mostly finished, a run waiting for another). :class:`Ahead` fills
that time with calls whose arguments are known before their results are needed (the
step-down checks of designs already found). Its thread runs at nice 19 on Linux, so it
takes what the run leaves and little else (elsewhere at the normal priority). A result
is the call's own (the same pure function of the same arguments, to the bit), wherever
and whenever it ran: :meth:`Ahead.take` returns it, waiting for it while it is
running, or tells the caller to make the call itself where it was never started.
"""

from __future__ import annotations

import contextvars
import os
import sys
import threading
from collections.abc import Callable, Hashable
from typing import Any

#: The nice value of the thread of :class:`Ahead` (Linux: the lowest priority).
NICE = 19


def _lowest_priority() -> None:
    """This thread, and the threads it starts, at nice ``NICE`` (Linux only: there a
    thread's id is a process id for ``setpriority``; elsewhere nothing changes)."""
    if sys.platform.startswith("linux"):
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), NICE)
        except OSError:  # not permitted here: the normal priority then
            pass


class Ahead:
    """Calls of ``fn`` made ahead, one at a time, in the order added, on one thread
    (with a copy of the creator's context: the open run folder keeps its calls).

    ``add(key, *args)`` queues ``fn(*args)`` under ``key`` (once a key); ``take(key)``
    returns its result (its exception, raised again), waiting for it while it runs; a
    call still queued is taken off the queue, for the caller to make at its own priority
    and on its own threads. :meth:`stop` drops the queue; :meth:`close` also waits for
    the call running, if any.
    """

    def __init__(self, fn: Callable[..., Any]):
        self._fn = fn
        self._cond = threading.Condition()
        self._queue: dict[Hashable, tuple] = {}  # key -> args, in the order added
        self._running: Hashable | None = None
        self._done: dict[Hashable, tuple[bool, Any]] = {}  # key -> (ok, value or error)
        self._closed = False
        context = contextvars.copy_context()
        self._thread = threading.Thread(
            target=context.run, args=(self._work,), name="inerjax-ahead"
        )
        self._thread.start()

    def add(self, key: Hashable, *args) -> None:
        """Queue ``fn(*args)`` under ``key``, unless that key was added before."""
        with self._cond:
            seen = key in self._queue or key in self._done or key == self._running
            if not (seen or self._closed):
                self._queue[key] = args
                self._cond.notify_all()

    def started(self, key: Hashable) -> bool:
        """Whether ``key``'s call is running or done here (:meth:`take` then returns it):
        a caller with other work does that first, and gets this one last."""
        with self._cond:
            return key == self._running or key in self._done

    def take(self, key: Hashable) -> tuple[bool, Any]:
        """``(True, result)`` of ``key``'s call made here (its exception raised again),
        waiting for it while it runs; ``(False, None)`` where it was not made here (a
        call still queued is taken off the queue): the caller then makes it itself."""
        with self._cond:
            self._queue.pop(key, None)
            while self._running == key:
                self._cond.wait()
            done = self._done.get(key)
        if done is None:
            return False, None
        ok, value = done
        if not ok:
            raise value
        return True, value

    def stop(self) -> None:
        """Drop what is queued and start nothing more; the call running goes on (its
        result is kept): for a caller that now has the cores' work for itself."""
        with self._cond:
            self._closed = True
            self._queue.clear()
            self._cond.notify_all()

    def close(self) -> None:
        """:meth:`stop`, and wait for the call running, if any."""
        self.stop()
        self._thread.join()

    def _work(self) -> None:
        _lowest_priority()
        while True:
            with self._cond:
                while not (self._queue or self._closed):
                    self._cond.wait()
                if self._closed:
                    return
                key = next(iter(self._queue))
                args = self._queue.pop(key)
                self._running = key
            done: tuple[bool, Any] = (False, RuntimeError("the call made ahead did not end"))
            try:
                done = (True, self._fn(*args))
            except Exception as error:  # raised again by take()
                done = (False, error)
            finally:
                with self._cond:
                    self._done[key] = done
                    self._running = None
                    self._cond.notify_all()
