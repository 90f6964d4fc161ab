"""Work in forked child processes: the streaming matcher's background re-checks, and a
``map`` over the two cores for independent pieces of a batch run (PCM per camera, graph
chunks).

A child is a copy-on-write snapshot of the parent at the moment of the fork, so it needs
no input sent to it (a session of several GB costs nothing to hand over); only its result
(pickled) comes back through a pipe. POSIX only: ``can_fork`` says whether it is there.
"""

from __future__ import annotations

import os
import pickle
import select
import traceback
from collections.abc import Callable, Iterable, Sequence
from typing import Any


def can_fork() -> bool:
    return hasattr(os, "fork")


def usable_cores() -> int:
    """The cores this process may run on (at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class ChildError(RuntimeError):
    """A forked child raised; the message carries its traceback."""


class Forked:
    """``fn()`` running in a forked child, to be put in force at ``apply_at`` (a frame
    index or a LiDAR time, the caller's choice). ``result`` blocks until the child is done
    and returns what ``fn`` returned, or None if the child failed (``raise_errors``: the
    child's exception instead).

    Attributes:
        apply_at: when the caller puts the result in force.
        cset: the caller's context at the fork (for a re-check: the camera tracks in view).
    """

    def __init__(self, fn: Callable[[], Any], apply_at: float = 0.0,
                 cset: set[int] | None = None, nice: int = 10) -> None:
        self.apply_at, self.cset = apply_at, cset or set()
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:                                   # child: compute, send, leave at once
            code = 0
            try:
                os.close(r)
                if nice:
                    os.nice(nice)                      # background work: the parent goes first
                data = pickle.dumps((True, fn()), protocol=pickle.HIGHEST_PROTOCOL)
            except BaseException as e:                 # noqa: BLE001 - sent to the parent
                code = 1
                try:
                    data = pickle.dumps((False, e))
                except Exception:                      # noqa: BLE001 - an unpicklable error
                    data = pickle.dumps((False, ChildError(traceback.format_exc())))
            try:
                with os.fdopen(w, "wb") as f:
                    f.write(data)
            finally:
                os._exit(code)
        os.close(w)
        self.pid, self.fd = pid, r

    def done(self) -> bool:
        """The child has answered (or died): ``result`` will not wait."""
        return bool(select.select([self.fd], [], [], 0)[0])

    def result(self, raise_errors: bool = False) -> Any:
        try:
            with os.fdopen(self.fd, "rb") as f:
                data = f.read()
        finally:
            _, status = os.waitpid(self.pid, 0)
        try:
            ok, value = pickle.loads(data)
        except Exception:                              # noqa: BLE001 - a truncated reply
            ok, value = False, ChildError(f"child {self.pid} died (wait status {status})")
        if ok:
            return value
        if raise_errors:
            raise value
        return None


def fork_map(workers: int) -> Callable[[Callable, Iterable], list]:
    """A ``map_fn(fn, items)`` that runs ``fn(item)`` in forked children, at most
    ``workers`` at a time, and returns the results in order; an exception in a child is
    raised in the parent. The built-in ``map`` (as a list) where forking is not
    available or ``workers`` is 1."""
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if workers == 1 or not can_fork():
        return lambda fn, items: list(map(fn, items))

    def map_fn(fn: Callable, items: Iterable) -> list:
        todo: Sequence = list(items)
        out: list = [None] * len(todo)
        running: dict[int, Forked] = {}
        nxt = 0
        try:
            while nxt < len(todo) or running:
                while nxt < len(todo) and len(running) < workers:
                    running[nxt] = Forked(lambda i=nxt: fn(todo[i]), nice=0)
                    nxt += 1
                ready = select.select([f.fd for f in running.values()], [], [])[0]
                for i in [i for i, f in running.items() if f.fd in ready]:
                    out[i] = running.pop(i).result(raise_errors=True)
        finally:
            for f in running.values():                 # an error: do not leave zombies
                try:
                    os.kill(f.pid, 9)
                    f.result()
                except OSError:
                    pass
        return out

    return map_fn
