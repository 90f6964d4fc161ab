"""Every fuzz test runs with a bounded address space (``helpers.memory_headroom``): a
reader that trusts a header's huge count fails the test with MemoryError instead of
being killed by the OOM killer."""

from __future__ import annotations

import pytest

from tests.fuzz.helpers import memory_headroom


@pytest.fixture(autouse=True)
def _bounded_memory():
    with memory_headroom():
        yield
