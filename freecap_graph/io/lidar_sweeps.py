"""LiDAR sweeps of a recording: a folder of per-sweep files or a bag topic, with times.

``open_lidar_sweeps`` finds the sweeps and their times and returns a lazy ``LidarSweeps``;
each ``read(i)`` loads one sweep. Sweeps are in time order.

Times (``timestamps``):
    ``auto``: ``bag`` for a bag, ``filename`` for a folder.
    ``bag``: the messages' header stamps (the receive time where they lack them).
    ``filename``: the last number in each file name (``1699999999.123456.pcd``,
        ``1699999999123456789.bin``); the unit (s, ms, µs, ns) is the one that puts the
        median step between sweeps in 0.02-1 s. Integer names with step 1 are a frame
        counter, accepted only with ``rate_hz`` (then every name is a frame number).
    ``csv:PATH``: seconds, one row per sweep in file (or bag) order, or ``name,time`` rows
        for a folder; a header row is allowed. In file order the times must increase.
"""

from __future__ import annotations

import csv
import logging
import re
import statistics
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path

import numpy as np

from freecap_graph.io import rosbag
from freecap_graph.io.errors import InputError
from freecap_graph.io.pointcloud import read_point_cloud

logger = logging.getLogger(__name__)

SWEEP_SUFFIXES = (".pcd", ".ply", ".bin", ".npy")
# unit name -> units per second; the detected unit puts the median step in this range
FILENAME_UNITS = {"s": 1, "ms": 10**3, "µs": 10**6, "ns": 10**9}
STEP_RANGE_S = (0.02, 1.0)
_NUMBER = re.compile(r"\d+(?:\.\d+)?")
_DIGITS = re.compile(r"(\d+)")


@dataclass(frozen=True, eq=False)
class LidarSweeps:
    """The sweeps of one LiDAR, in time order, read lazily.

    Attributes:
        timestamps_s: (F,) float64 strictly increasing sweep times, s, in the sensor's clock.
        time_source: where the times came from, e.g. ``"filename (ms)"``,
            ``"bag header stamps"``, ``"csv times.csv"``.
        source: the folder or bag.
        files: (folder sources) the F sweep files, in time order; empty for a bag.
        topic: (bag sources) the PointCloud2 topic; None for a folder.
        receive_time_ns: (bag sources) (F,) int64 the bag's receive time of each sweep.
        occurrence: (bag sources) (F,) int64 index among the messages received at that time.

    A bag source keeps the bag open between reads: ``close()`` it (or use ``with``) when done.
    """

    timestamps_s: np.ndarray
    time_source: str
    source: Path
    files: tuple[Path, ...] = ()
    topic: str | None = None
    receive_time_ns: np.ndarray | None = None
    occurrence: np.ndarray | None = None
    _open_bag: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __len__(self) -> int:
        return int(self.timestamps_s.shape[0])

    def read(self, i: int) -> np.ndarray:
        """Sweep ``i`` as (N, 3) float32 finite x, y, z (NaN "no return" points dropped).

        Raises:
            IndexError: ``i`` outside ``[0, len)``.
            InputError: the file or message cannot be read.
        """
        if not 0 <= i < len(self):
            raise IndexError(f"sweep {i} of {len(self)}")
        if self.topic is None:
            return read_point_cloud(self.files[i])
        bag = self._open_bag.get("bag")
        if bag is None:
            bag = self._open_bag["bag"] = rosbag.BagTopic(self.source, self.topic)
        m = bag.message_at(int(self.receive_time_ns[i]), int(self.occurrence[i]))
        return rosbag.read_pointcloud2(m.msg, source=f"{self.source} {self.topic}")

    def close(self) -> None:
        """Close the bag a bag source holds open (a no-op for folders); reads reopen it."""
        bag = self._open_bag.pop("bag", None)
        if bag is not None:
            bag.close()

    def __enter__(self) -> LidarSweeps:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getstate__(self) -> dict:
        # an open bag does not travel (e.g. to a Dask worker): the copy reopens it
        state = dict(self.__dict__)
        state["_open_bag"] = {}
        return state


def _natural_key(name: str) -> list:
    return [int(s) if s.isdigit() else s for s in _DIGITS.split(name)]


def _is_bag(p: Path) -> bool:
    """A ``.bag`` file, a ROS2 bag folder, or a file inside one (its metadata or storage)."""
    if p.is_file():
        return p.suffix.lower() == ".bag" or (p.parent / "metadata.yaml").is_file()
    return (p / "metadata.yaml").is_file()


def _sweep_files(folder: Path) -> list[Path]:
    files = [f for f in folder.iterdir() if f.is_file() and not f.name.startswith(".")
             and f.suffix.lower() in SWEEP_SUFFIXES]
    if not files:
        raise InputError(folder, "source", f"no sweep files ({' '.join(SWEEP_SUFFIXES)})")
    kinds = sorted({f.suffix.lower() for f in files})
    if len(kinds) > 1:
        raise InputError(folder, "source", f"mixed sweep file types ({' '.join(kinds)}); "
                                           f"keep one type per folder")
    return sorted(files, key=lambda f: _natural_key(f.name))


# --- times from file names ------------------------------------------------------------

def _filename_times(folder: Path, files: list[Path], rate_hz: float | None
                    ) -> tuple[np.ndarray, str]:
    numbers = []
    for f in files:
        found = _NUMBER.findall(f.stem)
        if not found:
            raise InputError(f, "timestamps", "no number in the file name to take a time from")
        numbers.append(found[-1])
    values = [Decimal(n) for n in numbers]
    integers = all("." not in n for n in numbers)
    if rate_hz is not None:
        if not rate_hz > 0:
            raise InputError(folder, "rate_hz", f"must be > 0, got {rate_hz}")
        if not integers:
            raise InputError(folder, "rate_hz", "given, but the file names are not integer "
                                                "frame numbers")
        times = np.array([float(v) / float(rate_hz) for v in values])
        return times, f"filename (frame number at {rate_hz:g} Hz)"
    if len(files) < 2:
        raise InputError(folder, "timestamps", "one sweep: the unit of the file-name number "
                                               "cannot be told from a step; use csv:PATH")
    ordered = sorted(values)
    steps = [b - a for a, b in zip(ordered, ordered[1:]) if b > a]
    if not steps:
        raise InputError(folder, "timestamps", "every file name holds the same number")
    step = statistics.median(steps)
    if integers and step == 1:
        raise InputError(folder, "timestamps", "the file names are a frame counter (step 1), "
                                               "not times: give rate_hz or csv:PATH")
    lo, hi = STEP_RANGE_S
    for unit, per_s in FILENAME_UNITS.items():
        if Decimal(repr(lo)) * per_s <= step <= Decimal(repr(hi)) * per_s:
            return np.array([float(v / per_s) for v in values]), f"filename ({unit})"
    raise InputError(folder, "timestamps", f"the median step between file-name numbers, "
                                           f"{step}, is {lo}-{hi} s in none of "
                                           f"{', '.join(FILENAME_UNITS)}")


# --- times from a CSV -----------------------------------------------------------------

def _csv_rows(path: Path) -> list[tuple[int, list[str]]]:
    """(line number, cells) of the non-blank, non-comment rows; a header row dropped."""
    if not path.is_file():
        raise InputError(path, "timestamps", "timestamps CSV not found")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fp:
            rows = [(n, [c.strip() for c in row]) for n, row in enumerate(csv.reader(fp), 1)]
    except (UnicodeDecodeError, csv.Error) as e:
        raise InputError(path, "timestamps", f"not a readable CSV ({e})") from None
    rows = [(n, r) for n, r in rows if any(r) and not r[0].startswith("#")]
    if rows and not _is_number(rows[0][1][-1]):
        rows = rows[1:]
    if not rows:
        raise InputError(path, "timestamps", "no time rows")
    widths = {len(r) for _, r in rows}
    if len(widths) != 1 or widths.pop() not in (1, 2):
        raise InputError(path, "timestamps", "expected one column (time) or two (name,time) "
                                             "in every row")
    return rows


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _csv_time(path: Path, line: int, cell: str) -> float:
    try:
        t = float(cell)
    except ValueError:
        raise InputError(path, f"line {line}", f"time {cell!r} is not a number") from None
    if not np.isfinite(t):
        raise InputError(path, f"line {line}", f"time {cell!r} is not finite")
    return t


def _csv_times(path: Path, names: list[str] | None, count: int) -> np.ndarray:
    """Times for ``count`` sweeps (file order); ``names``: the files, None for a bag."""
    rows = _csv_rows(path)
    if len(rows[0][1]) == 1:
        if len(rows) != count:
            raise InputError(path, "timestamps", f"{len(rows)} times for {count} sweeps")
        times = np.array([_csv_time(path, n, r[0]) for n, r in rows])
        for k in range(1, count):
            now, before = float(times[k]), float(times[k - 1])
            if now <= before:
                word = "repeats" if now == before else "goes backwards"
                raise InputError(path, f"line {rows[k][0]}", f"time {word} ({now!r} after "
                                                             f"{before!r}); times in file "
                                                             f"order must increase")
        return times
    if names is None:
        raise InputError(path, "timestamps", "name,time rows are for a folder of sweeps; a "
                                             "bag takes one time per message")
    index = {}
    for k, name in enumerate(names):
        index[name] = k
        index.setdefault(Path(name).stem, k)
    times = np.full(count, np.nan)
    for n, (name, cell) in rows:
        if name not in index:
            raise InputError(path, f"line {n}", f"no sweep file named {name!r}")
        times[index[name]] = _csv_time(path, n, cell)
    missing = [names[k] for k in np.flatnonzero(np.isnan(times))]
    if missing:
        raise InputError(path, "timestamps", f"no time for {len(missing)} sweeps (first: "
                                             f"{missing[0]})")
    return times


# --- opening ---------------------------------------------------------------------------

def _time_order(where: Path, times: np.ndarray, names: list[str]) -> np.ndarray:
    """The permutation that sorts ``times``; a repeated time raises ``InputError``."""
    order = np.argsort(times, kind="stable")
    t = times[order]
    dup = np.flatnonzero(np.diff(t) <= 0)
    if dup.size:
        a, b = order[dup[0]], order[dup[0] + 1]
        raise InputError(where, "timestamps", f"{names[a]} and {names[b]} have the same time "
                                              f"{float(t[dup[0]])!r} s")
    return order


def _resolve(path: str | Path, base: str | Path | None) -> Path:
    p = Path(path)
    return Path(base) / p if base is not None and not p.is_absolute() else p


def _csv_path(timestamps: str, base: str | Path | None) -> Path | None:
    if timestamps.startswith("csv:"):
        return _resolve(timestamps[4:], base)
    return None


def open_lidar_sweeps(source: str | Path, topic: str | None = None, timestamps: str = "auto",
                      base: str | Path | None = None, rate_hz: float | None = None, *,
                      progress: bool = False) -> LidarSweeps:
    """Find the sweeps of a LiDAR source and their times (reads no cloud).

    Args:
        source: a folder of per-sweep ``.pcd`` / ``.ply`` / ``.bin`` (KITTI) / ``.npy``
            files (one type), a ROS1 ``.bag`` or a ROS2 bag folder (``metadata.yaml``).
        topic: bags: the ``sensor_msgs/PointCloud2`` topic (default: the only one).
        timestamps: ``auto`` | ``filename`` | ``bag`` | ``csv:PATH`` (module docstring).
        base: the folder relative ``source`` and CSV paths are taken from (the manifest's).
        rate_hz: the sweep rate when file names are frame numbers.
        progress: a progress bar over a bag's messages.

    Returns:
        The sweeps, sorted by time.

    Raises:
        InputError: a missing or unreadable source or CSV, a missing topic or one of another
            type, times that repeat (or go backwards in a CSV's file order), a file-name unit
            that cannot be told, a frame counter without ``rate_hz``.
    """
    src = _resolve(source, base)
    modes = ("auto", "filename", "bag")
    if timestamps not in modes and not timestamps.startswith("csv:"):
        raise InputError(src, "timestamps", f"expected auto, filename, bag or csv:PATH, got "
                                            f"{timestamps!r}")
    if not src.exists():
        raise InputError(src, "source", "not found")
    csv_path = _csv_path(timestamps, base)
    if _is_bag(src):
        return _open_bag(src, topic, timestamps, csv_path, progress)
    if not src.is_dir():
        raise InputError(src, "source", "expected a folder of sweep files, a ROS1 .bag or a "
                                        "ROS2 bag folder (metadata.yaml)")
    if timestamps == "bag":
        raise InputError(src, "timestamps", "'bag' needs a bag source; this is a folder")
    files = _sweep_files(src)
    names = [f.name for f in files]
    if csv_path is not None:
        times, time_source = _csv_times(csv_path, names, len(files)), f"csv {csv_path.name}"
    else:
        times, time_source = _filename_times(src, files, rate_hz)
    order = _time_order(src, times, names)
    ts = np.ascontiguousarray(times[order], dtype=np.float64)
    ts.setflags(write=False)
    logger.info("%s: %d sweeps, %.3f-%.3f s, times from %s", src, len(files), ts[0], ts[-1],
                time_source)
    return LidarSweeps(ts, time_source, src, files=tuple(files[k] for k in order))


def _open_bag(src: Path, topic: str | None, timestamps: str, csv_path: Path | None,
              progress: bool) -> LidarSweeps:
    if timestamps == "filename":
        raise InputError(src, "timestamps", "'filename' needs a folder of sweeps; this is a "
                                            "bag (use auto, bag or csv:PATH)")
    bag = rosbag.resolve_bag_path(src)
    topic = rosbag.check_topic(bag, topic, (rosbag.POINTCLOUD2,))
    bt = rosbag.bag_times(bag, topic, progress=progress)
    count = bt.receive_time_ns.shape[0]
    if count == 0:
        raise InputError(bag, "topic", f"{topic} has no messages")
    times, time_source = bt.timestamps_s, bt.time_source
    if csv_path is not None:
        times, time_source = _csv_times(csv_path, None, count), f"csv {csv_path.name}"
    occurrence = np.zeros(count, np.int64)
    seen: dict[int, int] = {}
    for k, t in enumerate(bt.receive_time_ns.tolist()):
        occurrence[k] = seen.get(t, 0)
        seen[t] = occurrence[k] + 1
    order = _time_order(bag, times, [f"message {k}" for k in range(count)])
    ts = np.ascontiguousarray(times[order], dtype=np.float64)
    arrays = [ts, bt.receive_time_ns[order], occurrence[order]]
    for a in arrays:
        a.setflags(write=False)
    logger.info("%s %s: %d sweeps, %.3f-%.3f s, times from %s", bag, topic, count, ts[0],
                ts[-1], time_source)
    return LidarSweeps(arrays[0], time_source, bag, topic=topic, receive_time_ns=arrays[1],
                       occurrence=arrays[2])
