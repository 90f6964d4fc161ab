"""ROS1/ROS2 bag access: PointCloud2 decoding, stamps, topics, the bag writer."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from freecap_graph.io.rosbag import (
    POINTCLOUD2,
    BagTopic,
    bag_times,
    bag_topics,
    check_topic,
    iter_bag_messages,
    read_pointcloud2,
    s_to_ns,
    write_pointcloud_bag,
)
from tests.io.expect import expect_input_error

TIMES_S = [1699999999.1, 1699999999.2]


def _clouds() -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    a = rng.normal(scale=4.0, size=(50, 3)).astype(np.float32)
    b = rng.normal(scale=4.0, size=(7, 3)).astype(np.float32)
    return [a, b]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_write_then_read_back_exactly(tmp_path, storage):
    path = tmp_path / ("b.bag" if storage == "ros1" else "b")
    clouds = _clouds()
    write_pointcloud_bag(path, "/points", TIMES_S, clouds, storage=storage)
    if storage != "ros1":
        meta = (path / "metadata.yaml").read_text()
        assert f"storage_identifier: {storage}" in meta
    assert bag_topics(path) == {"/points": POINTCLOUD2}
    msgs = list(iter_bag_messages(path, "/points"))
    assert len(msgs) == 2
    for m, t_s, cloud in zip(msgs, TIMES_S, clouds):
        assert m.header_stamp_ns == m.receive_time_ns == s_to_ns(t_s)
        assert [f.name for f in m.msg.fields] == ["x", "y", "z", "intensity"]
        assert {f.datatype for f in m.msg.fields} == {7} and m.msg.point_step == 16
        np.testing.assert_array_equal(read_pointcloud2(m.msg), cloud)
    bt = bag_times(path, "/points")
    assert bt.time_source == "bag header stamps"
    assert bt.timestamps_s.tolist() == TIMES_S  # exact in float64


def test_intensity_column_written(tmp_path):
    cloud = np.array([[1, 2, 3, 0.5], [4, 5, 6, 0.25]], np.float32)
    write_pointcloud_bag(tmp_path / "b", "/p", [1.0], [cloud])
    (m,) = iter_bag_messages(tmp_path / "b", "/p")
    rec = np.asarray(m.msg.data, np.uint8).view("<f4").reshape(-1, 4)
    np.testing.assert_array_equal(rec, cloud)


def _field(name, offset, datatype, count=1):
    return SimpleNamespace(name=name, offset=offset, datatype=datatype, count=count)


def test_decode_big_endian_padded_organised_cloud():
    # 2 rows x 3 points; fields z, x, y as big-endian float64 at shuffled offsets, a uint16
    # ring field, 4 padding bytes per point and 8 per row; one "no return" NaN point
    xyz = np.arange(18, dtype=np.float64).reshape(6, 3) * 0.5 - 2.0
    xyz[4] = np.nan
    point_step, width, height = 32, 3, 2
    row_step = width * point_step + 8
    data = np.zeros(height * row_step, np.uint8)
    for k in range(6):
        r, c = divmod(k, width)
        at = r * row_step + c * point_step
        for off, col in ((0, 2), (8, 0), (16, 1)):
            data[at + off:at + off + 8] = np.frombuffer(
                np.array([xyz[k, col]], ">f8").tobytes(), np.uint8)
        data[at + 24:at + 26] = np.frombuffer(np.array([k], ">u2").tobytes(), np.uint8)
    msg = SimpleNamespace(
        fields=[_field("z", 0, 8), _field("x", 8, 8), _field("y", 16, 8),
                _field("ring", 24, 4)],
        is_bigendian=True, point_step=point_step, row_step=row_step, width=width,
        height=height, data=data)
    got = read_pointcloud2(msg)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, xyz[[0, 1, 2, 3, 5]].astype(np.float32))


def test_decode_integer_fields():
    pts = np.array([(1, -2, 3), (400, 500, -600)], dtype=[("x", "<i2"), ("y", "<i4"),
                                                          ("z", "<i2")])
    msg = SimpleNamespace(fields=[_field("x", 0, 3), _field("y", 2, 5), _field("z", 6, 3)],
                          is_bigendian=False, point_step=8, row_step=16, width=2, height=1,
                          data=np.frombuffer(pts.tobytes(), np.uint8))
    np.testing.assert_array_equal(read_pointcloud2(msg), [[1, -2, 3], [400, 500, -600]])


def _xyz_msg(**over):
    kw = dict(fields=[_field("x", 0, 7), _field("y", 4, 7), _field("z", 8, 7)],
              is_bigendian=False, point_step=12, row_step=24, width=2, height=1,
              data=np.zeros(24, np.uint8))
    kw.update(over)
    return SimpleNamespace(**kw)


def test_decode_errors_name_the_field():
    expect_input_error(lambda: read_pointcloud2(_xyz_msg(fields=[_field("x", 0, 7), _field("y", 4, 7)])),
            "fields", "missing z")
    bad_count = [_field("x", 0, 7, count=3), _field("y", 4, 7), _field("z", 8, 7)]
    expect_input_error(lambda: read_pointcloud2(_xyz_msg(fields=bad_count)), "fields.x", "count")
    past = [_field("x", 0, 7), _field("y", 4, 7), _field("z", 10, 7)]
    expect_input_error(lambda: read_pointcloud2(_xyz_msg(fields=past)), "fields.z", "past point_step")
    unknown = [_field("x", 0, 9), _field("y", 4, 7), _field("z", 8, 7)]
    expect_input_error(lambda: read_pointcloud2(_xyz_msg(fields=unknown)), "fields.x", "datatype 9")
    expect_input_error(lambda: read_pointcloud2(_xyz_msg(data=np.zeros(20, np.uint8))), "data", "need 24")
    expect_input_error(lambda: read_pointcloud2(_xyz_msg(row_step=12)), "row_step", "< width")


def _write_raw_bag(path: Path, topics: dict[str, list[tuple[int, object]]]) -> None:
    """A ROS2 mcap bag with the given (receive ns, message) lists per topic."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        for topic, items in topics.items():
            conn = w.add_connection(topic, items[0][1].__msgtype__, typestore=store)
            for t_ns, msg in items:
                w.write(conn, t_ns, store.serialize_cdr(msg, msg.__msgtype__))


def _ros2_cloud(stamp_ns: int):
    T = get_typestore(Stores.ROS2_HUMBLE).types
    pf = T["sensor_msgs/msg/PointField"]
    stamp = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return T[POINTCLOUD2](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="l"), height=1, width=1,
        fields=[pf(name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate("xyz")],
        is_bigendian=False, point_step=12, row_step=12,
        data=np.array([1, 2, 3], "<f4").view(np.uint8), is_dense=True)


def _string(text: str):
    return get_typestore(Stores.ROS2_HUMBLE).types["std_msgs/msg/String"](data=text)


def test_zero_header_stamps_fall_back_to_receive_time(tmp_path, caplog):
    path = tmp_path / "b"
    _write_raw_bag(path, {"/p": [(5_000_000_000, _ros2_cloud(0)),
                                 (5_100_000_000, _ros2_cloud(0))]})
    bt = bag_times(path, "/p")
    assert bt.timestamps_s.tolist() == [5.0, 5.1]
    assert bt.time_source.startswith("bag receive time") and "2 of 2" in bt.time_source
    assert "bag receive time" in caplog.text


def test_topic_choice_and_errors(tmp_path):
    path = tmp_path / "b"
    _write_raw_bag(path, {"/p": [(1, _ros2_cloud(1))], "/q": [(2, _ros2_cloud(2))],
                          "/s": [(3, _string("hi"))]})
    assert bag_topics(path)["/s"] == "std_msgs/msg/String"
    assert check_topic(path, "/q", (POINTCLOUD2,)) == "/q"
    expect_input_error(lambda: check_topic(path, "/nope", (POINTCLOUD2,)), "topic", "no topic '/nope'")
    e = expect_input_error(lambda: check_topic(path, "/s", (POINTCLOUD2,)), "topic",
                "/s is std_msgs/msg/String")
    assert POINTCLOUD2 in e.reason
    expect_input_error(lambda: check_topic(path, None, (POINTCLOUD2,)), "topic", "2 ")
    one = tmp_path / "one"
    _write_raw_bag(one, {"/p": [(1, _ros2_cloud(1))], "/s": [(3, _string("hi"))]})
    assert check_topic(one, None, (POINTCLOUD2,)) == "/p"
    assert check_topic(one / "metadata.yaml", None, (POINTCLOUD2,)) == "/p"


def test_not_a_bag_and_corrupt_bags(tmp_path):
    expect_input_error(lambda: bag_topics(tmp_path / "missing.bag"), "path", "not found")
    (tmp_path / "plain").mkdir()
    expect_input_error(lambda: bag_topics(tmp_path / "plain"), "path", "metadata.yaml")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 40)
    expect_input_error(lambda: bag_topics(junk), "bag", "cannot read")
    folder = tmp_path / "bad2"
    folder.mkdir()
    (folder / "metadata.yaml").write_text("not: [a bag\n")
    expect_input_error(lambda: bag_topics(folder), "bag", "cannot read")


def test_writer_refuses_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="storage"):
        write_pointcloud_bag(tmp_path / "b", "/p", [0.0], [np.zeros((1, 3))], storage="zip")
    with pytest.raises(ValueError, match="1 timestamps for 2"):
        write_pointcloud_bag(tmp_path / "b", "/p", [0.0], [np.zeros((1, 3))] * 2)
    with pytest.raises(ValueError, match="1 receive times for 2"):
        write_pointcloud_bag(tmp_path / "b", "/p", [0.0, 1.0], [np.zeros((1, 3))] * 2,
                             receive_times_s=[0.0])


def test_receive_times_apart_from_stamps(tmp_path):
    write_pointcloud_bag(tmp_path / "b", "/p", [1.5, 1.0], [np.ones((2, 3))] * 2,
                         receive_times_s=[2.0, 2.5])
    msgs = list(iter_bag_messages(tmp_path / "b", "/p"))
    assert [m.receive_time_ns for m in msgs] == [2_000_000_000, 2_500_000_000]
    assert [m.header_stamp_ns for m in msgs] == [1_500_000_000, 1_000_000_000]


def test_bag_topic_fetches_by_receive_time(tmp_path):
    clouds = _clouds()
    write_pointcloud_bag(tmp_path / "b", "/p", [3.0, 2.0], clouds,
                         receive_times_s=[5.0, 5.0])  # two messages received at once
    with BagTopic(tmp_path / "b", "/p") as bag:
        np.testing.assert_array_equal(read_pointcloud2(bag.message_at(5 * 10**9, 1).msg),
                                      clouds[1])
        assert bag.message_at(5 * 10**9, 0).header_stamp_ns == 3 * 10**9
        expect_input_error(lambda: bag.message_at(5 * 10**9, 2), "/p", "no message #2")
    expect_input_error(lambda: BagTopic(tmp_path / "b", "/q"), "topic", "no topic '/q'")
