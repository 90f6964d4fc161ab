"""Work of the streaming matcher that runs beside it, in a forked child process.

A child is a copy-on-write snapshot of the matcher at the moment of the fork, so it needs
no state sent to it; only its result (pickled) comes back through a pipe. Children are
niced: the per-frame path of the parent goes first.
"""

from __future__ import annotations

import os
import pickle
import select
from collections.abc import Callable
from typing import Any


def can_fork() -> bool:
    return hasattr(os, "fork")


class Forked:
    """``fn()`` running in a forked child, to be put in force at ``apply_at`` (a frame
    index or a LiDAR time, the caller's choice). ``result`` blocks until the child is done
    and returns what ``fn`` returned, or None if the child failed.

    Attributes:
        apply_at: when the caller puts the result in force.
        cset: the caller's context at the fork (for a re-check: the camera tracks in view).
    """

    def __init__(self, fn: Callable[[], Any], apply_at: float,
                 cset: set[int] | None = None) -> None:
        self.apply_at, self.cset = apply_at, cset or set()
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:                                   # child: compute, send, leave at once
            code = 0
            try:
                os.close(r)
                os.nice(10)                            # background work: frames go first
                data = pickle.dumps(fn(), protocol=pickle.HIGHEST_PROTOCOL)
            except BaseException:                      # noqa: BLE001 - reported as None
                data, code = pickle.dumps(None), 1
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

    def result(self) -> Any:
        try:
            with os.fdopen(self.fd, "rb") as f:
                data = f.read()
        finally:
            os.waitpid(self.pid, 0)
        try:
            return pickle.loads(data) if data else None
        except Exception:                              # noqa: BLE001 - a truncated reply
            return None
