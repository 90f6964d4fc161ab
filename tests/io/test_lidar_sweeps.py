"""LiDAR sweep sources: per-sweep file folders, bags, and their times."""

from __future__ import annotations

import pickle

import numpy as np
import pypcd4
import pytest

from freecap_graph.io.errors import InputError
from freecap_graph.io.lidar_sweeps import open_lidar_sweeps
from freecap_graph.io.pointcloud import write_point_cloud
from freecap_graph.io.rosbag import write_pointcloud_bag
from tests.io.expect import expect_input_error


def _clouds(n: int = 3) -> list[np.ndarray]:
    """n clouds of 20, 25, ... points; repeated rows, so that LZF (binary_compressed PCD)
    compresses them (pypcd4 writes plain binary where it cannot)."""
    rng = np.random.default_rng(11)
    return [np.tile(rng.normal(scale=3.0, size=(5, 3)), (4 + k, 1)).astype(np.float32)
            for k in range(n)]


def _pcd_writer(encoding):
    def write(path, pts):
        pypcd4.PointCloud.from_xyz_points(pts).save(path, encoding=encoding)

    write.__name__ = encoding.value
    return write


# names in ms whose name order is not their time order
NAMES_MS = ["a_1000", "b_900", "c_1100"]


@pytest.mark.parametrize("suffix, writer", [
    (".pcd", _pcd_writer(pypcd4.Encoding.ASCII)),
    (".pcd", _pcd_writer(pypcd4.Encoding.BINARY)),
    (".pcd", _pcd_writer(pypcd4.Encoding.BINARY_COMPRESSED)),
    (".ply", write_point_cloud),
    (".bin", write_point_cloud),
    (".npy", write_point_cloud),
], ids=["pcd-ascii", "pcd-binary", "pcd-binary_compressed", "ply", "bin", "npy"])
def test_folder_of_sweeps(tmp_path, suffix, writer):
    clouds = _clouds()
    for name, cloud in zip(NAMES_MS, clouds):
        writer(tmp_path / f"{name}{suffix}", cloud)
    (tmp_path / "notes.txt").write_text("not a sweep")
    if suffix == ".pcd":  # the encoding asked for is the one on disk
        head = (tmp_path / f"{NAMES_MS[0]}.pcd").read_bytes()[:400]
        assert f"DATA {writer.__name__}\n".encode() in head
    sweeps = open_lidar_sweeps(tmp_path)
    assert sweeps.time_source == "filename (ms)"
    assert len(sweeps) == 3 and sweeps.source == tmp_path
    np.testing.assert_array_equal(sweeps.timestamps_s, [0.9, 1.0, 1.1])
    for i, k in enumerate([1, 0, 2]):  # time order
        got = sweeps.read(i)
        assert got.dtype == np.float32
        np.testing.assert_array_equal(got, clouds[k])
    with pytest.raises(IndexError):
        sweeps.read(3)


def test_kitti_bin_reads_xyz_and_ignores_intensity(tmp_path):
    rec = np.array([[1, 2, 3, 0.7], [np.nan, 0, 0, 1], [-4, 5.5, 6, 0.1]], "<f4")
    rec.tofile(tmp_path / "000000.bin")
    rec.tofile(tmp_path / "000001.bin")
    sweeps = open_lidar_sweeps(tmp_path, rate_hz=10.0)
    np.testing.assert_array_equal(sweeps.read(0), rec[[0, 2], :3])
    (tmp_path / "000001.bin").write_bytes(rec.tobytes()[:-3])
    expect_input_error(lambda: sweeps.read(1), "data", "not a whole number of KITTI records")


@pytest.mark.parametrize("names, unit, times", [
    (["1699999999.100000", "1699999999.200000", "1699999999.300000"], "s",
     [1699999999.1, 1699999999.2, 1699999999.3]),
    (["t1700000000100", "t1700000000150", "t1700000000200"], "ms",
     [1700000000.1, 1700000000.15, 1700000000.2]),
    (["1700000000100000", "1700000000200000", "1700000000300000"], "µs",
     [1700000000.1, 1700000000.2, 1700000000.3]),
    (["1699999999123456789", "1699999999223456789", "1699999999323456789"], "ns",
     [1699999999.123456789, 1699999999.223456789, 1699999999.323456789]),
    (["a_0", "a_500", "a_1000"], "ms", [0.0, 0.5, 1.0]),
], ids=["s", "ms", "us", "ns", "ms-from-zero"])
def test_filename_units_detected(tmp_path, names, unit, times):
    for name, cloud in zip(names, _clouds()):
        write_point_cloud(tmp_path / f"{name}.npy", cloud)
    sweeps = open_lidar_sweeps(tmp_path, timestamps="filename")
    assert sweeps.time_source == f"filename ({unit})"
    assert sweeps.timestamps_s.tolist() == times
    assert [f.name for f in sweeps.files] == [f"{n}.npy" for n in names]


def test_frame_counter_needs_rate(tmp_path):
    for k, cloud in enumerate(_clouds()):
        write_point_cloud(tmp_path / f"sweep_{k:06d}.pcd", cloud)
    expect_input_error(lambda: open_lidar_sweeps(tmp_path), "timestamps", "frame counter")
    sweeps = open_lidar_sweeps(tmp_path, rate_hz=20.0)
    np.testing.assert_allclose(sweeps.timestamps_s, [0.0, 0.05, 0.1], rtol=0, atol=1e-15)
    assert sweeps.time_source == "filename (frame number at 20 Hz)"
    expect_input_error(lambda: open_lidar_sweeps(tmp_path, rate_hz=0.0), "rate_hz", "> 0")


def test_filename_errors(tmp_path):
    for name in ("a_10", "a_15", "a_20"):  # step 5: no unit puts it in 0.02-1 s
        write_point_cloud(tmp_path / f"{name}.npy", np.zeros((1, 3)))
    expect_input_error(lambda: open_lidar_sweeps(tmp_path), "timestamps", "in none of s, ms, µs, ns")
    (tmp_path / "b_15.npy").write_bytes((tmp_path / "a_15.npy").read_bytes())
    expect_input_error(lambda: open_lidar_sweeps(tmp_path, rate_hz=10.0), "timestamps",
            "have the same time")
    (tmp_path / "nodigits.npy").write_bytes((tmp_path / "a_15.npy").read_bytes())
    e = expect_input_error(lambda: open_lidar_sweeps(tmp_path), "timestamps", "no number")
    assert e.path.endswith("nodigits.npy")
    one = tmp_path / "one"
    one.mkdir()
    write_point_cloud(one / "100.pcd", np.zeros((1, 3)))
    expect_input_error(lambda: open_lidar_sweeps(one), "timestamps", "one sweep")
    expect_input_error(lambda: open_lidar_sweeps(one, timestamps="bag"), "timestamps", "needs a bag")


def test_csv_times_in_file_order_with_header(tmp_path):
    folder = tmp_path / "lidar"
    folder.mkdir()
    clouds = _clouds()
    for name, cloud in zip(["s2", "s10", "s1"], clouds):  # file order: s1 s2 s10
        write_point_cloud(folder / f"{name}.ply", cloud)
    (tmp_path / "times.csv").write_text("time_s\n10.0\n10.1\n\n10.25\n")
    sweeps = open_lidar_sweeps("lidar", timestamps="csv:times.csv", base=tmp_path)
    assert sweeps.time_source == "csv times.csv"
    assert sweeps.timestamps_s.tolist() == [10.0, 10.1, 10.25]
    np.testing.assert_array_equal(sweeps.read(2), clouds[1])  # s10
    (tmp_path / "back.csv").write_text("10.0\n9.9\n10.2\n")
    e = expect_input_error(lambda: open_lidar_sweeps(folder, timestamps="csv:back.csv", base=tmp_path),
                "line 2", "goes backwards")
    assert e.path.endswith("back.csv")
    (tmp_path / "rep.csv").write_text("10.0\n10.0\n10.2\n")
    expect_input_error(lambda: open_lidar_sweeps(folder, timestamps="csv:rep.csv", base=tmp_path),
            "line 2", "repeats")
    (tmp_path / "short.csv").write_text("10.0\n10.1\n")
    expect_input_error(lambda: open_lidar_sweeps(folder, timestamps="csv:short.csv", base=tmp_path),
            "timestamps", "2 times for 3 sweeps")
    (tmp_path / "nan.csv").write_text("t\n10.0\nabc\n10.2\n")
    expect_input_error(lambda: open_lidar_sweeps(folder, timestamps="csv:nan.csv", base=tmp_path),
            "line 3", "not a number")
    expect_input_error(lambda: open_lidar_sweeps(folder, timestamps="csv:none.csv", base=tmp_path),
            "timestamps", "not found")


def test_csv_name_time_rows_sorted_by_time(tmp_path):
    clouds = _clouds()
    for name, cloud in zip(["a", "b", "c"], clouds):
        write_point_cloud(tmp_path / f"{name}.npy", cloud)
    csv = tmp_path / "t.csv"
    csv.write_text("name,time\nc.npy,5.5\na,7.0\nb.npy,6.0\n")  # names with or without suffix
    sweeps = open_lidar_sweeps(tmp_path, timestamps=f"csv:{csv}")
    assert sweeps.timestamps_s.tolist() == [5.5, 6.0, 7.0]
    assert [f.stem for f in sweeps.files] == ["c", "b", "a"]
    np.testing.assert_array_equal(sweeps.read(0), clouds[2])
    csv.write_text("c.npy,5.5\nzz.npy,7.0\nb.npy,6.0\n")
    expect_input_error(lambda: open_lidar_sweeps(tmp_path, timestamps=f"csv:{csv}"), "line 2",
            "no sweep file named 'zz.npy'")
    csv.write_text("c.npy,5.5\nb.npy,6.0\n")
    expect_input_error(lambda: open_lidar_sweeps(tmp_path, timestamps=f"csv:{csv}"), "timestamps",
            "no time for 1 sweeps (first: a.npy)")
    csv.write_text("c.npy,5.5\na.npy,6.0\nb.npy,6.0\n")
    expect_input_error(lambda: open_lidar_sweeps(tmp_path, timestamps=f"csv:{csv}"), "timestamps",
            "same time")


def test_source_errors(tmp_path):
    expect_input_error(lambda: open_lidar_sweeps(tmp_path / "nope"), "source", "not found")
    expect_input_error(lambda: open_lidar_sweeps(tmp_path), "source", "no sweep files")
    write_point_cloud(tmp_path / "1.pcd", np.zeros((1, 3)))
    write_point_cloud(tmp_path / "2.ply", np.zeros((1, 3)))
    expect_input_error(lambda: open_lidar_sweeps(tmp_path), "source", "mixed sweep file types")
    expect_input_error(lambda: open_lidar_sweeps(tmp_path / "1.pcd"), "source", "expected a folder")
    expect_input_error(lambda: open_lidar_sweeps(tmp_path, timestamps="gps"), "timestamps", "'gps'")


def test_unreadable_sweep_raises_on_read(tmp_path):
    for name in ("t_100", "t_200"):
        write_point_cloud(tmp_path / f"{name}.pcd", np.ones((4, 3)))
    (tmp_path / "t_200.pcd").write_bytes(b"VERSION 0.7\nFIELDS x y z\n\xff\xfe")
    sweeps = open_lidar_sweeps(tmp_path)  # lazy: opening reads no cloud
    assert sweeps.read(0).shape == (4, 3)
    with pytest.raises(InputError) as ei:
        sweeps.read(1)
    assert ei.value.path.endswith("t_200.pcd")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_bag_sweeps(tmp_path, storage):
    clouds = _clouds()
    clouds[1][3] = np.nan  # a "no return" point is dropped
    times = [100.2, 100.1, 100.3]  # header stamps out of receive order: sorted
    bag = tmp_path / ("b.bag" if storage == "ros1" else "b")
    write_pointcloud_bag(bag, "/points", times, clouds, storage=storage,
                         receive_times_s=[100.25, 100.26, 100.35])
    sweeps = open_lidar_sweeps(bag)
    assert sweeps.time_source == "bag header stamps" and sweeps.topic == "/points"
    assert sweeps.timestamps_s.tolist() == [100.1, 100.2, 100.3]
    np.testing.assert_array_equal(sweeps.read(0), np.delete(clouds[1], 3, axis=0))
    np.testing.assert_array_equal(sweeps.read(1), clouds[0])
    np.testing.assert_array_equal(sweeps.read(2), clouds[2])


def test_bag_times_from_csv_and_bag_errors(tmp_path):
    clouds = _clouds(2)
    bag = tmp_path / "b"
    write_pointcloud_bag(bag, "/points", [1.0, 1.1], clouds)
    (tmp_path / "t.csv").write_text("50.0\n50.5\n")
    sweeps = open_lidar_sweeps(bag / "metadata.yaml", timestamps="csv:t.csv", base=tmp_path)
    assert sweeps.timestamps_s.tolist() == [50.0, 50.5]
    np.testing.assert_array_equal(sweeps.read(1), clouds[1])
    (tmp_path / "n.csv").write_text("a,50.0\nb,50.5\n")
    expect_input_error(lambda: open_lidar_sweeps(bag, timestamps="csv:n.csv", base=tmp_path),
            "timestamps", "name,time rows are for a folder")
    expect_input_error(lambda: open_lidar_sweeps(bag, topic="/cloud"), "topic", "no topic '/cloud'")
    expect_input_error(lambda: open_lidar_sweeps(bag, timestamps="filename"), "timestamps",
            "needs a folder")
    dup = tmp_path / "dup"
    write_pointcloud_bag(dup, "/points", [2.0, 2.0], clouds)
    expect_input_error(lambda: open_lidar_sweeps(dup), "timestamps", "same time 2.0")


def test_bag_source_pickles_and_reopens(tmp_path):
    clouds = _clouds(2)
    bag = tmp_path / "b"
    write_pointcloud_bag(bag, "/points", [1.0, 1.1], clouds)
    with open_lidar_sweeps(bag) as sweeps:
        np.testing.assert_array_equal(sweeps.read(0), clouds[0])
        copy = pickle.loads(pickle.dumps(sweeps))  # the open bag stays behind
        np.testing.assert_array_equal(copy.read(1), clouds[1])
        copy.close()
        sweeps.close()
        np.testing.assert_array_equal(sweeps.read(1), clouds[1])  # reopened
    np.testing.assert_array_equal(copy.timestamps_s, [1.0, 1.1])
