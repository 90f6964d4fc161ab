"""Camera frames of a recording: videos, image folders and ROS bag image topics (lazy).

``open_camera_frames`` reads every frame time up front (cheaply: a video's packets are
demuxed, not decoded) and returns a ``CameraFrames`` whose ``frames(start, stop)`` decodes
on demand. ``write_video`` writes a video whose frame PTS are given times (the simulator's
recordings).

Frame times:
- a video: each frame's presentation timestamp, ``pts * stream.time_base``, so a variable
  frame rate (phones) is kept as recorded. Frames come in presentation order.
- an image folder: a CSV is required (``timestamps: csv:PATH``).
- a bag: the messages' ``header.stamp``, or the bag's receive times when the headers carry
  no stamps (all zero).

Rotation: ``rotation_deg`` is the clockwise rotation (0, 90, 180, 270) that turns a stored
video frame upright, from the stream's display matrix (or an old ``rotate`` tag). Frames
are returned already rotated, and ``width_px``/``height_px`` are the displayed size.
"""

from __future__ import annotations

import csv
import logging
import math
import os
import re
import tempfile
from collections.abc import Callable, Iterable, Iterator
from contextlib import closing
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

from freecap_graph.io.errors import InputError
from freecap_graph.io.rosbag import bag_times, check_topic, iter_bag_messages, resolve_bag_path

logger = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".mov", ".mkv")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
BAG_SUFFIXES = (".bag", ".mcap", ".db3")
# write_video's time base: 1/90000 s (the MPEG clock), fine enough for any frame time.
WRITE_TIME_BASE = Fraction(1, 90000)
IMAGE_MSGTYPE = "sensor_msgs/msg/Image"
COMPRESSED_MSGTYPE = "sensor_msgs/msg/CompressedImage"

FrameReader = Callable[[int, int], Iterator[tuple[int, np.ndarray]]]


@dataclass(frozen=True)
class CameraFrames:
    """The frames of one camera, read lazily.

    Attributes:
        timestamps_s: (F,) float64 frame times on the camera's own clock, strictly
            increasing.
        width_px, height_px: image size as displayed (after rotation).
        rotation_deg: clockwise rotation applied to the stored frames (0, 90, 180, 270).
        source: the file, folder or ``bag:topic`` the frames come from.
        time_source: where the times come from (``"container PTS"``, ``"csv:PATH"``,
            ``"bag header stamps"``, ``"bag receive time (...)"``).
    """

    timestamps_s: np.ndarray
    width_px: int
    height_px: int
    rotation_deg: int
    source: str
    time_source: str
    read_range: FrameReader = field(repr=False, compare=False)

    @property
    def num_frames(self) -> int:
        return len(self.timestamps_s)

    def frames(self, start: int = 0, stop: int | None = None
               ) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, image)`` for frames ``start <= index < stop``.

        ``image`` is an (height_px, width_px, 3) uint8 BGR array, upright.
        """
        n = self.num_frames
        stop = n if stop is None else min(int(stop), n)
        if not 0 <= start <= n:
            raise IndexError(f"start {start} outside 0..{n}")
        if start >= stop:
            return iter(())
        return self.read_range(int(start), stop)


def resolve_path(path: str | os.PathLike, base: str | os.PathLike | None) -> Path:
    """``path`` relative to ``base`` (the manifest's folder) unless absolute."""
    p = Path(path).expanduser()
    return p if p.is_absolute() or base is None else Path(base) / p


def open_camera_frames(source: str | os.PathLike, topic: str | None = None,
                       timestamps: str = "auto",
                       base: str | os.PathLike | None = None) -> CameraFrames:
    """Open a camera's frames: a video, an image folder or a bag's image topic.

    Args:
        source: a video (.mp4 .mov .mkv), a folder of .png/.jpg images (sorted by name,
            numbers in names compared as numbers), a ROS1 .bag file or a ROS2 bag folder.
        topic: the bag's sensor_msgs/Image or CompressedImage topic (default: the only one).
        timestamps: ``"auto"``, ``"csv:PATH"`` (one row per frame in file order, or
            ``name,timestamp`` rows; seconds; a header row allowed) or, for bags, ``"bag"``.
        base: the folder that relative paths are relative to.

    Raises:
        InputError: naming the file and the field for any bad input.
    """
    path = resolve_path(source, base)
    csv_path = _timestamps_csv(timestamps, path, base)
    if not path.exists():
        raise InputError(path, "source", "file not found")
    if path.is_dir() and not (path / "metadata.yaml").exists():
        return _open_image_folder(path, csv_path)
    if path.is_dir() or path.suffix.lower() in BAG_SUFFIXES:
        return _open_bag(path, topic, csv_path)
    if path.suffix.lower() in VIDEO_SUFFIXES:
        return _open_video(path, csv_path)
    raise InputError(path, "source", f"unknown camera source (expected a video "
                     f"{'/'.join(VIDEO_SUFFIXES)}, an image folder or a bag)")


def _timestamps_csv(timestamps: str, path: Path, base) -> Path | None:
    spec = str(timestamps).strip()
    if spec.startswith("csv:"):
        return resolve_path(spec[4:].strip(), base)
    if spec in ("auto", "bag"):
        return None
    raise InputError(path, "timestamps", f"unknown value {spec!r} (expected auto, bag or "
                     "csv:PATH)")


# ----------------------------------------------------------------------------- CSV

def read_timestamps_csv(path: Path, names: list[str] | None = None,
                        count: int | None = None) -> np.ndarray:
    """(F,) float64 seconds from a timestamps CSV, strictly increasing.

    Rows are ``timestamp`` (one per frame, in file order) or ``name,timestamp``. With
    ``names`` (the frames' file names) and named rows, each name takes its row's time;
    otherwise the row count must be ``count`` (or ``len(names)``). A header row is allowed.
    """
    if not path.is_file():
        raise InputError(path, "timestamps", "file not found")
    rows: list[tuple[int, str | None, float]] = []
    with open(path, newline="", encoding="utf-8") as f:
        for line_no, row in enumerate(csv.reader(f), start=1):
            cells = [c.strip() for c in row if c.strip()]
            if not cells:
                continue
            try:
                t = float(cells[-1] if len(cells) == 1 else cells[1])
            except ValueError:
                if not rows and line_no == 1:
                    continue  # header row
                raise InputError(path, f"line {line_no}", f"not a time in seconds: "
                                 f"{row!r}") from None
            if not math.isfinite(t):
                raise InputError(path, f"line {line_no}", f"time is not finite: {t}")
            rows.append((line_no, cells[0] if len(cells) > 1 else None, t))
    if not rows:
        raise InputError(path, "timestamps", "no rows")
    named = all(name is not None for _, name, _ in rows)
    if names is not None and named:
        by_name: dict[str, tuple[int, float]] = {}
        for line_no, name, t in rows:
            by_name[name] = (line_no, t)
            by_name.setdefault(Path(name).stem, (line_no, t))
        picked = []
        for name in names:
            hit = by_name.get(name) or by_name.get(Path(name).stem)
            if hit is None:
                raise InputError(path, "name", f"no row for the frame {name!r}")
            picked.append((hit[0], name, hit[1]))
        rows = picked
    want = len(names) if names is not None else count
    if want is not None and len(rows) != want:
        raise InputError(path, "timestamps", f"{len(rows)} rows for {want} frames")
    for (_, _, t0), (line_no, _, t1) in zip(rows, rows[1:]):
        if not t1 > t0:
            what = "repeats" if t1 == t0 else "goes backwards from"
            raise InputError(path, f"line {line_no}", f"time {t1} {what} {t0} (times must "
                             "strictly increase)")
    return np.array([t for _, _, t in rows], dtype=np.float64)


# --------------------------------------------------------------------------- videos

def _rotation_cw_deg(path: Path, frame_rotation: int, metadata: dict) -> int:
    """The clockwise display rotation, a multiple of 90 in [0, 360)."""
    # PyAV's frame.rotation is the display matrix's counter-clockwise angle.
    deg = -float(frame_rotation)
    if deg == 0 and "rotate" in metadata:
        try:
            deg = float(metadata["rotate"])
        except ValueError:
            raise InputError(path, "rotate", f"not a number: {metadata['rotate']!r}") from None
    deg = deg % 360.0
    quarter = round(deg / 90.0)
    if abs(deg - 90.0 * quarter) > 1.0:
        raise InputError(path, "rotation", f"{deg} deg is not a multiple of 90")
    return int(90 * quarter) % 360


def _rotate(img: np.ndarray, rotation_deg: int) -> np.ndarray:
    codes = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180,
             270: cv2.ROTATE_90_COUNTERCLOCKWISE}
    return img if rotation_deg == 0 else cv2.rotate(img, codes[rotation_deg])


def _open_video(path: Path, csv_path: Path | None) -> CameraFrames:
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError) as e:
        raise InputError(path, "source", f"cannot open video ({e})") from None
    with container:
        if not container.streams.video:
            raise InputError(path, "streams", "no video stream")
        stream = container.streams.video[0]
        time_base = stream.time_base
        pts = []
        try:
            for packet in container.demux(stream):
                if packet.size == 0:
                    continue  # the demuxer's final flush packet
                if packet.pts is None:
                    raise InputError(path, "timestamps", "a frame has no PTS in the "
                                     "container; give timestamps: csv:PATH")
                pts.append(packet.pts)
            if not pts:
                raise InputError(path, "frames", "the video has no frames")
            container.seek(0)
            first = next(container.decode(stream), None)
        except av.FFmpegError as e:
            raise InputError(path, "frames", f"cannot read the video ({e})") from None
        if first is None or time_base is None:
            raise InputError(path, "frames", "no frame could be decoded")
        rotation = _rotation_cw_deg(path, first.rotation, dict(stream.metadata))
        width, height = first.width, first.height
    pts_sorted = np.sort(np.asarray(pts, dtype=np.int64))
    repeats = np.flatnonzero(np.diff(pts_sorted) <= 0)
    if repeats.size:
        i = int(repeats[0]) + 1
        raise InputError(path, "timestamps", f"frames {i - 1} and {i} share the PTS "
                         f"{pts_sorted[i]} (times must strictly increase)")
    if csv_path is not None:
        stamps, time_source = read_timestamps_csv(csv_path, count=len(pts)), f"csv:{csv_path}"
    else:
        stamps = pts_sorted * (time_base.numerator / time_base.denominator)
        time_source = "container PTS"
    if rotation in (90, 270):
        width, height = height, width

    def read_range(start: int, stop: int) -> Iterator[tuple[int, np.ndarray]]:
        return _read_video(path, pts_sorted, rotation, start, stop)

    return CameraFrames(np.asarray(stamps, dtype=np.float64), int(width), int(height),
                        rotation, str(path), time_source, read_range)


def _read_video(path: Path, pts_sorted: np.ndarray, rotation: int, start: int,
                stop: int) -> Iterator[tuple[int, np.ndarray]]:
    index_of = {int(p): i for i, p in enumerate(pts_sorted)}
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        if start > 0:
            container.seek(int(pts_sorted[start]), stream=stream, backward=True)
        try:
            for frame in container.decode(stream):
                i = index_of.get(frame.pts) if frame.pts is not None else None
                if i is None:
                    raise InputError(path, "frames", f"a decoded frame's PTS {frame.pts} "
                                     "is not among the container's packet PTS")
                if i < start:
                    continue
                if i >= stop:
                    break
                yield i, _rotate(frame.to_ndarray(format="bgr24"), rotation)
        except av.FFmpegError as e:
            raise InputError(path, "frames", f"cannot decode the video ({e})") from None


def write_video(path: str | os.PathLike, frames: Iterable[np.ndarray],
                timestamps_s: np.ndarray, codec: str = "libx264",
                rotation_deg: int = 0) -> Path:
    """Write BGR frames as a video whose frame PTS are ``timestamps_s`` (VFR allowed).

    Args:
        path: output file (.mp4 .mov .mkv; Matroska stores times to 1 ms only).
        frames: (H, W, 3) uint8 BGR images, H and W even, all the same size.
        timestamps_s: (F,) strictly increasing, >= 0, one per frame; stored on a 1/90000 s
            time base.
        codec: an encoder PyAV knows (yuv420p pixels).
        rotation_deg: clockwise display rotation written as the stream's display matrix
            (a phone held upright); the frames are stored as given.

    Returns:
        The path written (atomically: a temporary file renamed at the end).
    """
    path = Path(path)
    t = np.asarray(timestamps_s, dtype=np.float64)
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError("timestamps_s: expected a non-empty (F,) array of finite times >= 0")
    pts = np.round(t / float(WRITE_TIME_BASE)).astype(np.int64)
    if np.any(np.diff(pts) <= 0):
        raise ValueError("timestamps_s: must strictly increase (by >= 1/90000 s)")
    if rotation_deg % 90:
        raise ValueError(f"rotation_deg: {rotation_deg} is not a multiple of 90")
    step = float(np.median(np.diff(t))) if t.size > 1 else 1 / 30
    rate = Fraction(1 / step).limit_denominator(1001)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        _encode(tmp, frames, pts, codec, rate, rotation_deg)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _encode(tmp: str, frames: Iterable[np.ndarray], pts: np.ndarray, codec: str,
            rate: Fraction, rotation_deg: int) -> None:
    n = 0
    # MP4/MOV keep the first frame's time in the edit list, in the movie timescale
    # (ffmpeg's default 1/1000 s): on the write time base it keeps every PTS exact
    opts = ({"movie_timescale": str(WRITE_TIME_BASE.denominator)}
            if tmp.lower().endswith((".mp4", ".mov")) else {})
    with av.open(tmp, "w", options=opts) as container:
        stream = None
        for img in frames:
            if n >= len(pts):
                raise ValueError(f"frames: more frames than the {len(pts)} timestamps")
            img = np.ascontiguousarray(img)
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                raise ValueError(f"frames[{n}]: expected (H, W, 3) uint8 BGR, got "
                                 f"{img.shape} {img.dtype}")
            if stream is None:
                h, w = img.shape[:2]
                if h % 2 or w % 2:
                    raise ValueError(f"frames: width and height must be even, got {w}x{h}")
                stream = container.add_stream(codec, rate=rate)
                stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
                stream.time_base = WRITE_TIME_BASE
                stream.codec_context.time_base = WRITE_TIME_BASE
                if rotation_deg:
                    # ffmpeg's display angle is counter-clockwise.
                    stream.set_display_rotation(-float(rotation_deg))
            elif img.shape[:2] != (stream.height, stream.width):
                raise ValueError(f"frames[{n}]: size {img.shape[1]}x{img.shape[0]} differs "
                                 f"from the first frame's {stream.width}x{stream.height}")
            frame = av.VideoFrame.from_ndarray(img, format="bgr24")
            frame.pts, frame.time_base = int(pts[n]), WRITE_TIME_BASE
            for packet in stream.encode(frame):
                container.mux(packet)
            n += 1
        if n != len(pts):
            raise ValueError(f"frames: {n} frames for {len(pts)} timestamps")
        for packet in stream.encode():
            container.mux(packet)


# -------------------------------------------------------------------- image folders

def _natural_key(name: str) -> list:
    return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", name)]


def _read_image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(path, "image", "cannot decode the image")
    return img


def _open_image_folder(path: Path, csv_path: Path | None) -> CameraFrames:
    files = sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES),
                   key=lambda p: _natural_key(p.name))
    if not files:
        raise InputError(path, "source", f"no {'/'.join(IMAGE_SUFFIXES)} images")
    if csv_path is None:
        raise InputError(path, "timestamps", "an image folder needs timestamps: csv:PATH")
    stamps = read_timestamps_csv(csv_path, names=[p.name for p in files])
    h, w = _read_image(files[0]).shape[:2]

    def read_range(start: int, stop: int) -> Iterator[tuple[int, np.ndarray]]:
        for i in range(start, stop):
            img = _read_image(files[i])
            if img.shape[:2] != (h, w):
                raise InputError(files[i], "image", f"size {img.shape[1]}x{img.shape[0]} "
                                 f"differs from the first image's {w}x{h}")
            yield i, img

    return CameraFrames(stamps, int(w), int(h), 0, str(path), f"csv:{csv_path}", read_range)


# ------------------------------------------------------------------------------ bags

def _open_bag(path: Path, topic: str | None, csv_path: Path | None) -> CameraFrames:
    bag = resolve_bag_path(path)
    topic = check_topic(bag, topic, (IMAGE_MSGTYPE, COMPRESSED_MSGTYPE))
    with closing(iter_bag_messages(bag, topic)) as messages:
        first = next(messages, None)
    if first is None:
        raise InputError(bag, "topic", f"{topic} has no messages")
    h, w = _decode_image_msg(bag, f"{topic}[0]", first.msg).shape[:2]
    times = bag_times(bag, topic, progress=True)
    receive_ns = times.receive_time_ns
    if csv_path is not None:
        stamps = read_timestamps_csv(csv_path, count=len(receive_ns))
        time_source = f"csv:{csv_path}"
    else:
        stamps, time_source = times.timestamps_s, times.time_source
        bad = np.flatnonzero(np.diff(stamps) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            what = "repeats" if stamps[i] == stamps[i - 1] else "goes backwards from"
            raise InputError(bag, f"{topic}[{i}]", f"time {stamps[i]} s {what} "
                             f"{stamps[i - 1]} s ({time_source}; times must strictly "
                             "increase)")

    def read_range(start: int, stop: int) -> Iterator[tuple[int, np.ndarray]]:
        # Start at the first message received with frame `start`'s receive time.
        i = int(np.searchsorted(receive_ns, receive_ns[start], side="left"))
        with closing(iter_bag_messages(bag, topic, start_ns=int(receive_ns[start]))) as it:
            for m in it:
                if i >= stop:
                    break
                if i >= start:
                    yield i, _decode_image_msg(bag, f"{topic}[{i}]", m.msg)
                i += 1

    return CameraFrames(np.asarray(stamps, dtype=np.float64), int(w), int(h), 0,
                        f"{bag}:{topic}", time_source, read_range)


# encoding -> (channels, numpy dtype, cv2 conversion to BGR or None)
_ENCODINGS = {
    "bgr8": (3, np.uint8, None), "8uc3": (3, np.uint8, None),
    "rgb8": (3, np.uint8, cv2.COLOR_RGB2BGR),
    "bgra8": (4, np.uint8, cv2.COLOR_BGRA2BGR), "8uc4": (4, np.uint8, cv2.COLOR_BGRA2BGR),
    "rgba8": (4, np.uint8, cv2.COLOR_RGBA2BGR),
    "mono8": (1, np.uint8, cv2.COLOR_GRAY2BGR), "8uc1": (1, np.uint8, cv2.COLOR_GRAY2BGR),
    "mono16": (1, np.uint16, cv2.COLOR_GRAY2BGR), "16uc1": (1, np.uint16, cv2.COLOR_GRAY2BGR),
}


def _decode_image_msg(path: Path, where: str, msg) -> np.ndarray:
    """(H, W, 3) uint8 BGR from a sensor_msgs Image or CompressedImage message."""
    data = np.asarray(msg.data, dtype=np.uint8)
    if not hasattr(msg, "encoding"):  # CompressedImage: jpeg / png bytes
        img = cv2.imdecode(data, cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(path, where, f"cannot decode the {msg.format!r} image")
        return img
    enc = msg.encoding.lower()
    if enc not in _ENCODINGS:
        raise InputError(path, where, f"unsupported encoding {msg.encoding!r} (supported: "
                         f"{', '.join(sorted(_ENCODINGS))})")
    channels, dtype, conversion = _ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = w * channels * np.dtype(dtype).itemsize
    if step < row_bytes or data.size < h * step:
        raise InputError(path, where, f"{data.size} bytes for {w}x{h} {msg.encoding} "
                         f"(step {step})")
    rows = data[:h * step].reshape(h, step)[:, :row_bytes]
    img = rows.copy().view(np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<"))
    img = img.reshape(h, w, channels) if channels > 1 else img.reshape(h, w)
    if dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    img = np.ascontiguousarray(img)
    return img if conversion is None else cv2.cvtColor(img, conversion)
