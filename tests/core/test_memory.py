"""Process-tree memory for benchmarks (PSS of this process and its forked children)."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from freecap_graph.core.memory import TreeMemorySampler, descendants, tree_pss_mb

linux = pytest.mark.skipif(not os.path.exists("/proc/self/smaps_rollup"), reason="needs /proc")


@linux
def test_a_forked_child_is_in_the_tree_and_its_own_pages_count():
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                               # child: 200 MB of its own, then wait
        a = np.ones(25_000_000)                # (written: its own pages)
        os.write(w, b"x")
        time.sleep(3)
        os._exit(int(a[0]) - 1)
    try:
        os.read(r, 1)
        assert pid in descendants(os.getpid())
        before = tree_pss_mb(os.getpid())
        with TreeMemorySampler(period_s=0.05) as m:
            time.sleep(0.2)
        after = tree_pss_mb(os.getpid())
        assert m.max_processes >= 2
        # the child's 200 MB are its own, and in the tree's peak once: the peak is the
        # tree's PSS (read just before and after), not that plus the child again (the
        # bounds hold however many other children the test process has at the time)
        assert tree_pss_mb(pid) > 150
        assert m.peak_mb > min(before, after) - 50
        assert m.peak_mb < max(before, after) + 100
    finally:
        os.kill(pid, 9)
        os.waitpid(pid, 0)


def test_without_proc_the_figure_is_nan(monkeypatch):
    from pathlib import Path

    from freecap_graph.core import memory
    monkeypatch.setattr(memory, "_PROC", Path("/nonexistent-proc"))
    assert math.isnan(tree_pss_mb())
    with TreeMemorySampler(period_s=0.01) as m:
        pass
    assert math.isnan(m.peak_mb) and m.max_processes == 0
