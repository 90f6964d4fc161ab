"""On-disk session format: a folder with a versioned ``session.yaml`` and ``.npz`` arrays.

Layout::

    SESSION/
      session.yaml              manifest (this module's SCHEMA_VERSION)
      lidar/people.npz          LidarPeople arrays
      lidar/scans.npz           optional LidarScans arrays
      cameras/<id>.npz          CameraPeople arrays, one per camera
      ground_truth.npz          optional GroundTruth arrays

Every ``.npz`` is read with ``allow_pickle=False``. Every error on bad input is an
``InputError`` naming the file and the field.

A session is confined to its folder: camera ids are file names (``[A-Za-z0-9_.-]+``, not
``.`` or ``..``), and every path in the manifest must resolve (symlinks followed) inside
the folder, unless ``read_session(..., allow_outside=True)`` (``--allow-outside-paths``).

Physically impossible content is refused: confidences outside [0, 1], negative point
counts, coordinates farther than ``MAX_COORD_M`` from the origin (float precision: the
scans are float32, whose step at 1e5 m is 8 mm; a recording in a geodetic frame must be
recentred first), and intrinsics the camera model refuses (``CameraIntrinsics``). A
``rate_hz`` that contradicts the timestamps (more than ``RATE_TOLERANCE`` off the median
step) is replaced by the timestamps' rate, with a warning.
"""

from __future__ import annotations

import logging
import math
import os
import re
import tokenize
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from freecap_graph.core.skeleton import CONVENTIONS
from freecap_graph.core.types import (
    CameraIntrinsics,
    CameraPeople,
    CameraSource,
    CameraStream,
    GroundTruth,
    LidarPeople,
    LidarScans,
    RecordingInfo,
    Session,
    ShapeError,
    SmplParams,
)
from freecap_graph.io.atomic import atomic_savez, atomic_write_text
from freecap_graph.io.config import read_yaml
from freecap_graph.io.errors import InputError

FORMAT_NAME = "freecap-session"
SCHEMA_VERSION = 1
MANIFEST = "session.yaml"

#: coordinates (LiDAR keypoints and scans, world frame) farther than this are refused, m
MAX_COORD_M = 1e5
#: a manifest rate_hz more than this fraction off the timestamps' median step is replaced
RATE_TOLERANCE = 0.10

_CAMERA_ID = re.compile(r"[A-Za-z0-9_.-]+")

logger = logging.getLogger(__name__)


def check_camera_id(camera_id: str, path: str | Path, field: str) -> str:
    """``camera_id`` if it is a safe file name (``[A-Za-z0-9_.-]+``, not ``.``/``..``): it
    names ``cameras/<id>.npz`` and the result's files. Else ``InputError(path, field)``."""
    if not _CAMERA_ID.fullmatch(camera_id) or camera_id in (".", ".."):
        raise InputError(path, field, f"camera id {camera_id!r} must be letters, digits, "
                                      "'_', '.', '-' (a file name: no path separators)")
    return camera_id


# --- writing ----------------------------------------------------------------------------

def write_session(session: Session, out_dir: str | Path) -> Path:
    """Write ``session`` to ``out_dir`` (created). Each file is written atomically, and the
    manifest last, so a folder without ``session.yaml`` is an incomplete write."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lp = session.lidar_people
    if not session.lidar_people_pending:
        atomic_savez(out / "lidar/people.npz", timestamps_s=lp.timestamps_s,
                     track_ids=lp.track_ids, keypoints_w=lp.keypoints_w,
                     keypoint_conf=lp.keypoint_conf, body_pose=lp.body_pose,
                     num_points=lp.num_points)
    manifest: dict[str, Any] = {
        "format": FORMAT_NAME,
        "schema_version": SCHEMA_VERSION,
        "name": session.name,
        "units": {"length": "m", "time": "s", "angle": "rad", "image": "px"},
        "world_frame": "lidar",
        "lidar": {"rate_hz": float(session.lidar_rate_hz), "keypoint_convention": "smpl24"},
        "cameras": [],
    }
    if not session.lidar_people_pending:
        manifest["lidar"]["people"] = "lidar/people.npz"
    if session.recording is not None:
        manifest["recording"] = _recording_manifest(session.recording)
    if session.scans is not None:
        s = session.scans
        atomic_savez(out / "lidar/scans.npz", timestamps_s=s.timestamps_s, points_w=s.points_w,
                     offsets=s.offsets, labels=s.labels)
        manifest["lidar"]["scans"] = "lidar/scans.npz"
    for cam in session.cameras:
        rel = f"cameras/{check_camera_id(cam.camera_id, out / MANIFEST, 'cameras.id')}.npz"
        p = cam.people
        atomic_savez(out / rel, timestamps_s=p.timestamps_s, track_ids=p.track_ids,
                     keypoints_px=p.keypoints_px, body_pose=p.body_pose)
        k = cam.intrinsics
        manifest["cameras"].append({
            "id": cam.camera_id,
            "rate_hz": float(cam.rate_hz),
            "keypoint_convention": p.convention,
            "intrinsics": {"K": k.K.tolist(), "dist": k.dist.tolist(),
                           "width_px": int(k.width_px), "height_px": int(k.height_px)},
            "observations": rel,
        })
    if session.ground_truth is not None:
        _write_ground_truth(session.ground_truth, out / "ground_truth.npz")
        manifest["ground_truth"] = "ground_truth.npz"
    atomic_write_text(out / MANIFEST, yaml.safe_dump(manifest, sort_keys=False))
    return out


def _recording_manifest(r: RecordingInfo) -> dict[str, Any]:
    return {"manifest": r.manifest, "lidar_source": r.lidar_source,
            "lidar_time_source": r.lidar_time_source, "level_T": r.level_T.tolist(),
            "cameras": [{"id": c.camera_id, "source": c.source, "time_source": c.time_source,
                         "intrinsics_source": c.intrinsics_source,
                         "intrinsics_approximate": bool(c.intrinsics_approximate)}
                        for c in r.cameras]}


def _read_recording(d: Any, mpath: Path) -> RecordingInfo:
    if not isinstance(d, dict):
        raise InputError(mpath, "recording", "must be a mapping")
    try:
        level_T = np.asarray(d.get("level_T", np.eye(4).tolist()), dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(mpath, "recording.level_T", "must be a 4x4 list of numbers") from None
    if level_T.shape != (4, 4) or not np.all(np.isfinite(level_T)):
        raise InputError(mpath, "recording.level_T", f"expected a finite 4x4, got {level_T.shape}")
    cams = []
    cam_list = d.get("cameras") or []
    if not isinstance(cam_list, list):
        raise InputError(mpath, "recording.cameras", f"must be a list, got {cam_list!r}")
    for i, c in enumerate(cam_list):
        p = f"recording.cameras[{i}]."
        cams.append(CameraSource(str(_req(c, "id", mpath, p)), str(c.get("source", "")),
                                 str(c.get("time_source", "")),
                                 str(c.get("intrinsics_source", "")),
                                 bool(c.get("intrinsics_approximate", False))))
    return RecordingInfo(str(d.get("manifest", "")), str(d.get("lidar_source", "")),
                         str(d.get("lidar_time_source", "")), level_T, tuple(cams))


def _write_ground_truth(gt: GroundTruth, path: Path) -> None:
    arrays: dict[str, np.ndarray] = {
        "person_ids": gt.person_ids,
        "joints_w": gt.joints_w,
        "smpl_theta": np.stack([s.theta for s in gt.smpl]) if gt.smpl else np.zeros((0, 0, 24, 3)),
        "smpl_beta": np.stack([s.beta for s in gt.smpl]) if gt.smpl else np.zeros((0, 10)),
        "smpl_trans": np.stack([s.trans for s in gt.smpl]) if gt.smpl else np.zeros((0, 0, 3)),
        "smpl_model": np.array(gt.smpl[0].model_name if gt.smpl else ""),
        "lidar_track_person": gt.lidar_track_person,
        "camera_ids": np.array(sorted(gt.camera_wTc), dtype=str),
    }
    for cid in gt.camera_wTc:
        arrays[f"cam_{cid}_wTc"] = gt.camera_wTc[cid]
        arrays[f"cam_{cid}_times_s"] = gt.camera_times_s[cid]
        arrays[f"cam_{cid}_track_person"] = gt.camera_track_person.get(cid, np.zeros(0, np.int64))
    if gt.point_person_ids is not None:
        arrays["point_person_ids"] = gt.point_person_ids
    atomic_savez(path, **arrays)


# --- reading ----------------------------------------------------------------------------

@dataclass(frozen=True)
class _Npz:
    """A loaded ``.npz`` whose lookups raise ``InputError`` naming the file and key."""

    path: Path
    data: dict[str, np.ndarray]

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self.data:
            raise InputError(self.path, key, f"missing array (file has: {sorted(self.data)})")
        return self.data[key]

    def get(self, key: str) -> np.ndarray | None:
        return self.data.get(key)


def _is_file(path: Path, field: str) -> bool:
    """``path.is_file()``; ``InputError`` for a path the OS refuses (too long, a NUL)."""
    try:
        return path.is_file()
    except (OSError, ValueError) as e:
        raise InputError(path, field, f"not a usable path ({e})") from None


def _load_npz(path: Path, field: str) -> _Npz:
    if not _is_file(path, field):
        raise InputError(path, field, "file not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            return _Npz(path, {k: z[k] for k in z.files})
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError,
            SyntaxError, tokenize.TokenError) as e:  # a header numpy cannot parse
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise InputError(path, field, f"not a readable .npz ({reason})") from None
    except MemoryError:  # numpy allocates an array header's shape before reading the data
        raise InputError(path, field, "not a readable .npz: an array header claims an "
                                      "array larger than memory") from None


def _arrays(z: _Npz, *keys: str) -> list[np.ndarray]:
    """The arrays ``keys`` of ``z``, each at least 1-D (else ``InputError`` naming it)."""
    out = [z[k] for k in keys]
    for k, a in zip(keys, out):
        if a.ndim == 0:
            raise InputError(z.path, k, f"expected an array, got a scalar ({a.dtype})")
    return out


def _mapping(d: Any, path: Path, field: str) -> dict:
    """``d`` if it is a mapping, else ``InputError(path, field)``."""
    if not isinstance(d, dict):
        raise InputError(path, field, f"must be a mapping, got {d!r}")
    return d


def _req(d: dict, key: str, path: Path, prefix: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise InputError(path, f"{prefix}{key}", "missing")
    return d[key]


def _wrap(path: Path, fn, *args, **kw):
    """Build a dataclass, turning its ShapeError into an InputError naming the file."""
    try:
        return fn(*args, **kw)
    except ShapeError as e:
        field, _, reason = str(e).partition(": ")
        raise InputError(path, field, reason) from None
    except ValueError as e:  # e.g. UnknownConventionError
        raise InputError(path, "keypoint_convention", str(e)) from None


def _inside(root: Path, rel: Any, mpath: Path, field: str, allow_outside: bool) -> Path:
    """``root / rel``, refused (``InputError``) unless it resolves inside ``root``: a path
    with ``..``, an absolute path, or a symlink leaving the folder (``allow_outside``
    accepts them)."""
    if not isinstance(rel, str) or not rel:
        raise InputError(mpath, field, f"must be a relative path, got {rel!r}")
    path = root / rel
    if allow_outside:
        return path
    real_root = root.resolve()
    try:
        real = path.resolve()
    except (OSError, ValueError) as e:  # a NUL byte, a name too long, a symlink loop
        raise InputError(mpath, field, f"not a usable path {rel!r} ({e})") from None
    if not real.is_relative_to(real_root):
        lexical = Path(os.path.normpath(real_root / rel))
        how = "a symlink leads" if lexical.is_relative_to(real_root) else "it resolves"
        raise InputError(mpath, field, f"{rel!r} is outside the session folder ({how} to "
                                       f"{real}); --allow-outside-paths allows it")
    return path


def _check_unit_interval(path: Path, field: str, conf: np.ndarray) -> None:
    """Confidences must lie in [0, 1] (NaN counts as missing)."""
    bad = np.isfinite(conf) & ((conf < 0) | (conf > 1))
    if bad.any():
        v = conf[bad]
        raise InputError(path, field, f"confidences must be in [0, 1]; {int(bad.sum())} are "
                                      f"not (from {float(v.min()):g} to {float(v.max()):g})")


def _check_coords(path: Path, field: str, xyz: np.ndarray) -> None:
    """World coordinates must lie within ``MAX_COORD_M`` of the origin (NaN: absent)."""
    if np.isinf(xyz).any():
        raise InputError(path, field, "contains inf")
    far = float(np.nanmax(np.abs(xyz))) if xyz.size and not np.isnan(xyz).all() else 0.0
    if far > MAX_COORD_M:
        raise InputError(path, field, f"coordinates up to {far:.3g} m from the origin; at most "
                                      f"{MAX_COORD_M:g} m is supported (float precision): "
                                      "recentre the world frame")


def _checked_rate(rate_hz: float, t: np.ndarray, mpath: Path, field: str) -> float:
    """The manifest's ``rate_hz``, or the timestamps' rate (1 / median step) with a warning
    when the two differ by more than ``RATE_TOLERANCE``."""
    if len(t) < 2:
        return rate_hz
    with np.errstate(over="ignore"):
        measured = 1.0 / float(np.median(np.diff(t.astype(np.float64))))
    if not (math.isfinite(measured) and measured > 0):
        raise InputError(mpath, field, f"the timestamps' median step gives no usable rate "
                                       f"({measured:g} Hz)")
    if abs(measured - rate_hz) > RATE_TOLERANCE * rate_hz:
        logger.warning("%s: %s is %g Hz but the timestamps' median step gives %.4g Hz; "
                       "using %.4g Hz", mpath, field, rate_hz, measured, measured)
        return measured
    return rate_hz


_MANIFEST_KEYS = ("format", "schema_version", "name", "units", "world_frame", "lidar",
                  "cameras", "ground_truth", "recording")
_LIDAR_KEYS = ("rate_hz", "keypoint_convention", "people", "scans")
_CAMERA_KEYS = ("id", "rate_hz", "keypoint_convention", "intrinsics", "observations")


def _warn_unknown(d: dict, known: tuple[str, ...], mpath: Path, where: str) -> None:
    """Keys a newer writer may add are read past, but said (a typo is not silent)."""
    extra = sorted(str(k) for k in d if k not in known)
    if extra:
        logger.warning("%s: %s: keys this freecap-graph does not know are ignored: %s "
                       "(known: %s)", mpath, where or "<root>", ", ".join(extra),
                       ", ".join(known))


def read_manifest(session_dir: str | Path) -> dict:
    """The checked header of a session's manifest (format, schema version, units).

    The manifest is a versioned data file, not a config (``io.config``): keys it does not
    know are ignored, and its entries name the ``.npz`` arrays, so ``read_session`` checks
    each entry where it reads it.
    """
    root = Path(session_dir)
    mpath = root / MANIFEST
    if not root.is_dir():
        raise InputError(root, "session", "not a directory")
    m = read_yaml(mpath, MANIFEST)
    if not isinstance(m, dict):
        raise InputError(mpath, "manifest", "top level must be a mapping")
    if m.get("format") != FORMAT_NAME:
        raise InputError(mpath, "format", f"expected {FORMAT_NAME!r}, got {m.get('format')!r}")
    ver = m.get("schema_version")
    if not isinstance(ver, int):
        raise InputError(mpath, "schema_version", f"must be an integer, got {ver!r}")
    if ver > SCHEMA_VERSION:
        raise InputError(mpath, "schema_version",
                         f"version {ver} is newer than this freecap-graph supports "
                         f"({SCHEMA_VERSION}); upgrade freecap-graph")
    if ver < 1:
        raise InputError(mpath, "schema_version", f"invalid version {ver}")
    units = _mapping(m.get("units") or {}, mpath, "units")
    if units.get("length", "m") != "m":
        raise InputError(mpath, "units.length",
                         f"only metres are supported, got {units['length']!r}")
    if m.get("world_frame", "lidar") != "lidar":
        raise InputError(mpath, "world_frame",
                         f"the world frame is the LiDAR's ('lidar'), got {m['world_frame']!r}")
    _warn_unknown(m, _MANIFEST_KEYS, mpath, "")
    return m


def _read_intrinsics(ci: dict, mpath: Path, prefix: str) -> CameraIntrinsics:
    intr = _req(ci, "intrinsics", mpath, prefix)
    p = prefix + "intrinsics."
    try:
        K = np.asarray(_req(intr, "K", mpath, p), dtype=np.float64)
        dist = np.asarray(intr.get("dist", [0.0] * 5), dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(mpath, p + "K", "must be a 3x3 list of numbers") from None
    if K.shape != (3, 3):
        raise InputError(mpath, p + "K", f"expected 3x3, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise InputError(mpath, p + "K", "contains NaN or inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(mpath, p + "K", f"focal length must be positive (fx={K[0, 0]}, "
                                         f"fy={K[1, 1]})")
    if dist.shape != (5,):
        raise InputError(mpath, p + "dist", f"expected 5 coefficients, got {dist.size}")
    w, h = _req(intr, "width_px", mpath, p), _req(intr, "height_px", mpath, p)
    if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
        raise InputError(mpath, p + "width_px/height_px", f"must be positive integers ({w}, {h})")
    try:
        return CameraIntrinsics(K, dist, w, h)
    except ShapeError as e:
        field, _, reason = str(e).partition(": ")
        raise InputError(mpath, p + field, reason) from None


def _rate(d: dict, mpath: Path, field: str) -> float:
    r = _req(d, "rate_hz", mpath, field + ".")
    try:
        ok = not isinstance(r, bool) and isinstance(r, (int, float)) and 0 < float(r) < math.inf
    except OverflowError:  # an integer beyond float range
        ok = False
    if not ok:
        raise InputError(mpath, f"{field}.rate_hz", f"must be a positive number, got {r!r}")
    return float(r)


def read_camera_observations(path: str | Path, convention: str | None = None) -> CameraPeople:
    """A camera observation file (``cameras/<id>.npz``, or ``freecap detect2d``'s output):
    timestamps_s, track_ids, keypoints_px, body_pose, and the keypoint convention (from the
    file's ``keypoint_convention`` when ``convention`` is None)."""
    path = Path(path)
    o = _load_npz(path, "observations")
    if convention is None:
        convention = str(o["keypoint_convention"])
    if convention not in CONVENTIONS:
        raise InputError(path, "keypoint_convention",
                         f"unknown convention {convention!r}; known: {sorted(CONVENTIONS)}")
    t, ids, kp, pose = _arrays(o, "timestamps_s", "track_ids", "keypoints_px", "body_pose")
    people = _wrap(path, CameraPeople, t, ids, kp, convention, pose)
    _check_unit_interval(path, "keypoints_px", people.keypoints_px[..., 2])
    return people


def read_session(session_dir: str | Path, *, load_scans: bool = True,
                 allow_outside: bool = False) -> Session:
    """Read and validate a session folder. Raises ``InputError`` on any malformed input,
    and on a manifest path that leaves the folder unless ``allow_outside`` (see module)."""
    root = Path(session_dir)
    m = read_manifest(root)
    mpath = root / MANIFEST
    lid = _mapping(_req(m, "lidar", mpath, ""), mpath, "lidar")
    _warn_unknown(lid, _LIDAR_KEYS, mpath, "lidar")
    lconv = lid.get("keypoint_convention", "smpl24")
    if lconv != "smpl24":
        raise InputError(mpath, "lidar.keypoint_convention",
                         f"LiDAR keypoints must be smpl24, got {lconv!r}")
    lrate = _rate(lid, mpath, "lidar")
    pending = not lid.get("people")
    if pending and not lid.get("scans"):
        raise InputError(mpath, "lidar", "needs 'people' (LiDAR front-end outputs) or 'scans' "
                                         "(raw sweeps, for the learned front-end)")
    scans = None
    if (load_scans or pending) and lid.get("scans"):
        spath = _inside(root, lid["scans"], mpath, "lidar.scans", allow_outside)
        s = _load_npz(spath, "lidar.scans")
        scans = _wrap(spath, LidarScans, *_arrays(s, "timestamps_s", "points_w", "offsets",
                                                  "labels"))
        _check_coords(spath, "points_w", scans.points_w)
    if pending:  # a raw recording: the learned front-end computes the people from the scans
        lp = LidarPeople.empty(scans.timestamps_s)
    else:
        ppath = _inside(root, lid["people"], mpath, "lidar.people", allow_outside)
        z = _load_npz(ppath, "lidar.people")
        lp = _wrap(ppath, LidarPeople, *_arrays(z, "timestamps_s", "track_ids", "keypoints_w",
                                                "keypoint_conf", "body_pose", "num_points"))
        _check_unit_interval(ppath, "keypoint_conf", lp.keypoint_conf)
        if lp.num_points.size and lp.num_points.min() < 0:
            raise InputError(ppath, "num_points", f"point counts must be >= 0, got "
                                                  f"{int(lp.num_points.min())}")
        _check_coords(ppath, "keypoints_w", lp.keypoints_w)
    lrate = _checked_rate(lrate, lp.timestamps_s, mpath, "lidar.rate_hz")
    cams = []
    cam_list = m.get("cameras") or []
    if not isinstance(cam_list, list):
        raise InputError(mpath, "cameras", "must be a list")
    seen = set()
    for i, ci in enumerate(cam_list):
        prefix = f"cameras[{i}]."
        cid = check_camera_id(str(_req(ci, "id", mpath, prefix)), mpath, prefix + "id")
        _warn_unknown(ci, _CAMERA_KEYS, mpath, prefix.rstrip("."))
        if cid in seen:
            raise InputError(mpath, prefix + "id", f"duplicate camera id {cid!r}")
        seen.add(cid)
        conv = _req(ci, "keypoint_convention", mpath, prefix)
        if not isinstance(conv, str) or conv not in CONVENTIONS:
            raise InputError(mpath, prefix + "keypoint_convention",
                             f"unknown convention {conv!r}; known: {sorted(CONVENTIONS)}")
        intr = _read_intrinsics(ci, mpath, prefix)
        opath = _inside(root, _req(ci, "observations", mpath, prefix), mpath,
                        prefix + "observations", allow_outside)
        if not _is_file(opath, prefix + "observations"):
            raise InputError(opath, prefix + "observations", "file not found")
        people = read_camera_observations(opath, conv)
        rate = _checked_rate(_rate(ci, mpath, prefix.rstrip(".")), people.timestamps_s, mpath,
                             prefix + "rate_hz")
        cams.append(CameraStream(cid, intr, people, rate))
    gt = None
    if m.get("ground_truth"):
        gpath = _inside(root, m["ground_truth"], mpath, "ground_truth", allow_outside)
        gt = _read_ground_truth(gpath, [c.camera_id for c in cams])
    rec = _read_recording(m["recording"], mpath) if m.get("recording") else None
    return Session(str(m.get("name", root.name)), lrate, lp, tuple(cams), scans, gt,
                   lidar_people_pending=pending, recording=rec)


def _read_ground_truth(path: Path, camera_ids: list[str]) -> GroundTruth:
    z = _load_npz(path, "ground_truth")
    theta, beta, trans = z["smpl_theta"], z["smpl_beta"], z["smpl_trans"]
    model = str(z["smpl_model"])
    (pids,) = _arrays(z, "person_ids")
    try:
        smpl = tuple(SmplParams(theta[p], beta[p], trans[p], model) for p in range(len(pids)))
    except (ShapeError, IndexError) as e:
        raise InputError(path, "smpl_theta/smpl_beta/smpl_trans", str(e)) from None
    wTc, times, tracks = {}, {}, {}
    cids = z["camera_ids"]
    if cids.ndim != 1 or cids.dtype.kind != "U":
        raise InputError(path, "camera_ids", f"expected a 1-D string array, got {cids.dtype} "
                                             f"{cids.shape}")
    for i, cid in enumerate(cids.tolist()):
        check_camera_id(cid, path, f"camera_ids[{i}]")
        wTc[cid] = z[f"cam_{cid}_wTc"]
        times[cid] = z[f"cam_{cid}_times_s"]
        tracks[cid] = z[f"cam_{cid}_track_person"]
    return _wrap(path, GroundTruth, pids, z["joints_w"], smpl, wTc, times,
                 z["lidar_track_person"], tracks, z.get("point_person_ids"))


@dataclass(frozen=True)
class SessionSummary:
    name: str
    lidar_frames: int
    lidar_rate_hz: float
    lidar_tracks: int
    time_span_s: tuple[float, float]
    cameras: tuple[tuple[str, int, int, float], ...]  # (id, frames, tracks, rate_hz)
    has_scans: bool
    has_ground_truth: bool
    gt_people: int

    def format(self) -> str:
        lines = [
            f"session   {self.name}",
            f"lidar     {self.lidar_frames} frames @ {self.lidar_rate_hz:g} Hz, "
            f"{self.lidar_tracks} person tracks, raw scans: {'yes' if self.has_scans else 'no'}",
            f"time span {self.time_span_s[0]:.3f} .. {self.time_span_s[1]:.3f} s "
            f"({self.time_span_s[1] - self.time_span_s[0]:.2f} s)",
        ]
        for cid, nf, nt, r in self.cameras:
            lines.append(f"camera    {cid}: {nf} frames @ {r:g} Hz, {nt} person tracks")
        lines.append("ground truth: " + (f"yes ({self.gt_people} people)"
                                         if self.has_ground_truth else "no"))
        return "\n".join(lines)


def summarize(session: Session) -> SessionSummary:
    t = session.lidar_people.timestamps_s
    span = (float(t[0]), float(t[-1])) if len(t) else (0.0, 0.0)
    cams = tuple((c.camera_id, len(c.people.timestamps_s), len(c.people.track_ids), c.rate_hz)
                 for c in session.cameras)
    gt = session.ground_truth
    return SessionSummary(session.name, len(t), session.lidar_rate_hz,
                          len(session.lidar_people.track_ids), span, cams,
                          session.scans is not None, gt is not None,
                          0 if gt is None else len(gt.person_ids))
