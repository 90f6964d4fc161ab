"""A child forked after torch ran on its OpenMP pool can still run torch (it hung before
``learned/__init__.py`` set one thread in forked children)."""

from __future__ import annotations

import os
import time

import pytest

torch = pytest.importorskip("torch")

import learned  # noqa: E402,F401 - registers the fork hook


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_torch_in_a_child_forked_after_torch_ran_in_parallel():
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        x = torch.randn(1500, 1500)
        float((x.clone() @ x).sum())                     # the OpenMP pool is up
        pid = os.fork()
        if pid == 0:                                     # child: a parallel op, then leave
            code = 1
            try:
                z = torch.randn(2500, 2500).clone() * 2.0
                code = 0 if torch.get_num_threads() == 1 and float(z.abs().sum()) > 0 else 1
            finally:
                os._exit(code)
        deadline = time.time() + 30
        while time.time() < deadline:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            time.sleep(0.05)
        else:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
            pytest.fail("the forked child hung in torch")
        assert os.waitstatus_to_exitcode(status) == 0
    finally:
        torch.set_num_threads(threads)
