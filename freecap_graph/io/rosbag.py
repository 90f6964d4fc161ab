"""ROS1 ``.bag`` and ROS2 bag (sqlite3 or mcap) access through ``rosbags``, without ROS.

A ROS2 bag is a folder holding ``metadata.yaml`` (the folder, its ``metadata.yaml`` or one
of its storage files may be named); a ROS1 bag is one ``.bag`` file. Message types are
reported in ``rosbags``' normalised spelling (``sensor_msgs/msg/PointCloud2``) for both.

Stamps: a message's time is its ``header.stamp``; where a topic's messages carry no header
or a zero stamp, every message of the topic falls back to the bag's receive time, and the
fallback is logged and named in ``BagTimes.time_source``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from freecap_graph.io.errors import InputError

logger = logging.getLogger(__name__)

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
BAG_STORAGES = ("mcap", "sqlite3", "ros1")
ROS2_BAG_VERSION = 8

# sensor_msgs/PointField datatype codes -> numpy type letters (sizes in bytes)
_POINTFIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_XYZ = ("x", "y", "z")


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag topic, deserialised.

    Attributes:
        receive_time_ns: the bag's record time of the message (ns).
        header_stamp_ns: ``header.stamp`` in ns; None where the message has no header or a
            zero stamp.
        msg: the deserialised message (a ``rosbags`` dataclass).
    """

    receive_time_ns: int
    header_stamp_ns: int | None
    msg: object


@dataclass(frozen=True)
class BagTimes:
    """The times of one topic's messages, in bag (receive) order.

    Attributes:
        timestamps_s: (F,) float64 message times, s: header stamps, or receive times where
            the topic lacks them (see ``time_source``).
        receive_time_ns: (F,) int64 receive times, ns (the key to fetch a message again).
        time_source: ``"bag header stamps"`` or ``"bag receive time (...)"`` with the reason.
    """

    timestamps_s: np.ndarray
    receive_time_ns: np.ndarray
    time_source: str


def resolve_bag_path(path: str | Path) -> Path:
    """The path ``rosbags`` opens: a ``.bag`` file, or a ROS2 bag folder.

    Raises:
        InputError: the path is missing, or is neither a ``.bag`` file nor (inside) a folder
            holding ``metadata.yaml``.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(p, "path", "bag not found")
    if p.is_file() and p.suffix.lower() == ".bag":
        return p
    folder = p if p.is_dir() else p.parent
    if (folder / "metadata.yaml").is_file():
        return folder
    raise InputError(p, "path", "not a bag: expected a ROS1 .bag file or a ROS2 bag folder "
                                "holding metadata.yaml")


def _opened_reader(path: Path):
    """An open ``AnyReader`` on ``path`` (the caller closes it); ``InputError`` if unreadable."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    try:
        # bags without embedded definitions (old sqlite3 ones) decode with the Humble types
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except (AnyReaderError, OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(path, "bag", f"cannot read the bag ({e})") from None
    return reader


def bag_topics(path: str | Path) -> dict[str, str]:
    """The topics of a bag and their message types (``sensor_msgs/msg/PointCloud2``).

    Raises:
        InputError: not a bag, or a bag ``rosbags`` cannot read.
    """
    p = resolve_bag_path(path)
    reader = _opened_reader(p)
    try:
        return {name: info.msgtype or "?" for name, info in reader.topics.items()}
    finally:
        reader.close()


def check_topic(path: str | Path, topic: str | None, msgtypes: Sequence[str]) -> str:
    """Pick ``topic`` (or the only topic of one of ``msgtypes``) and check its type.

    Returns:
        The topic name.

    Raises:
        InputError (field ``topic``): the topic is missing, of another type, or not given
            where the bag has none or several topics of the types.
    """
    p = resolve_bag_path(path)
    topics = bag_topics(p)
    wanted = " or ".join(msgtypes)
    listing = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "no topics"
    if topic is None:
        matching = sorted(t for t, m in topics.items() if m in msgtypes)
        if len(matching) != 1:
            which = "no" if not matching else f"{len(matching)}"
            raise InputError(p, "topic", f"{which} {wanted} topics, name one (bag has "
                                         f"{listing})")
        return matching[0]
    if topic not in topics:
        raise InputError(p, "topic", f"no topic {topic!r} in the bag (bag has {listing})")
    if topics[topic] not in msgtypes:
        raise InputError(p, "topic", f"{topic} is {topics[topic]}, expected {wanted}")
    return topic


def _header_stamp_ns(msg: object) -> int | None:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return None
    ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return ns if ns > 0 else None


class BagTopic:
    """One topic of a bag, read through one open reader (open once, fetch many).

    Use as a context manager (or call ``close``). Not thread-safe.

    Raises:
        InputError: not a bag, an unreadable one, or no such topic.
    """

    def __init__(self, path: str | Path, topic: str) -> None:
        self.path = resolve_bag_path(path)
        self.topic = topic
        self._reader = _opened_reader(self.path)
        self._conns = [c for c in self._reader.connections if c.topic == topic]
        if not self._conns:
            self.close()
            raise InputError(self.path, "topic", f"no topic {topic!r} in the bag")

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> BagTopic:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def messages(self, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[BagMessage]:
        """Yield the topic's messages received in ``[start_ns, stop_ns)``, in bag order.

        Raises:
            InputError: a corrupt record or a message that cannot be decoded.
        """
        from rosbags.highlevel import AnyReaderError
        from rosbags.rosbag1 import ReaderError as ReaderError1
        from rosbags.rosbag2 import ReaderError as ReaderError2

        if self._reader is None:
            raise ValueError(f"{self.path}: BagTopic is closed")
        records = self._reader.messages(connections=self._conns, start=start_ns, stop=stop_ns)
        while True:
            try:
                conn, t_ns, raw = next(records)
            except StopIteration:
                return
            except (ReaderError1, ReaderError2, OSError, ValueError, KeyError) as e:
                raise InputError(self.path, "bag", f"corrupt or truncated bag ({e})") from None
            try:
                msg = self._reader.deserialize(raw, conn.msgtype)
            except AnyReaderError as e:
                raise InputError(self.path, self.topic, f"cannot decode a {conn.msgtype} "
                                                        f"message received at {t_ns} ns "
                                                        f"({e})") from None
            yield BagMessage(int(t_ns), _header_stamp_ns(msg), msg)

    def message_at(self, receive_time_ns: int, occurrence: int = 0) -> BagMessage:
        """The ``occurrence``-th message received at ``receive_time_ns``.

        Raises:
            InputError: no such message (the bag changed since its times were read).
        """
        t = int(receive_time_ns)
        with closing(self.messages(t, t + 1)) as messages:
            for k, m in enumerate(messages):
                if k == occurrence:
                    return m
        raise InputError(self.path, self.topic, f"no message #{occurrence} received at "
                                                f"{t} ns")


def iter_bag_messages(path: str | Path, topic: str, *, start_ns: int | None = None,
                      stop_ns: int | None = None) -> Iterator[BagMessage]:
    """Yield a topic's messages in bag (receive-time) order, deserialised.

    Args:
        path: a ROS1 ``.bag`` or a ROS2 bag folder.
        topic: the topic (``bag_topics`` lists them).
        start_ns, stop_ns: only messages received in ``[start_ns, stop_ns)``.

    Raises:
        InputError: not a bag, no such topic, or a message that cannot be decoded.
    """
    with BagTopic(path, topic) as bag:
        yield from bag.messages(start_ns, stop_ns)


def bag_times(path: str | Path, topic: str, *, progress: bool = False) -> BagTimes:
    """The times of every message of ``topic``, in bag order (one pass over the bag).

    Header stamps where every message has one; otherwise the receive times of all of them
    (one clock for the whole topic), logged as a warning.

    Args:
        progress: show a tqdm bar over the messages.
    """
    from tqdm import tqdm

    receive, header = [], []
    messages = iter_bag_messages(path, topic)
    for m in tqdm(messages, desc=f"scan {topic}", unit="msg", disable=not progress,
                  leave=False):
        receive.append(m.receive_time_ns)
        header.append(m.header_stamp_ns)
    receive_ns = np.asarray(receive, dtype=np.int64)
    missing = sum(h is None for h in header)
    if missing == 0:
        stamps_ns, source = header, "bag header stamps"
    else:
        stamps_ns = receive
        source = f"bag receive time ({missing} of {len(header)} messages lack a header stamp)"
        logger.warning("%s %s: %s", path, topic, source)
    times_s = np.array([ns_to_s(ns) for ns in stamps_ns], dtype=np.float64)
    return BagTimes(times_s, receive_ns, source)


def ns_to_s(ns: int) -> float:
    """Integer nanoseconds to float seconds, rounded once (exact for ``s_to_ns``'s output)."""
    sec, rem = divmod(int(ns), 1_000_000_000)
    return sec + rem * 1e-9


def s_to_ns(t_s: float) -> int:
    """Float seconds to integer nanoseconds (seconds and fraction split before scaling)."""
    sec = math.floor(t_s)
    return sec * 1_000_000_000 + round((t_s - sec) * 1e9)


def read_pointcloud2(msg: object, *, source: str | Path = "PointCloud2") -> np.ndarray:
    """Decode a ``sensor_msgs/PointCloud2`` message to (N, 3) float32 x, y, z.

    Reads the x, y, z fields at their offsets and datatypes, row by row (``row_step``,
    ``point_step``, ``is_bigendian``); other fields are ignored. Points with a NaN/inf
    coordinate (the "no return" of organised clouds) are dropped.

    Args:
        msg: a deserialised PointCloud2 (``iter_bag_messages``).
        source: the bag and topic, for error messages.

    Raises:
        InputError: x, y or z missing or with COUNT != 1, a field outside the point, or
            data shorter than ``height`` rows.
    """
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in _XYZ if n not in fields]
    if missing:
        raise InputError(source, "fields", f"missing {', '.join(missing)} (has "
                                           f"{' '.join(fields) or 'none'})")
    order = ">" if msg.is_bigendian else "<"
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    width, height = int(msg.width), int(msg.height)
    names, formats, offsets = [], [], []
    for n in _XYZ:
        f = fields[n]
        code = _POINTFIELD_DTYPES.get(int(f.datatype))
        if code is None:
            raise InputError(source, f"fields.{n}", f"unknown datatype {f.datatype}")
        if int(f.count) != 1:
            raise InputError(source, f"fields.{n}", f"count must be 1, got {f.count}")
        dt = np.dtype(order + code)
        if int(f.offset) + dt.itemsize > point_step:
            raise InputError(source, f"fields.{n}", f"offset {f.offset} + {dt.itemsize} "
                                                    f"bytes is past point_step {point_step}")
        names.append(n)
        formats.append(dt)
        offsets.append(int(f.offset))
    if width * height == 0:
        return np.empty((0, 3), np.float32)
    if row_step < width * point_step:
        raise InputError(source, "row_step", f"{row_step} < width {width} x point_step "
                                             f"{point_step}")
    data = np.asarray(msg.data, dtype=np.uint8).ravel()
    need = (height - 1) * row_step + width * point_step
    if data.size < need:
        raise InputError(source, "data", f"{data.size} bytes, {height} rows of {width} "
                                         f"points need {need}")
    rows = np.lib.stride_tricks.as_strided(data, shape=(height, width * point_step),
                                           strides=(row_step, 1))
    packed = np.ascontiguousarray(rows).reshape(-1)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                      "itemsize": point_step})
    pts = packed.view(dtype)
    with np.errstate(over="ignore", invalid="ignore"):
        xyz = np.stack([pts[n].astype(np.float32) for n in _XYZ], axis=1)
    finite = np.all(np.isfinite(xyz), axis=1)
    if not finite.all():
        logger.debug("%s: dropped %d of %d points with NaN/inf coordinates", source,
                     int(xyz.shape[0] - finite.sum()), xyz.shape[0])
        xyz = xyz[finite]
    return xyz


def _pointcloud2_msg(types, t_s: float, cloud: np.ndarray, frame_id: str, ros1: bool):
    pts = np.asarray(cloud, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] not in (3, 4):
        raise ValueError(f"clouds: expected (N, 3) or (N, 4) arrays, got {pts.shape}")
    rec = np.zeros((pts.shape[0], 4), np.dtype("<f4"))
    rec[:, :pts.shape[1]] = pts
    pf = types["sensor_msgs/msg/PointField"]
    fields = [pf(name=n, offset=4 * k, datatype=7, count=1)
              for k, n in enumerate(("x", "y", "z", "intensity"))]
    ns = s_to_ns(t_s)
    stamp = types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000,
                                                 nanosec=ns % 1_000_000_000)
    header_kw = {"seq": 0} if ros1 else {}
    header = types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id, **header_kw)
    return types[POINTCLOUD2](
        header=header, height=1, width=pts.shape[0], fields=fields, is_bigendian=False,
        point_step=16, row_step=16 * pts.shape[0], data=rec.reshape(-1).view(np.uint8),
        is_dense=bool(np.isfinite(pts).all()))


def write_pointcloud_bag(path: str | Path, topic: str, timestamps_s: Sequence[float],
                         clouds: Sequence[np.ndarray], storage: str = "mcap", *,
                         frame_id: str = "lidar",
                         receive_times_s: Sequence[float] | None = None) -> Path:
    """Write clouds as ``sensor_msgs/PointCloud2`` (float32 x y z intensity) to a new bag.

    Each message's header stamp is its ``timestamps_s`` entry, and so is its receive time
    unless ``receive_times_s`` is given.

    Args:
        path: the bag to create (a folder for ROS2, a ``.bag`` file for ``"ros1"``); it
            must not exist.
        topic: e.g. ``/points``.
        timestamps_s: (F,) stamps, s (non-negative).
        clouds: F arrays (N, 3) x y z (intensity 0) or (N, 4) x y z intensity.
        storage: ``"mcap"`` or ``"sqlite3"`` (ROS2 bag), or ``"ros1"`` (ROS1 ``.bag``).
        frame_id: the header frame.
        receive_times_s: (F,) the bag's record times, s (default: ``timestamps_s``).

    Returns:
        The path written.
    """
    from rosbags.typesys import Stores, get_typestore

    if storage not in BAG_STORAGES:
        raise ValueError(f"storage: expected one of {BAG_STORAGES}, got {storage!r}")
    if len(timestamps_s) != len(clouds):
        raise ValueError(f"{len(timestamps_s)} timestamps for {len(clouds)} clouds")
    if receive_times_s is None:
        receive_times_s = timestamps_s
    if len(receive_times_s) != len(clouds):
        raise ValueError(f"{len(receive_times_s)} receive times for {len(clouds)} clouds")
    p = Path(path)
    ros1 = storage == "ros1"
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        store = get_typestore(Stores.ROS1_NOETIC)
        writer, serialize = Writer1(p), store.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        store = get_typestore(Stores.ROS2_HUMBLE)
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(p, version=ROS2_BAG_VERSION, storage_plugin=plugin)
        serialize = store.serialize_cdr
    with writer:
        conn = writer.add_connection(topic, POINTCLOUD2, typestore=store)
        for t_s, r_s, cloud in zip(timestamps_s, receive_times_s, clouds):
            msg = _pointcloud2_msg(store.types, float(t_s), cloud, frame_id, ros1)
            writer.write(conn, s_to_ns(float(r_s)), serialize(msg, POINTCLOUD2))
    return p
