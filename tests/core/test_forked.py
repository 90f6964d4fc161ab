"""Forked children: the background re-checks' ``Forked`` and the two-core ``fork_map``."""

from __future__ import annotations

import os

import numpy as np
import pytest

from freecap_graph.core.forked import ChildError, Forked, can_fork, fork_map

pytestmark = pytest.mark.skipif(not can_fork(), reason="needs os.fork")


def _square_and_pid(x):
    return x * x, os.getpid()


def test_fork_map_keeps_order_and_runs_in_children():
    out = fork_map(2)(_square_and_pid, range(7))
    assert [v for v, _ in out] == [x * x for x in range(7)]
    assert os.getpid() not in {pid for _, pid in out}


def test_fork_map_of_one_worker_runs_in_this_process():
    out = fork_map(1)(_square_and_pid, [3])
    assert out == [(9, os.getpid())]
    with pytest.raises(ValueError, match="at least 1"):
        fork_map(0)


def test_a_child_sees_the_parent_data_without_it_being_sent():
    big = np.arange(2_000_000, dtype=np.float64)   # in the parent's memory only
    out = fork_map(2)(lambda i: float(big[i::2].sum()), [0, 1])
    assert out == [float(big[0::2].sum()), float(big[1::2].sum())]


def _fails(x):
    if x == 2:
        raise KeyError(f"bad item {x}")
    return x


def test_an_error_in_a_child_is_raised_in_the_parent():
    with pytest.raises(KeyError, match="bad item 2"):
        fork_map(2)(_fails, range(5))


class _Unpicklable(Exception):
    def __reduce__(self):
        raise TypeError("no pickling")


def test_an_unpicklable_error_comes_back_as_child_error_with_its_traceback():
    def boom():
        raise _Unpicklable("deep")

    with pytest.raises(ChildError, match="_Unpicklable"):
        Forked(boom, nice=0).result(raise_errors=True)
    assert Forked(boom, nice=0).result() is None     # background use: failure is None
