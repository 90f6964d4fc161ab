"""``Background``: work in a thread with ``Forked``'s interface."""

from __future__ import annotations

import threading

import pytest

from freecap_graph.core.background import Background


def test_result_done_and_context():
    gate = threading.Event()
    job = Background(lambda: (gate.wait(5), 42)[1], apply_at=7, cset={3})
    assert not job.done()                    # still waiting on the gate
    assert job.apply_at == 7 and job.cset == {3}
    gate.set()
    assert job.result() == 42 and job.done()
    assert job.result() == 42                # (asking again gives the same)


def test_runs_in_another_thread():
    job = Background(threading.get_ident)
    assert job.result() != threading.get_ident()


def test_a_failure_is_none_or_raised():
    def boom():
        raise KeyError("bad")
    assert Background(boom).result() is None     # background use: failure is None
    with pytest.raises(KeyError, match="bad"):
        Background(boom).result(raise_errors=True)
