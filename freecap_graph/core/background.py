"""Work in a background thread of this process: the streaming matcher's re-checks, with
the same interface as a forked child (``core.forked.Forked``).

A thread costs no fork: forking a matcher process that holds a session took ~20 ms in the
parent (its page tables) and ~13 ms more in the child's exit, about a third of a ~80 ms
re-check, measured on the 10-person, 4-camera stream (BENCHMARKS.md). A thread shares the
caller's memory, so what it reads must not change while it runs: the caller hands it a
snapshot (``PcmCore.snapshot``). Python runs one thread at a time, so a thread overlaps
the caller only where NumPy or OpenCV release the interpreter lock; the gain is the fork's
cost, not a core.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

logger = logging.getLogger(__name__)


class Background:
    """``fn()`` running in a daemon thread, to be put in force at ``apply_at`` (as
    ``Forked``). ``result`` blocks until it is done and returns what ``fn`` returned, or
    None if it raised (``raise_errors``: the exception instead).

    Attributes:
        apply_at: when the caller puts the result in force.
        cset: the caller's context when it started (for a re-check: the camera tracks in
            view).
    """

    def __init__(self, fn: Callable[[], Any], apply_at: float = 0.0,
                 cset: set[int] | None = None) -> None:
        self.apply_at, self.cset = apply_at, cset or set()
        self._value: Any = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(fn,), daemon=True,
                                        name="freecap-background")
        self._thread.start()

    def _run(self, fn: Callable[[], Any]) -> None:
        try:
            self._value = fn()
        except BaseException as e:                     # noqa: BLE001 - handed to result()
            self._error = e

    def done(self) -> bool:
        """``fn`` has returned or raised: ``result`` will not wait."""
        return not self._thread.is_alive()

    def result(self, raise_errors: bool = False) -> Any:
        self._thread.join()
        if self._error is None:
            return self._value
        if raise_errors:
            raise self._error
        logger.warning("background work failed: %r", self._error, exc_info=self._error)
        return None
