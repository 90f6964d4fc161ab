"""Fuzzing the point-cloud readers (``.pcd``, ``.ply``, ``.npy``, ``.npz``, KITTI ``.bin``):
a mutated header or a truncated body gives (N, 3) float32 finite points or one
``InputError``, never another exception.

The ``@example`` rows are the crashes this fuzzer found before the reader was fixed.
"""

from __future__ import annotations

import numpy as np
from hypothesis import example, given
from hypothesis import strategies as st

from freecap_graph.io.pointcloud import read_point_cloud_with_count, write_point_cloud
from tests.fuzz.helpers import (
    arrays,
    fuzz_settings,
    mutate_bytes,
    npy_claiming,
    result_or_input_error,
    scratch_dir,
)

_POINTS = np.array([[0.0, 1.0, 2.0], [3.5, -4.0, 5.0], [np.nan, 0.0, 1.0], [6.0, 7.0, 8.0]],
                   dtype=np.float32)


def _template(suffix: str, binary: bool = True, compressed: bool = False) -> bytes:
    with scratch_dir() as d:
        p = d / f"t{suffix}"
        if compressed:
            import pypcd4

            pypcd4.PointCloud.from_xyz_points(_POINTS).save(
                p, encoding=pypcd4.Encoding.BINARY_COMPRESSED)
        else:
            write_point_cloud(p, _POINTS, binary=binary)
        return p.read_bytes()


TEMPLATES = {
    "pcd-binary": (".pcd", _template(".pcd")),
    "pcd-ascii": (".pcd", _template(".pcd", binary=False)),
    "pcd-compressed": (".pcd", _template(".pcd", compressed=True)),
    "ply-binary": (".ply", _template(".ply")),
    "ply-ascii": (".ply", _template(".ply", binary=False)),
    "npy": (".npy", _template(".npy")),
    "npz": (".npz", _template(".npz")),
    "bin": (".bin", _template(".bin")),
}
TEXT_HEADERS = ("pcd-binary", "pcd-ascii", "pcd-compressed", "ply-binary", "ply-ascii")

#: header values that break parsers: counts and sizes out of range, unknown types
HEADER_TOKENS = st.sampled_from([
    "0", "-1", "1", "3", "4", "8", "16", "99999999999", "-99999999999", "1e3", "nan", "x",
    "F", "I", "U", "Q", "float", "double", "uchar", "list", "int8", "float128", "binary",
    "ascii", "binary_compressed", "binary_little_endian", "binary_big_endian", "vertex",
    "face", "property", "element", "end_header", "FIELDS", "DATA", "POINTS", "WIDTH",
    "HEIGHT", "VIEWPOINT", "COUNT", "SIZE", "TYPE", "", "²", "0.7", "ring", "x y z",
])


def _read(suffix: str, data: bytes):
    with scratch_dir() as d:
        p = d / f"cloud{suffix}"
        p.write_bytes(data)
        out = result_or_input_error(read_point_cloud_with_count, p)
        if out is not None:
            pts, dropped = out
            assert pts.dtype == np.float32 and pts.ndim == 2 and pts.shape[1] == 3
            assert np.all(np.isfinite(pts)) and dropped >= 0
        return out


def _split_header(data: bytes) -> tuple[list[bytes], bytes]:
    """(header lines, body) of a PCD (ends with the DATA line) or PLY (end_header)."""
    lines, rest = [], data
    while rest:
        line, nl, rest = rest.partition(b"\n")
        lines.append(line)
        if line.startswith(b"DATA") or line.startswith(b"end_header"):
            break
    return lines, rest


def _with_token(name: str, line: int, token: int, new: str) -> bytes:
    lines, body = _split_header(TEMPLATES[name][1])
    i = line % len(lines)
    tok = lines[i].split(b" ")
    tok[token % len(tok)] = new.encode()
    lines[i] = b" ".join(tok)
    return b"\n".join(lines) + b"\n" + body


@fuzz_settings(250)
@given(name=st.sampled_from(TEXT_HEADERS), line=st.integers(0, 30), token=st.integers(0, 10),
       new=HEADER_TOKENS)
@example(name="pcd-binary", line=7, token=1, new="-1")  # POINTS -1
@example(name="pcd-binary", line=6, token=1, new="0")  # HEIGHT 0
@example(name="pcd-binary", line=3, token=1, new="3")  # SIZE 3 for a float
@example(name="pcd-ascii", line=4, token=1, new="Q")  # TYPE Q (unknown type)
@example(name="ply-binary", line=2, token=2, new="99999999999")  # element vertex huge
@example(name="ply-ascii", line=3, token=1, new="float128")
@example(name="pcd-binary", line=8, token=1, new="99999999999")  # MemoryError: 1.1 TiB
@example(name="pcd-compressed", line=8, token=1, new="99999999999")  # MemoryError
@example(name="ply-ascii", line=2, token=2, new="99999999999")  # MemoryError
def test_mutated_header_token(name, line, token, new):
    _read(TEMPLATES[name][0], _with_token(name, line, token, new))


@fuzz_settings(200)
@given(name=st.sampled_from(sorted(TEMPLATES)), data=st.data())
def test_mutated_bytes(name, data):
    suffix, raw = TEMPLATES[name]
    _read(suffix, mutate_bytes(raw, data))


@fuzz_settings(80)
@given(name=st.sampled_from(sorted(TEMPLATES)), cut=st.integers(0, 10**6))
def test_truncated(name, cut):
    suffix, raw = TEMPLATES[name]
    _read(suffix, raw[:cut % (len(raw) + 1)])


@fuzz_settings(100)
@given(arr=arrays(max_dims=3, max_side=5), npz=st.booleans())
def test_numpy_arrays_of_any_dtype_and_shape(arr, npz):
    with scratch_dir() as d:
        p = d / ("c.npz" if npz else "c.npy")
        if npz:
            np.savez(p, points=arr)
        else:
            np.save(p, arr)
        _read(p.suffix, p.read_bytes())


SHAPES = st.lists(st.one_of(st.integers(0, 8), st.sampled_from([10**11, 2**40, 2**62])),
                  min_size=0, max_size=3).map(tuple)


@fuzz_settings(80)
@given(shape=SHAPES, dtype=st.sampled_from(["<f4", "<f8", "<i2", "|u1", "<c8", "|b1"]),
       body=st.binary(max_size=64), npz=st.booleans())
@example(shape=(10**11, 3), dtype="<f4", body=b"", npz=False)  # MemoryError: 1.1 TiB
@example(shape=(10**11, 3), dtype="<f4", body=b"", npz=True)  # MemoryError
def test_npy_header_claims_any_shape(shape, dtype, body, npz):
    import zipfile

    raw = npy_claiming(shape, dtype, body)
    with scratch_dir() as d:
        p = d / ("c.npz" if npz else "c.npy")
        if npz:
            with zipfile.ZipFile(p, "w") as z:
                z.writestr("points.npy", raw)
        else:
            p.write_bytes(raw)
        _read(p.suffix, p.read_bytes())


GOOD_HEADER = "{'descr': '<f4', 'fortran_order': False, 'shape': (4, 3), }"


@fuzz_settings(100)
@given(header=st.one_of(st.text(max_size=80), st.builds(
    lambda i, c: GOOD_HEADER[:i] + c + GOOD_HEADER[i + 1:], st.integers(0, len(GOOD_HEADER)),
    st.sampled_from("(){}[]:,'\"0-9e. \\"))), npz=st.booleans())
@example(header=GOOD_HEADER.replace(":", "(", 1), npz=False)  # SyntaxError from numpy
@example(header=GOOD_HEADER.replace(":", "(", 1), npz=True)
def test_npy_header_text(header, npz):
    import zipfile

    raw = npy_claiming((), body=bytes(48), header=header)
    with scratch_dir() as d:
        p = d / ("c.npz" if npz else "c.npy")
        if npz:
            with zipfile.ZipFile(p, "w") as z:
                z.writestr("points.npy", raw)
        else:
            p.write_bytes(raw)
        _read(p.suffix, p.read_bytes())
