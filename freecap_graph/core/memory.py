"""Peak memory of a process tree, for benchmarks: this process and its forked children
(the streaming matchers, their re-checks) together.

Resident set sizes cannot be added up across forked processes: a child shares its
parent's pages until either writes them, so each would count the whole session again.
The proportional set size (PSS, Linux ``/proc/<pid>/smaps_rollup``) splits every shared
page among the processes that map it, so the sum over the tree is the memory the tree
really holds. Sampled by a background thread; where ``/proc`` is not there the sampler
reports NaN.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

_PROC = Path("/proc")


def _children(pid: int) -> list[int]:
    out = []
    try:
        for task in (_PROC / str(pid) / "task").iterdir():
            try:
                out += [int(c) for c in (task / "children").read_text().split()]
            except (OSError, ValueError):
                continue
    except OSError:
        pass
    return out


def descendants(pid: int) -> list[int]:
    """``pid`` and every live process below it."""
    seen, todo = [], [pid]
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.append(p)
        todo += _children(p)
    return seen


def pss_kb(pid: int) -> int | None:
    """Proportional set size of ``pid`` in kB (None if it is gone or unreadable)."""
    try:
        for line in (_PROC / str(pid) / "smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def tree_pss_mb(pid: int | None = None) -> float:
    """PSS of ``pid`` (default: this process) and its descendants now, MB (NaN: no /proc)."""
    pid = os.getpid() if pid is None else pid
    vals = [v for v in (pss_kb(p) for p in descendants(pid)) if v is not None]
    return sum(vals) / 1024.0 if vals else float("nan")


class TreeMemorySampler:
    """Context manager: the peak of ``tree_pss_mb`` while it is open, sampled every
    ``period_s`` (``peak_mb``; NaN where ``/proc`` is not available) and the largest number
    of processes seen (``max_processes``)."""

    def __init__(self, period_s: float = 0.25) -> None:
        self.period_s = period_s
        self.peak_mb = float("nan")
        self.max_processes = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def sample(self) -> None:
        pids = descendants(os.getpid())
        vals = [v for v in (pss_kb(p) for p in pids) if v is not None]
        if vals:
            mb = sum(vals) / 1024.0
            self.peak_mb = mb if not self.peak_mb >= mb else self.peak_mb
            self.max_processes = max(self.max_processes, len(vals))

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.sample()

    def __enter__(self) -> TreeMemorySampler:
        self.sample()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.sample()
