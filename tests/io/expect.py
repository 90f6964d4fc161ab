"""A shared check of the io tests: a call raises ``InputError`` naming a field."""

from __future__ import annotations

import pytest

from freecap_graph.io.errors import InputError


def expect_input_error(call, field: str, words: str) -> InputError:
    """``call()`` raises an ``InputError`` on ``field`` whose reason contains ``words``."""
    with pytest.raises(InputError) as ei:
        call()
    assert ei.value.field == field, str(ei.value)
    assert words in ei.value.reason, str(ei.value)
    return ei.value
