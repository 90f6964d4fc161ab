"""Fuzzing ``read_session``: a mutated ``session.yaml`` or ``.npz`` gives a session or one
``InputError``, never another exception.

The ``@example`` rows are the crashes this fuzzer found (each raised something other than
``InputError`` before its reader was fixed).
"""

from __future__ import annotations

import atexit
import copy
import shutil
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import yaml
from hypothesis import example, given
from hypothesis import strategies as st

from freecap_graph.core.types import Session
from freecap_graph.io.session import read_session, write_session
from tests.conftest import make_random_session
from tests.fuzz.helpers import (
    DELETE,
    SPECIAL_NUMBERS,
    YAML_SNIPPETS,
    YAML_VALUES,
    arrays,
    fuzz_settings,
    leaf_paths,
    mutate_bytes,
    npy_claiming,
    result_or_input_error,
    scratch_dir,
    set_path,
)


def _make_template() -> Path:
    root = Path(tempfile.mkdtemp(prefix="freecap-fuzz-template-"))
    atexit.register(shutil.rmtree, root, True)
    d = write_session(make_random_session(persons=1, frames=3, cams=1), root / "session")
    assert isinstance(read_session(d), Session)
    return d


TEMPLATE = _make_template()
MANIFEST_PATHS = leaf_paths(yaml.safe_load((TEMPLATE / "session.yaml").read_text()))
NPZ_FILES = ("lidar/people.npz", "lidar/scans.npz", "cameras/cam0.npz", "ground_truth.npz")


def _keys(rel: str) -> list[str]:
    with np.load(TEMPLATE / rel) as z:
        return sorted(z.files)


NPZ_KEYS = [(rel, k) for rel in NPZ_FILES for k in _keys(rel)]


def _copy(scratch: Path) -> Path:
    d = scratch / "s"
    shutil.copytree(TEMPLATE, d)
    return d


def _check(d: Path) -> None:
    out = result_or_input_error(read_session, d)
    assert out is None or isinstance(out, Session)


EDITS = st.lists(st.tuples(st.sampled_from(MANIFEST_PATHS),
                           st.one_of(st.just(DELETE), YAML_VALUES, SPECIAL_NUMBERS)),
                 min_size=1, max_size=3)


@fuzz_settings(60)
@given(edits=EDITS)
@example(edits=[(("units",), "m")])  # AttributeError: 'str' has no .get
@example(edits=[(("lidar",), [1, 2])])  # AttributeError: 'list' has no .get
@example(edits=[(("lidar", "rate_hz"), 10**400)])  # OverflowError in math.isfinite
@example(edits=[(("cameras", 0, "keypoint_convention"), [1])])  # TypeError: unhashable
@example(edits=[(("cameras", 0, "intrinsics", "K"), [[10**400, 0, 1], [0, 1, 1], [0, 0, 1]])])
@example(edits=[(("cameras",), {"a": 1})])
@example(edits=[(("cameras", 0, "observations"), "a\x00b.npz")])  # ValueError: NUL byte
@example(edits=[(("lidar", "scans"), "x" * 5000)])  # OSError: file name too long
def test_manifest_value_mutations(edits):
    with scratch_dir() as scratch:
        d = _copy(scratch)
        m = yaml.safe_load((d / "session.yaml").read_text())
        for path, value in edits:
            if path in leaf_paths(m):  # an earlier edit may have removed it
                set_path(m, path, value if value is DELETE else copy.deepcopy(value))
        (d / "session.yaml").write_text(yaml.safe_dump(m, allow_unicode=True))
        _check(d)


@fuzz_settings(30)
@given(recording=YAML_VALUES)
@example(recording={"cameras": 5})  # TypeError: int is not iterable
@example(recording={"level_T": 10**400})  # OverflowError
@example(recording={"cameras": [{"id": "c", "source": [1]}]})
def test_recording_entry(recording):
    with scratch_dir() as scratch:
        d = _copy(scratch)
        m = yaml.safe_load((d / "session.yaml").read_text())
        m["recording"] = recording
        (d / "session.yaml").write_text(yaml.safe_dump(m, allow_unicode=True))
        _check(d)


@fuzz_settings(50)
@given(line=st.integers(0, 200), snippet=YAML_SNIPPETS)
@example(line=2, snippet="2001-02-30")  # ValueError from PyYAML's date constructor
def test_manifest_snippets(line, snippet):
    with scratch_dir() as scratch:
        d = _copy(scratch)
        lines = (d / "session.yaml").read_text().splitlines()
        i = line % len(lines)
        key, sep, _ = lines[i].partition(": ")
        lines[i] = f"{key}: {snippet}" if sep else snippet
        (d / "session.yaml").write_text("\n".join(lines))
        _check(d)


@fuzz_settings(30)
@given(data=st.data())
def test_manifest_bytes(data):
    with scratch_dir() as scratch:
        d = _copy(scratch)
        p = d / "session.yaml"
        p.write_bytes(mutate_bytes(p.read_bytes(), data))
        _check(d)


def _rewrite(path: Path, key: str, new) -> None:
    with np.load(path) as z:
        arrs = {k: z[k] for k in z.files}
    if new is DELETE:
        del arrs[key]
    else:
        arrs[key] = new
    with open(path, "wb") as f:
        np.savez(f, **arrs)


@fuzz_settings(60)
@given(file_key=st.sampled_from(NPZ_KEYS), new=st.one_of(st.just(DELETE), arrays()))
def test_npz_arrays_replaced(file_key, new):
    rel, key = file_key
    with scratch_dir() as scratch:
        d = _copy(scratch)
        _rewrite(d / rel, key, new)
        _check(d)


RETYPES = st.sampled_from([np.float32, np.float16, np.int8, np.uint64, np.bool_,
                           np.complex64, "<U8", np.int64, np.float64])


@fuzz_settings(60)
@given(file_key=st.sampled_from(NPZ_KEYS), value=SPECIAL_NUMBERS, index=st.integers(0, 10**6),
       everywhere=st.booleans(), dtype=st.one_of(st.none(), RETYPES), flatten=st.booleans())
def test_npz_values_poisoned(file_key, value, index, everywhere, dtype, flatten):
    """Each array keeps its shape (or is flattened) but gets NaN/inf/huge/negative values
    in one element or all, and optionally another dtype."""
    rel, key = file_key
    with scratch_dir() as scratch:
        d = _copy(scratch)
        with np.load(d / rel) as z:
            a = np.array(z[key])
        with np.errstate(all="ignore"):
            if dtype is not None:
                try:
                    a = a.astype(dtype)
                except (ValueError, TypeError):
                    pass  # e.g. camera ids as numbers: keep the dtype
            if a.size:
                try:
                    if everywhere:
                        a[...] = value
                    else:
                        a.reshape(-1)[index % a.size] = value
                except (ValueError, TypeError, OverflowError):
                    pass  # the value does not fit the dtype: keep the array as is
            if flatten:
                a = a.reshape(-1)
        _rewrite(d / rel, key, a)
        _check(d)


@fuzz_settings(30)
@given(rel=st.sampled_from(NPZ_FILES), data=st.data())
def test_npz_bytes(rel, data):
    with scratch_dir() as scratch:
        d = _copy(scratch)
        (d / rel).write_bytes(mutate_bytes((d / rel).read_bytes(), data))
        _check(d)


@fuzz_settings(20)
@given(file_key=st.sampled_from(NPZ_KEYS),
       shape=st.lists(st.sampled_from([0, 1, 3, 24, 10**11, 2**62]), max_size=4).map(tuple))
@example(file_key=("cameras/cam0.npz", "keypoints_px"), shape=(10**11, 3))  # MemoryError
@example(file_key=("cameras/cam0.npz", "keypoints_px"), shape=None)  # SyntaxError (header)
def test_npz_member_header_claims_any_shape(file_key, shape):
    rel, key = file_key
    with scratch_dir() as scratch:
        d = _copy(scratch)
        with np.load(d / rel) as z:
            arrs = {k: z[k] for k in z.files if k != key}
        with zipfile.ZipFile(d / rel, "w") as zf:
            for k, a in arrs.items():
                with zf.open(f"{k}.npy", "w") as f:
                    np.lib.format.write_array(f, a, allow_pickle=False)
            bad = "{'descr'( '<f8', 'fortran_order': False, 'shape': (3,), }"
            zf.writestr(f"{key}.npy", npy_claiming(shape or (), "<f8",
                                                   header=None if shape is not None else bad))
        _check(d)
