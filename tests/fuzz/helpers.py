"""Shared pieces of the reader fuzz tests: settings, value strategies, the oracle.

The oracle (``result_or_input_error``): a reader given any input returns a result or raises
one ``InputError`` whose message is a single line naming the file; any other exception
fails the test (hypothesis then shrinks the input to a small example).

Size: each test file runs in a few seconds with the default settings. For a longer hunt,
``FREECAP_FUZZ_LONG=1`` multiplies the example counts by ``FREECAP_FUZZ_SCALE`` (default
50) and draws fresh random inputs each run (not derandomized).
"""

from __future__ import annotations

import contextlib
import math
import os
import resource
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from freecap_graph.io.errors import InputError

LONG = os.environ.get("FREECAP_FUZZ_LONG", "") not in ("", "0")
SCALE = int(os.environ.get("FREECAP_FUZZ_SCALE", "50")) if LONG else 1


def fuzz_settings(max_examples: int) -> settings:
    """Fast, reproducible settings (``max_examples`` scaled up in the long profile)."""
    return settings(max_examples=max_examples * SCALE, deadline=None, derandomize=not LONG,
                    database=None, print_blob=True,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture,
                                           HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much])


def result_or_input_error(fn: Callable[..., Any], *args: Any, **kw: Any) -> Any:
    """``fn(*args, **kw)``, or None when it raised a one-line ``InputError``.

    Any other exception propagates (the fuzz test fails on it)."""
    try:
        return fn(*args, **kw)
    except InputError as e:
        msg = str(e)
        assert "\n" not in msg, f"InputError message spans lines: {msg!r}"
        assert e.path and e.field and e.reason, f"InputError lacks path/field/reason: {msg!r}"
        return None


@contextlib.contextmanager
def scratch_dir() -> Iterator[Path]:
    """A fresh temporary folder per example (hypothesis cannot use ``tmp_path`` per
    example: the fixture is shared by every example of a test)."""
    d = Path(tempfile.mkdtemp(prefix="freecap-fuzz-"))
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


@contextlib.contextmanager
def memory_headroom(extra_bytes: int = 2 << 30) -> Iterator[None]:
    """Cap the address space at its current size plus ``extra_bytes`` (Linux), so that a
    reader trusting a header's huge count raises MemoryError (a failure the fuzzer reports)
    instead of being killed by the OOM killer."""
    try:
        with open("/proc/self/status") as f:
            vm = next(int(ln.split()[1]) * 1024 for ln in f if ln.startswith("VmSize:"))
    except (OSError, StopIteration):
        yield
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = vm + extra_bytes
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


# --- values -----------------------------------------------------------------------------

#: numbers that break parsers and range checks: signs, zero, NaN/inf, float32/64 limits,
#: integers beyond float and int64 range
SPECIAL_NUMBERS = st.sampled_from([0, -1, 1, 0.0, -0.0, 1e-320, 1e308, -1e308, 3.5e38,
                                   math.nan, math.inf, -math.inf, 2**63, -(2**63) - 1,
                                   10**400, -(10**400)])
NUMBERS = st.one_of(SPECIAL_NUMBERS, st.integers(), st.floats())
SCALARS = st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=8))

#: any JSON/YAML-representable value, nested a little
YAML_VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text(max_size=6), inner, max_size=4)),
    max_leaves=10)

#: YAML text that PyYAML reads as something surprising (a bad date, a recursive alias, a
#: python tag, a mapping with non-string keys)
YAML_SNIPPETS = st.sampled_from([
    "2001-02-30", "2001-13-01 25:61:61", "&a [*a]", "!!python/object:os.system x",
    "{1: 2, a: b, [1]: c}", "{? [1, 2] : x}", "!!binary 'x'", "!!float 'abc'", "!!int x",
    "1e999", "-.inf", ".nan", "0x1F", "0o17", "1_000", "~", "''", "\"\\x00\"", "[[[[[]]]]]",
    "!!timestamp 2001-02-30", "{a: *b}", "%YAML 1.3\n---\nx", "!!set {a, b}",
])

ARRAY_DTYPES = st.sampled_from([np.float64, np.float32, np.float16, np.int64, np.int32,
                                np.uint8, np.bool_, np.complex128, "<U3", "<M8[s]",
                                "<m8[s]", "S4"])


def arrays(max_dims: int = 4, max_side: int = 4) -> st.SearchStrategy[np.ndarray]:
    """Arrays of any dtype (numbers, strings, datetimes, raw bytes) and a small shape."""
    return ARRAY_DTYPES.flatmap(lambda dt: hnp.arrays(
        dt, hnp.array_shapes(min_dims=0, max_dims=max_dims, min_side=0, max_side=max_side)))


def _unused_poison(arr: np.ndarray, value: float, where: st.DataObject) -> np.ndarray:
    """``arr`` (same shape) with one element, or all, set to ``value`` (cast as it can)."""
    out = np.array(arr, copy=True)
    if out.size == 0:
        return out
    with np.errstate(all="ignore"), contextlib.suppress(ValueError, TypeError, OverflowError):
        if where.draw(st.booleans(), label="poison all"):
            out[...] = value
        else:
            i = where.draw(st.integers(0, out.size - 1), label="poison index")
            out.reshape(-1)[i] = value
    return out


def npy_claiming(shape: tuple[int, ...], dtype: str = "<f4", body: bytes = b"",
                 header: str | None = None) -> bytes:
    """A ``.npy`` file whose header claims ``shape`` of ``dtype`` (or is the text
    ``header``) but holds only ``body``."""
    if header is None:
        header = repr({"descr": dtype, "fortran_order": False, "shape": tuple(shape)})
    header = header.encode("utf-8", "replace")
    pad = 64 - (10 + len(header) + 1) % 64
    header += b" " * pad + b"\n"
    return b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + body


def mutate_bytes(data: bytes, draw: st.DataObject) -> bytes:
    """Truncate, flip, insert or delete bytes of ``data``."""
    how = draw.draw(st.sampled_from(["truncate", "flip", "insert", "delete"]), label="bytes")
    n = len(data)
    i = draw.draw(st.integers(0, max(n - 1, 0)), label="at")
    if how == "truncate":
        return data[:i]
    if how == "flip" and n:
        return data[:i] + bytes([data[i] ^ draw.draw(st.integers(1, 255))]) + data[i + 1:]
    if how == "insert":
        return data[:i] + draw.draw(st.binary(min_size=1, max_size=16)) + data[i:]
    k = draw.draw(st.integers(1, 16), label="delete count")
    return data[:i] + data[i + k:]


def leaf_paths(obj: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path of a nested dict/list (inner nodes and leaves)."""
    out = [prefix] if prefix else []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += leaf_paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += leaf_paths(v, prefix + (i,))
    return out


_DELETE = object()


def set_path(obj: Any, path: tuple, value: Any) -> None:
    """Set (or, for ``DELETE``, remove) ``obj[path[0]][path[1]]...`` in place."""
    for k in path[:-1]:
        obj = obj[k]
    if value is _DELETE:
        del obj[path[-1]]
    else:
        obj[path[-1]] = value


DELETE = _DELETE


def edited(doc: Any, edits) -> Any:
    """A deep copy of ``doc`` with each ``(path, value)`` of ``edits`` applied where the
    path is one of its leaves (``DELETE`` removes it)."""
    import copy

    doc = copy.deepcopy(doc)
    for path, value in edits:
        if path in leaf_paths(doc):
            set_path(doc, path, value if value is DELETE else copy.deepcopy(value))
    return doc
