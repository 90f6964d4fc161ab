"""Point-cloud readers and writers."""

from __future__ import annotations

import logging
import pickle

import numpy as np
import pytest

from freecap_graph.io.errors import InputError
from freecap_graph.io.pointcloud import (
    read_point_cloud,
    read_point_cloud_with_count,
    write_point_cloud,
)


@pytest.fixture
def points() -> np.ndarray:
    return np.random.default_rng(0).normal(scale=5.0, size=(200, 3)).astype(np.float32)


@pytest.mark.parametrize("name, binary", [
    ("c.pcd", True), ("c.pcd", False), ("c.ply", True), ("c.ply", False), ("c.npy", True),
    ("c.npz", True),
])
def test_round_trip(tmp_path, points, name, binary):
    p = tmp_path / name
    write_point_cloud(p, points, binary=binary)
    got = read_point_cloud(p)
    assert got.dtype == np.float32 and got.shape == (200, 3)
    # ascii PCD is written with 10 decimals, ascii PLY with repr: exact in float32 either way
    np.testing.assert_allclose(got, points, rtol=1e-7, atol=1e-9)


def test_nonfinite_points_dropped_and_counted(tmp_path, points, caplog):
    pts = points.copy()
    pts[[3, 50]] = np.nan
    pts[7, 2] = np.inf
    for name in ("n.pcd", "n.ply", "n.npy"):
        p = tmp_path / name
        write_point_cloud(p, pts)
        with caplog.at_level(logging.INFO, logger="freecap_graph.io.pointcloud"):
            loaded = read_point_cloud_with_count(p)
        assert loaded.num_dropped_nonfinite == 3
        keep = np.ones(200, bool)
        keep[[3, 7, 50]] = False
        np.testing.assert_array_equal(loaded.points, points[keep])
        assert "dropped 3 of 200 points" in caplog.text
        caplog.clear()


def test_pcd_written_by_hand_with_extra_fields(tmp_path):
    # an ascii PCD as PCL writes it, float64 x y z plus intensity and ring, with a comment
    text = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
            "FIELDS x y z intensity ring\nSIZE 8 8 8 4 2\nTYPE F F F F U\nCOUNT 1 1 1 1 1\n"
            "WIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n"
            "1.5 2.5 3.5 10 1\n-1 0 nan 20 2\n4 5 6 30 3\n")
    p = tmp_path / "pcl.pcd"
    p.write_text(text)
    loaded = read_point_cloud_with_count(p)
    np.testing.assert_array_equal(loaded.points, [[1.5, 2.5, 3.5], [4, 5, 6]])
    assert loaded.num_dropped_nonfinite == 1


def test_npy_extra_columns_and_float64(tmp_path):
    arr = np.array([[1.0, 2.0, 3.0, 99.0], [4.0, 5.0, 6.0, 98.0]])
    np.save(tmp_path / "xyzi.npy", arr)
    np.testing.assert_array_equal(read_point_cloud(tmp_path / "xyzi.npy"),
                                  arr[:, :3].astype(np.float32))


def test_empty_cloud(tmp_path):
    for name in ("e.pcd", "e.ply", "e.npy"):
        write_point_cloud(tmp_path / name, np.zeros((0, 3)))
        assert read_point_cloud(tmp_path / name).shape == (0, 3)


# --- corrupt and truncated files ----------------------------------------------------------

def _expect(path, field: str, reason: str) -> InputError:
    with pytest.raises(InputError) as ei:
        read_point_cloud(path)
    e = ei.value
    assert e.path == str(path)
    assert e.field == field, str(e)
    assert reason in e.reason, str(e)
    return e


def _truncate(path, nbytes: int) -> None:
    data = path.read_bytes()
    path.write_bytes(data[:-nbytes])


def test_pcd_binary_truncated_whole_points(tmp_path, points):
    p = tmp_path / "t.pcd"
    write_point_cloud(p, points)
    _truncate(p, 24)  # two whole points of 3 x float32
    _expect(p, "data", "truncated: header says POINTS 200, data holds 198 (binary)")


def test_pcd_binary_truncated_mid_point(tmp_path, points):
    p = tmp_path / "t.pcd"
    write_point_cloud(p, points)
    _truncate(p, 5)
    _expect(p, "data", "data section is truncated")


def test_pcd_ascii_truncated(tmp_path, points):
    p = tmp_path / "t.pcd"
    write_point_cloud(p, points, binary=False)
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:-2]) + "\n")
    _expect(p, "data", "truncated: header says POINTS 200, data holds 198 (ascii)")


def test_pcd_ascii_ragged_row(tmp_path, points):
    p = tmp_path / "t.pcd"
    write_point_cloud(p, points, binary=False)
    lines = p.read_text().splitlines()
    lines[15] = "1.0 2.0"
    p.write_text("\n".join(lines) + "\n")
    _expect(p, "data", "corrupt or truncated PCD")


def test_pcd_header_problems(tmp_path):
    p = tmp_path / "h.pcd"
    p.write_text("VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\n"
                 "POINTS 1\nDATA ascii\n1 2\n")
    _expect(p, "FIELDS", "missing z (file has x y)")
    p.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\n"
                 "HEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3\n")
    _expect(p, "POINTS", "POINTS 1 != WIDTH 2 x HEIGHT 1")
    p.write_text("this is not a point cloud\n")
    _expect(p, "data", "corrupt or truncated PCD")
    p.write_bytes(b"\x89\xff\x00\x01binary junk")
    _expect(p, "header", "not a PCD file")


def test_ply_binary_truncated(tmp_path, points):
    p = tmp_path / "t.ply"
    write_point_cloud(p, points)
    _truncate(p, 7)
    _expect(p, "data", "early end-of-file")


def test_ply_ascii_missing_rows(tmp_path, points):
    p = tmp_path / "t.ply"
    write_point_cloud(p, points, binary=False)
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:-3]) + "\n")
    _expect(p, "data", "early end-of-file")


def test_ply_header_cut_and_missing_property(tmp_path, points):
    p = tmp_path / "t.ply"
    write_point_cloud(p, points)
    p.write_bytes(p.read_bytes()[:30])
    _expect(p, "data", "corrupt or truncated PLY")
    p.write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                 "end_header\n1 2\n")
    _expect(p, "vertex", "missing properties z")
    p.write_text("ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_indices\n"
                 "end_header\n")
    _expect(p, "vertex", "no 'vertex' element")


def test_npy_problems(tmp_path, points):
    p = tmp_path / "t.npy"
    np.save(p, points)
    _truncate(p, 10)
    _expect(p, "data", "corrupt or truncated .npy")
    np.save(p, points[:, :2])
    _expect(p, "array", "expected shape (N, 3)")
    np.save(p, np.array([[1, 2, 3]], dtype=object), allow_pickle=True)
    _expect(p, "data", "corrupt or truncated .npy")
    p.write_bytes(pickle.dumps(points))
    _expect(p, "data", "corrupt or truncated .npy")
    np.save(p, np.array([["a", "b", "c"]]))
    _expect(p, "array", "expected a real numeric array")


def test_npz_problems(tmp_path, points):
    p = tmp_path / "t.npz"
    np.savez(p, xyz=points)
    _expect(p, "points", "missing array (file has ['xyz'])")
    np.savez(p, points=points)
    _truncate(p, 40)
    _expect(p, "data", "corrupt or truncated .npz")
    p.write_bytes(b"PK\x03\x04 not really a zip")
    _expect(p, "data", "corrupt or truncated .npz")


def test_path_problems(tmp_path):
    _expect(tmp_path / "cloud.xyz", "extension", "unsupported '.xyz'")
    _expect(tmp_path / "missing.pcd", "path", "file not found")
