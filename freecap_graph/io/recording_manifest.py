"""The recording manifest (``recording.yaml``, docs/RECORDING.md) as typed data.

Like ``session.yaml`` it is a versioned data file: its entries name files, checked where
they are read; keys it does not know are refused here (a typo in a manifest should not
pass silently). Paths stay as written; readers take them relative to ``base``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from freecap_graph.io.config import read_yaml
from freecap_graph.io.errors import InputError

RECORDING_FORMAT = "freecap-recording"
RECORDING_VERSION = 1
RECORDING_MANIFEST = "recording.yaml"

_LIDAR_KEYS = ("source", "topic", "timestamps", "rate_hz", "level_ground")
_CAMERA_KEYS = ("id", "source", "topic", "timestamps", "intrinsics", "keypoints")
_TOP_KEYS = ("format", "version", "name", "lidar", "cameras", "ground_truth")


@dataclass(frozen=True)
class LidarSpec:
    """The manifest's ``lidar`` entry.

    Attributes:
        source: sweep folder or bag, as written (relative to the manifest's folder).
        topic: bags: the PointCloud2 topic; None for the only one.
        timestamps: ``auto`` | ``filename`` | ``bag`` | ``csv:PATH``.
        rate_hz: the sweep rate when file names are frame numbers; None otherwise.
        level_ground: rotate the fitted ground plane level and to z = 0.
    """

    source: str
    topic: str | None = None
    timestamps: str = "auto"
    rate_hz: float | None = None
    level_ground: bool = True


@dataclass(frozen=True)
class CameraSpec:
    """One ``cameras`` entry.

    Attributes:
        camera_id: the camera's name (``id``).
        source: video, image folder or bag.
        topic: bags: the Image / CompressedImage topic.
        timestamps: ``auto`` | ``csv:PATH``.
        intrinsics: a calibration file path, or a mapping (``fx fy cx cy`` or ``hfov_deg``).
        keypoints: optional 2D keypoints already computed: an OpenPose JSON folder, a COCO
            results JSON, or a ``freecap detect2d`` ``.npz``.
    """

    camera_id: str
    source: str
    intrinsics: str | Mapping[str, Any]
    topic: str | None = None
    timestamps: str = "auto"
    keypoints: str | None = None


@dataclass(frozen=True)
class RecordingManifest:
    """A parsed ``recording.yaml``.

    Attributes:
        path: the manifest file; base: its folder (relative paths start there).
        name: the recording's name.
        lidar: the LiDAR entry; cameras: the camera entries (ids unique).
        ground_truth: optional session folder whose ground truth goes with the recording
            (the simulator writes one), for evaluation.
    """

    path: Path
    name: str
    lidar: LidarSpec
    cameras: tuple[CameraSpec, ...]
    ground_truth: str | None = None

    @property
    def base(self) -> Path:
        return self.path.parent


def _unknown(d: Mapping, known: tuple[str, ...], path: Path, where: str) -> None:
    extra = sorted(repr(k) if not isinstance(k, str) or not k.isprintable() or not k else k
                   for k in set(d) - set(known))  # YAML keys may be numbers, dates, ...
    if extra:
        raise InputError(path, f"{where}{extra[0]}", f"unknown key (known: {', '.join(known)})")


def _str(d: Mapping, key: str, path: Path, where: str, required: bool = False) -> str | None:
    v = d.get(key)
    if v is None:
        if required:
            raise InputError(path, f"{where}{key}", "missing")
        return None
    if not isinstance(v, str) or not v:
        raise InputError(path, f"{where}{key}", f"expected a non-empty string, got {v!r}")
    return v


def _positive_number(v: Any) -> bool:
    """A finite number > 0 (not a bool; an integer beyond float range is not finite)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return 0 < float(v) < math.inf
    except OverflowError:
        return False


def manifest_path(recording: str | Path) -> Path:
    """The manifest of ``recording``: the file itself, or ``recording.yaml`` in a folder."""
    p = Path(recording)
    return p / RECORDING_MANIFEST if p.is_dir() else p


def is_recording(path: str | Path) -> bool:
    """True when ``path`` is a recording (a manifest, or a folder holding one)."""
    p = manifest_path(path)
    return p.is_file() and p.suffix in (".yaml", ".yml")


def read_recording_manifest(recording: str | Path) -> RecordingManifest:
    """Parse and check a recording manifest (a file, or a folder holding
    ``recording.yaml``). Raises ``InputError`` naming the file and the field."""
    path = manifest_path(recording)
    m = read_yaml(path, "manifest")
    if not isinstance(m, dict):
        raise InputError(path, "<root>", "top level must be a mapping")
    _unknown(m, _TOP_KEYS, path, "")
    if m.get("format") != RECORDING_FORMAT:
        raise InputError(path, "format", f"expected {RECORDING_FORMAT!r}, got {m.get('format')!r}")
    ver = m.get("version")
    if not isinstance(ver, int) or ver < 1:
        raise InputError(path, "version", f"must be a positive integer, got {ver!r}")
    if ver > RECORDING_VERSION:
        raise InputError(path, "version", f"version {ver} is newer than this freecap-graph "
                                          f"supports ({RECORDING_VERSION})")
    lid = m.get("lidar")
    if not isinstance(lid, dict):
        raise InputError(path, "lidar", "missing, or not a mapping")
    _unknown(lid, _LIDAR_KEYS, path, "lidar.")
    rate = lid.get("rate_hz")
    if rate is not None and not _positive_number(rate):
        raise InputError(path, "lidar.rate_hz", f"must be a positive number, got {rate!r}")
    level = lid.get("level_ground", True)
    if not isinstance(level, bool):
        raise InputError(path, "lidar.level_ground", f"expected true/false, got {level!r}")
    lidar = LidarSpec(_str(lid, "source", path, "lidar.", required=True),
                      _str(lid, "topic", path, "lidar."),
                      _str(lid, "timestamps", path, "lidar.") or "auto",
                      None if rate is None else float(rate), level)
    cams_in = m.get("cameras") or []
    if not isinstance(cams_in, list):
        raise InputError(path, "cameras", "must be a list")
    cams, seen = [], set()
    for i, c in enumerate(cams_in):
        w = f"cameras[{i}]."
        if not isinstance(c, dict):
            raise InputError(path, f"cameras[{i}]", "must be a mapping")
        _unknown(c, _CAMERA_KEYS, path, w)
        cid = c.get("id")
        if not isinstance(cid, (str, int)) or isinstance(cid, bool) or str(cid) == "":
            raise InputError(path, w + "id", f"expected a name, got {cid!r}")
        cid = str(cid)
        if cid in seen:
            raise InputError(path, w + "id", f"duplicate camera id {cid!r}")
        seen.add(cid)
        intr = c.get("intrinsics")
        if intr is None:
            raise InputError(path, w + "intrinsics", "missing: a calibration file, "
                                                     "{fx, fy, cx, cy} or {hfov_deg}")
        if not isinstance(intr, (str, dict)):
            raise InputError(path, w + "intrinsics", f"expected a path or a mapping, got {intr!r}")
        cams.append(CameraSpec(cid, _str(c, "source", path, w, required=True), intr,
                               _str(c, "topic", path, w), _str(c, "timestamps", path, w) or "auto",
                               _str(c, "keypoints", path, w)))
    name = m.get("name") or path.parent.name
    return RecordingManifest(path, str(name), lidar, tuple(cams),
                             _str(m, "ground_truth", path, ""))
