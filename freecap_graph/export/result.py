"""Reading a result folder written by ``freecap run`` into typed containers.

The layout is documented in ``freecap_graph.pipeline.outputs``. A folder is a complete run
only when its ``result.json`` manifest exists; the readers here refuse a folder without it.
Every error on bad input is an ``InputError`` naming the file and the field.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from freecap_graph.core.skeleton import SMPL24
from freecap_graph.core.types import Association, CameraTrajectory
from freecap_graph.io.errors import InputError
from freecap_graph.pipeline.outputs import RESULT_FORMAT, RESULT_MANIFEST, RESULT_VERSION

_PERSON_RE = re.compile(r"^people/track_(-?\d+)/joints\.npz$")
_CAMERA_RE = re.compile(r"^cameras/(.+)_all\.npz$")
NUM_SMPL_BETAS = 10


@dataclass(frozen=True)
class PersonResult:
    """One LiDAR track's estimate.

    Attributes:
        track_id: LiDAR track id.
        timestamps_s: (K,) LiDAR-clock times, seconds.
        joints_w: (K, 24, 3) SMPL-24 joints in the world (LiDAR) frame, metres; NaN where
            not estimated.
        valid: (K,) bool, True where every joint of the frame is finite.
        joints_path: the ``joints.npz`` it came from.
        amass_path: the track's ``amass.npz`` (SMPL fit), or None when the run has none.
    """

    track_id: int
    timestamps_s: np.ndarray
    joints_w: np.ndarray
    valid: np.ndarray
    joints_path: Path
    amass_path: Path | None


@dataclass(frozen=True)
class CameraResult:
    """One camera's estimated trajectory.

    Attributes:
        camera_id: camera name.
        trajectory: every camera frame; ``timestamps_s`` on the camera's own clock.
        time_offset_s: estimated offset, LiDAR time = camera time + ``time_offset_s``.
        tum_path: the camera's TUM file (valid frames, LiDAR clock), or None if absent.
    """

    camera_id: str
    trajectory: CameraTrajectory
    time_offset_s: float
    tum_path: Path | None

    @property
    def lidar_times_s(self) -> np.ndarray:
        """(F,) frame times on the LiDAR clock."""
        return self.trajectory.timestamps_s + self.time_offset_s


@dataclass(frozen=True)
class RunResult:
    """A result folder: its people, cameras and associations.

    Attributes:
        root: the folder.
        session_name: name of the session the run used.
        mode: ``offline`` or ``online``.
        people: per LiDAR track, in manifest order.
        cameras: per camera, in manifest order.
        associations: camera id -> LiDAR/camera track matches.
    """

    root: Path
    session_name: str
    mode: str
    people: tuple[PersonResult, ...]
    cameras: tuple[CameraResult, ...]
    associations: dict[str, tuple[Association, ...]]


@dataclass(frozen=True)
class AmassParams:
    """SMPL parameters of one person as stored in an AMASS-style ``amass.npz``.

    AMASS semantics in the z-up world (LiDAR) frame: ``joints_w = FK(poses, betas) + trans``
    where FK rotates about the rest pelvis ``J0(betas)`` and ``poses[:, 0]`` (the root
    rotation) maps the model's y-up canonical body into the world.

    Attributes:
        poses: (T, 24, 3) axis-angle, radians, local to the parent (joint 0 = root).
        betas: (10,) shape coefficients (zeros when the file has none).
        trans: (T, 3) root translation, metres.
        fps: frames per second (``mocap_framerate``).
        gender: the file's ``gender`` string ("neutral" when absent).
        model: the body model name stored in the file, or None when absent.
        path: the file.
    """

    poses: np.ndarray
    betas: np.ndarray
    trans: np.ndarray
    fps: float
    gender: str
    model: str | None
    path: Path

    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])


def _load_npz(path: Path, field: str) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise InputError(path, field, "file not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        raise InputError(path, field, f"not a readable .npz without pickles ({e})") from None


def _key(data: dict, path: Path, key: str) -> np.ndarray:
    if key not in data:
        raise InputError(path, key, f"missing array (file has: {sorted(data)})")
    return data[key]


def _float_array(data: dict, path: Path, key: str, shape: tuple, allow_nan: bool = False
                 ) -> np.ndarray:
    a = np.asarray(_key(data, path, key))
    if a.dtype.kind not in "fiu":
        raise InputError(path, key, f"expected numbers, got dtype {a.dtype}")
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise InputError(path, key, f"expected shape {want}, got {a.shape}")
    a = a.astype(np.float64)
    if not allow_nan and not np.all(np.isfinite(a)):
        raise InputError(path, key, "contains NaN or inf")
    return a


def read_manifest(result_dir: str | Path) -> dict:
    """The validated ``result.json`` of a result folder."""
    root = Path(result_dir)
    if not root.is_dir():
        raise InputError(root, "result", "not a directory")
    mpath = root / RESULT_MANIFEST
    if not mpath.is_file():
        raise InputError(mpath, RESULT_MANIFEST, "file not found (not a finished freecap run: "
                                                 "result.json is written last)")
    try:
        m = json.loads(mpath.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(mpath, "json", f"not valid JSON ({e})") from None
    if not isinstance(m, dict) or m.get("format") != RESULT_FORMAT:
        got = m.get("format") if isinstance(m, dict) else type(m).__name__
        raise InputError(mpath, "format", f"expected {RESULT_FORMAT!r}, got {got!r}")
    ver = m.get("version")
    if not isinstance(ver, int) or ver < 1:
        raise InputError(mpath, "version", f"must be a positive integer, got {ver!r}")
    if ver > RESULT_VERSION:
        raise InputError(mpath, "version", f"version {ver} is newer than this freecap-graph "
                                           f"reads ({RESULT_VERSION}); upgrade freecap-graph")
    files = m.get("files")
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise InputError(mpath, "files", "must be a list of relative paths")
    return m


def read_person(joints_path: Path, track_id: int, amass_path: Path | None) -> PersonResult:
    data = _load_npz(joints_path, "joints")
    t = _float_array(data, joints_path, "timestamps_s", (None,))
    K = len(t)
    joints = _float_array(data, joints_path, "joints_w", (K, SMPL24.num_joints, 3),
                          allow_nan=True)
    valid = np.asarray(data.get("valid", np.isfinite(joints).all((-1, -2))))
    if valid.shape != (K,):
        raise InputError(joints_path, "valid", f"expected shape ({K},), got {valid.shape}")
    valid = valid.astype(bool) & np.isfinite(joints).all((-1, -2))
    return PersonResult(int(track_id), t, joints, valid, joints_path, amass_path)


def read_camera(all_path: Path, camera_id: str, tum_path: Path | None) -> CameraResult:
    data = _load_npz(all_path, "camera")
    t = _float_array(data, all_path, "timestamps_s", (None,))
    F = len(t)
    wTc = _float_array(data, all_path, "wTc", (F, 4, 4), allow_nan=True)
    valid = np.asarray(_key(data, all_path, "valid"))
    if valid.shape != (F,):
        raise InputError(all_path, "valid", f"expected shape ({F},), got {valid.shape}")
    valid = valid.astype(bool) & np.isfinite(wTc).all((-1, -2))
    off = np.asarray(data.get("time_offset_s", 0.0), dtype=np.float64)
    if off.size != 1 or not np.isfinite(off).all():
        raise InputError(all_path, "time_offset_s", f"expected one finite number, got {off!r}")
    return CameraResult(camera_id, CameraTrajectory(t, wTc, valid), float(off.reshape(-1)[0]),
                        tum_path)


def read_associations(path: Path) -> dict[str, tuple[Association, ...]]:
    if not path.is_file():
        return {}
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(path, "json", f"not valid JSON ({e})") from None
    if not isinstance(raw, dict):
        raise InputError(path, "associations", "top level must be a mapping camera -> list")
    out = {}
    for cid, lst in raw.items():
        try:
            out[str(cid)] = tuple(Association(int(a["lidar_track"]), int(a["camera_track"]),
                                              float(a["cost"]), float(a["confidence"]))
                                  for a in lst)
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(path, str(cid), f"malformed association ({e})") from None
    return out


def verify_checksums(root: Path, manifest: dict) -> None:
    """Check every listed file against the ``sha256`` that ``result.json`` records for it
    (a result written before checksums were recorded has none, and passes).

    Raises:
        InputError: a listed file is missing, or its bytes are not the ones the manifest
            was written with (the folder mixes two runs, or a file was changed since).
    """
    sums = manifest.get("sha256")
    if sums is None:
        return
    mpath = root / RESULT_MANIFEST
    if not isinstance(sums, dict) or not all(isinstance(v, str) for v in sums.values()):
        raise InputError(mpath, "sha256", "must map each listed file to a hex digest")
    for rel in manifest["files"]:
        want = sums.get(rel)
        if want is None:
            raise InputError(mpath, "sha256", f"no checksum for listed file {rel!r}")
        path = root / rel
        h = hashlib.sha256()
        try:
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
        except FileNotFoundError:
            raise InputError(path, "file", "listed in result.json but missing") from None
        except OSError as e:
            raise InputError(path, "file", f"cannot read ({e.strerror})") from None
        if h.hexdigest() != want:
            raise InputError(path, "sha256", "differs from the checksum in result.json: the "
                                             "folder mixes files of two runs, or the file was "
                                             "changed since; rerun freecap run")


def read_result(result_dir: str | Path) -> RunResult:
    """Read and validate a finished result folder; every listed file must match its
    checksum in ``result.json`` (``verify_checksums``).

    Raises:
        InputError: no ``result.json`` (incomplete run), a malformed manifest, or a listed
            file that is missing, malformed or not the one the manifest was written with.
    """
    root = Path(result_dir)
    m = read_manifest(root)
    verify_checksums(root, m)
    files = list(m["files"])
    listed = set(files)
    people, cameras = [], []
    for rel in files:
        pm = _PERSON_RE.match(rel)
        if pm:
            amass_rel = f"people/track_{pm.group(1)}/amass.npz"
            amass = root / amass_rel if amass_rel in listed else None
            people.append(read_person(root / rel, int(pm.group(1)), amass))
            continue
        cm = _CAMERA_RE.match(rel)
        if cm:
            cid = cm.group(1)
            tum_rel = f"cameras/{cid}.tum"
            cameras.append(read_camera(root / rel, cid,
                                       root / tum_rel if tum_rel in listed else None))
    assoc = read_associations(root / "associations.json") if "associations.json" in listed \
        else {}
    return RunResult(root, str(m.get("session", "")), str(m.get("mode", "")), tuple(people),
                     tuple(cameras), assoc)


def read_amass(path: str | Path) -> AmassParams:
    """Read and validate an AMASS-style SMPL ``.npz`` (72-column SMPL ``poses``).

    Keys: ``poses`` (T, 72), ``trans`` (T, 3), ``mocap_framerate`` (or ``mocap_frame_rate``),
    optional ``betas`` (>= 10, the first 10 are used), ``gender`` and ``model`` strings.

    Raises:
        InputError: naming the file and the key.
    """
    p = Path(path)
    data = _load_npz(p, "amass")
    poses = _float_array(data, p, "poses", (None, 3 * SMPL24.num_joints))
    T = poses.shape[0]
    if T < 1:
        raise InputError(p, "poses", "no frames")
    trans = _float_array(data, p, "trans", (T, 3))
    rate_key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in data), None)
    if rate_key is None:
        raise InputError(p, "mocap_framerate", f"missing (file has: {sorted(data)})")
    rate = np.asarray(data[rate_key])
    if rate.dtype.kind not in "fiu" or rate.size != 1:
        raise InputError(p, rate_key, f"expected one number, got {rate!r}")
    fps = float(rate.reshape(-1)[0])
    if not (math.isfinite(fps) and fps > 0):
        raise InputError(p, rate_key, f"must be positive, got {fps}")
    if "betas" in data:
        betas = _float_array(data, p, "betas", (None,))
        if betas.size < NUM_SMPL_BETAS:
            raise InputError(p, "betas", f"expected at least {NUM_SMPL_BETAS} values, got "
                                         f"{betas.size}")
        betas = betas[:NUM_SMPL_BETAS]
    else:
        betas = np.zeros(NUM_SMPL_BETAS)

    def text(key: str) -> str | None:
        if key not in data:
            return None
        v = np.asarray(data[key])
        if v.dtype.kind not in "US" or v.size != 1:
            raise InputError(p, key, f"expected a string, got {v.dtype} {v.shape}")
        s = v.reshape(-1)[0]
        return s.decode() if isinstance(s, bytes) else str(s)

    return AmassParams(poses.reshape(T, SMPL24.num_joints, 3), betas, trans, fps,
                       text("gender") or "neutral", text("model"), p)
