"""Typed data model shared by every pipeline stage.

Conventions (see also ``freecap_graph/core/skeleton.py``):
- World frame = LiDAR frame, metres, right-handed, z up.
- ``wTc`` is the pose of a camera in the world (camera-to-world, OpenCV camera axes:
  x right, y down, z forward). ``cTw`` is its inverse.
- Times are seconds (``*_s``) on the LiDAR clock unless stated otherwise.
- Index letters: c camera, t time, p person/track, j joint, k keypoint.
- Missing data are NaN in float arrays and 0 in confidence arrays (aniposelib style):
  dense ``(tracks, frames, joints, D)`` arrays rather than ragged lists.

All containers are frozen dataclasses; arrays are validated for shape in ``__post_init__``
so that a wrong shape fails where it is created, not three stages later.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from freecap_graph.core.skeleton import NUM_BODY_POSE_JOINTS, SMPL24, get_convention


class ShapeError(ValueError):
    """An array has the wrong shape or dtype for the field it fills."""


def _check(name: str, arr: np.ndarray, shape: tuple, dtype_kind: str | None = "f") -> None:
    """Check ``arr`` against ``shape`` where ``None`` entries are free."""
    if not isinstance(arr, np.ndarray):
        raise ShapeError(f"{name}: expected numpy array, got {type(arr).__name__}")
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ShapeError(f"{name}: expected shape {want}, got {arr.shape}")
    if dtype_kind and arr.dtype.kind not in dtype_kind:
        raise ShapeError(f"{name}: expected dtype kind {dtype_kind!r}, got {arr.dtype}")


def _check_monotonic(name: str, t: np.ndarray) -> None:
    if t.size and not np.all(np.isfinite(t)):
        raise ShapeError(f"{name}: timestamps must be finite")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        i = int(np.argmin(np.diff(t)))
        raise ShapeError(f"{name}: timestamps must be strictly increasing (index {i + 1}: "
                         f"{t[i + 1]} after {t[i]})")


#: a focal length (fx, fy) outside these multiples of the image width is no real camera
#: (0.1 x: a 157 degree horizontal field of view; 10 x: 5.7 degrees)
MIN_FOCAL_PER_WIDTH = 0.1
MAX_FOCAL_PER_WIDTH = 10.0


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics with OpenCV distortion.

    Attributes:
        K: (3, 3) float64 calibration matrix, pixels; invertible, focal lengths within
            ``MIN_FOCAL_PER_WIDTH``-``MAX_FOCAL_PER_WIDTH`` x ``width_px``.
        dist: (5,) float64 OpenCV coefficients (k1, k2, p1, p2, k3), finite; zeros for none.
        width_px, height_px: image size in pixels.
    """

    K: np.ndarray
    dist: np.ndarray
    width_px: int
    height_px: int

    def __post_init__(self) -> None:
        _check("K", self.K, (3, 3))
        _check("dist", self.dist, (5,))
        if not np.all(np.isfinite(self.K)):
            raise ShapeError("K: contains NaN or inf")
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ShapeError(f"K: focal lengths must be positive, got fx={self.K[0, 0]}, "
                             f"fy={self.K[1, 1]}")
        if self.width_px <= 0 or self.height_px <= 0:
            raise ShapeError("image size must be positive")
        if not np.all(np.isfinite(self.dist)):
            raise ShapeError("dist: contains NaN or inf")
        lo, hi = MIN_FOCAL_PER_WIDTH * self.width_px, MAX_FOCAL_PER_WIDTH * self.width_px
        for name, f in (("fx", self.K[0, 0]), ("fy", self.K[1, 1])):
            if not lo <= f <= hi:
                raise ShapeError(f"K: focal length {name}={f:g} px is outside "
                                 f"{MIN_FOCAL_PER_WIDTH:g}-{MAX_FOCAL_PER_WIDTH:g} x the image "
                                 f"width ({self.width_px} px)")
        if not np.linalg.cond(self.K) < 1e12:
            raise ShapeError(f"K: not invertible (last row {self.K[2].tolist()})")

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @staticmethod
    def from_fov(width_px: int, height_px: int, hfov_deg: float) -> CameraIntrinsics:
        f = 0.5 * width_px / np.tan(np.deg2rad(hfov_deg) / 2)
        K = np.array([[f, 0, width_px / 2], [0, f, height_px / 2], [0, 0, 1]], dtype=np.float64)
        return CameraIntrinsics(K, np.zeros(5), int(width_px), int(height_px))


@dataclass(frozen=True)
class LidarScans:
    """Raw LiDAR sweeps of a session, concatenated (ragged frames).

    Attributes:
        timestamps_s: (F,) sweep times.
        points_w: (N, 3) float32 points in the world (= LiDAR) frame, metres.
        offsets: (F + 1,) int64; frame f holds ``points_w[offsets[f]:offsets[f+1]]``.
        labels: (N,) int32 per-point segment label: a LiDAR track id, or -1 for background.
            Ground truth labels (person ids) live in ``GroundTruth.point_person_ids``.
    """

    timestamps_s: np.ndarray
    points_w: np.ndarray
    offsets: np.ndarray
    labels: np.ndarray

    def __post_init__(self) -> None:
        _check("timestamps_s", self.timestamps_s, (None,))
        _check_monotonic("timestamps_s", self.timestamps_s)
        _check("points_w", self.points_w, (None, 3))
        if self.points_w.dtype != np.float32:
            raise ShapeError(f"points_w: expected float32, got {self.points_w.dtype}")
        _check("offsets", self.offsets, (len(self.timestamps_s) + 1,), "iu")
        _check("labels", self.labels, (len(self.points_w),), "iu")
        if self.offsets[0] != 0 or self.offsets[-1] != len(self.points_w) or np.any(
                np.diff(self.offsets) < 0):
            raise ShapeError("offsets: must start at 0, end at len(points_w), be non-decreasing")

    @property
    def num_frames(self) -> int:
        return len(self.timestamps_s)

    def frame(self, f: int) -> LidarFrame:
        s, e = int(self.offsets[f]), int(self.offsets[f + 1])
        return LidarFrame(float(self.timestamps_s[f]), self.points_w[s:e], self.labels[s:e])


@dataclass(frozen=True)
class LidarFrame:
    """One LiDAR sweep.

    Attributes:
        timestamp_s: sweep time.
        points_w: (N, 3) float32 world-frame points, metres.
        labels: (N,) int32 segment label (track id or -1).
    """

    timestamp_s: float
    points_w: np.ndarray
    labels: np.ndarray

    def person_points(self, track_id: int) -> np.ndarray:
        """(M, 3) float32 points segmented to ``track_id``."""
        return self.points_w[self.labels == track_id]


@dataclass(frozen=True)
class LidarPeople:
    """Per-person LiDAR front-end outputs, dense over (track, frame).

    Attributes:
        timestamps_s: (F,) LiDAR frame times.
        track_ids: (P,) int64 LiDAR track ids (unique).
        keypoints_w: (P, F, 24, 3) SMPL-24 joints in the world frame, metres; NaN if absent.
        keypoint_conf: (P, F, 24) confidence in [0, 1]; 0 if absent.
        body_pose: (P, F, 23, 3) local axis-angle rotations of SMPL joints 1..23 (radians),
            frame-independent; NaN if absent.
        num_points: (P, F) int64 number of segmented points of the person.
    """

    timestamps_s: np.ndarray
    track_ids: np.ndarray
    keypoints_w: np.ndarray
    keypoint_conf: np.ndarray
    body_pose: np.ndarray
    num_points: np.ndarray

    def __post_init__(self) -> None:
        _check("timestamps_s", self.timestamps_s, (None,))
        _check_monotonic("timestamps_s", self.timestamps_s)
        P, F = len(self.track_ids), len(self.timestamps_s)
        _check("track_ids", self.track_ids, (P,), "iu")
        if len(np.unique(self.track_ids)) != P:
            raise ShapeError("track_ids: must be unique")
        _check("keypoints_w", self.keypoints_w, (P, F, SMPL24.num_joints, 3))
        _check("keypoint_conf", self.keypoint_conf, (P, F, SMPL24.num_joints))
        _check("body_pose", self.body_pose, (P, F, NUM_BODY_POSE_JOINTS, 3))
        _check("num_points", self.num_points, (P, F), "iu")

    @property
    def present(self) -> np.ndarray:
        """(P, F) bool: the track has an observation in that frame."""
        return np.isfinite(self.keypoints_w[..., 0, 0])

    @staticmethod
    def empty(timestamps_s: np.ndarray) -> LidarPeople:
        """No tracks on the frames ``timestamps_s`` (F,)."""
        F = len(timestamps_s)
        J = SMPL24.num_joints
        return LidarPeople(np.asarray(timestamps_s, np.float64), np.zeros(0, np.int64),
                           np.zeros((0, F, J, 3)), np.zeros((0, F, J)),
                           np.zeros((0, F, NUM_BODY_POSE_JOINTS, 3)), np.zeros((0, F), np.int64))


@dataclass(frozen=True)
class CameraPeople:
    """Per-person 2D front-end outputs of one camera, dense over (track, frame).

    Attributes:
        timestamps_s: (F,) frame times on the camera's own clock.
        track_ids: (M,) int64 camera track ids (unique within the camera).
        keypoints_px: (M, F, K, 3) (x, y, confidence) in pixels in ``convention``; x, y NaN
            and confidence 0 where missed.
        convention: keypoint convention name (``coco17``, ``blazepose33``, ...).
        body_pose: (M, F, 23, 3) local axis-angle body pose from the video front-end; NaN if
            absent.
    """

    timestamps_s: np.ndarray
    track_ids: np.ndarray
    keypoints_px: np.ndarray
    convention: str
    body_pose: np.ndarray

    def __post_init__(self) -> None:
        sk = get_convention(self.convention)
        _check("timestamps_s", self.timestamps_s, (None,))
        _check_monotonic("timestamps_s", self.timestamps_s)
        M, F = len(self.track_ids), len(self.timestamps_s)
        _check("track_ids", self.track_ids, (M,), "iu")
        if len(np.unique(self.track_ids)) != M:
            raise ShapeError("track_ids: must be unique")
        _check("keypoints_px", self.keypoints_px, (M, F, sk.num_joints, 3))
        _check("body_pose", self.body_pose, (M, F, NUM_BODY_POSE_JOINTS, 3))

    @property
    def present(self) -> np.ndarray:
        """(M, F) bool: the track has at least one keypoint with confidence > 0."""
        return np.any(self.keypoints_px[..., 2] > 0, axis=-1)


@dataclass(frozen=True)
class CameraStream:
    """One moving, uncalibrated (extrinsics unknown) camera.

    Attributes:
        camera_id: name, e.g. ``"cam0"``.
        intrinsics: known intrinsics.
        people: 2D observations.
        rate_hz: nominal frame rate.
    """

    camera_id: str
    intrinsics: CameraIntrinsics
    people: CameraPeople
    rate_hz: float


@dataclass(frozen=True)
class CameraTrajectory:
    """Time-varying camera pose.

    Attributes:
        timestamps_s: (F,) times.
        wTc: (F, 4, 4) camera-to-world poses (OpenCV camera axes).
        valid: (F,) bool; False where the pose is unobservable / unknown.
    """

    timestamps_s: np.ndarray
    wTc: np.ndarray
    valid: np.ndarray

    def __post_init__(self) -> None:
        _check("timestamps_s", self.timestamps_s, (None,))
        F = len(self.timestamps_s)
        _check("wTc", self.wTc, (F, 4, 4))
        _check("valid", self.valid, (F,), "b")


@dataclass(frozen=True)
class SmplParams:
    """SMPL parameters of one person over a sequence.

    Attributes:
        theta: (F, 24, 3) axis-angle, radians (joint 0 = global orientation in the world).
        beta: (10,) shape coefficients.
        trans: (F, 3) root translation in the world frame, metres.
        model_name: body model these parameters belong to (``anny24``, ``smpl_neutral``...).
    """

    theta: np.ndarray
    beta: np.ndarray
    trans: np.ndarray
    model_name: str = "anny24"

    def __post_init__(self) -> None:
        _check("theta", self.theta, (None, 24, 3))
        _check("beta", self.beta, (None,))
        _check("trans", self.trans, (len(self.theta), 3))


@dataclass(frozen=True)
class JointEstimates:
    """Refined joints of every person at LiDAR times.

    Attributes:
        timestamps_s: (F,) times.
        track_ids: (P,) LiDAR track ids.
        joints_w: (P, F, 24, 3) world-frame joints, metres; NaN where not estimated.
        covariances: optional (P, F, 24, 3, 3) marginal covariances, m^2.
    """

    timestamps_s: np.ndarray
    track_ids: np.ndarray
    joints_w: np.ndarray
    covariances: np.ndarray | None = None

    def __post_init__(self) -> None:
        P, F = len(self.track_ids), len(self.timestamps_s)
        _check("joints_w", self.joints_w, (P, F, 24, 3))
        if self.covariances is not None:
            _check("covariances", self.covariances, (P, F, 24, 3, 3))


@dataclass(frozen=True)
class Association:
    """One LiDAR track matched to one camera track.

    Attributes:
        lidar_track: LiDAR track id.
        camera_track: camera track id.
        cost: matching cost (lower is better; units of the matcher, see PCM docs).
        confidence: in [0, 1].
    """

    lidar_track: int
    camera_track: int
    cost: float
    confidence: float


@dataclass(frozen=True)
class GroundTruth:
    """Simulator ground truth (optional in a session).

    Attributes:
        person_ids: (P,) ground-truth person ids.
        joints_w: (P, F, 24, 3) true SMPL joints at LiDAR times, metres.
        smpl: per-person true SMPL parameters at LiDAR times.
        camera_wTc: camera id -> (Fc, 4, 4) true poses at that camera's frame times.
        camera_times_s: camera id -> (Fc,) true frame times on the LiDAR clock.
        lidar_track_person: (P_l,) person id of each LiDAR track (index-aligned with
            ``LidarPeople.track_ids``; -1 for a false track).
        camera_track_person: camera id -> (M,) person id of each camera track (-1 false).
        point_person_ids: optional (N,) int32 true person id per raw LiDAR point (-1 none).
    """

    person_ids: np.ndarray
    joints_w: np.ndarray
    smpl: tuple[SmplParams, ...]
    camera_wTc: dict[str, np.ndarray] = field(default_factory=dict)
    camera_times_s: dict[str, np.ndarray] = field(default_factory=dict)
    lidar_track_person: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    camera_track_person: dict[str, np.ndarray] = field(default_factory=dict)
    point_person_ids: np.ndarray | None = None

    def __post_init__(self) -> None:
        P = len(self.person_ids)
        _check("joints_w", self.joints_w, (P, None, 24, 3))
        if len(self.smpl) != P:
            raise ShapeError(f"smpl: expected {P} entries, got {len(self.smpl)}")


@dataclass(frozen=True)
class CameraSource:
    """Where an imported camera's frames came from.

    Attributes:
        camera_id: the camera.
        source: the video, image folder or bag it was read from.
        time_source: how its frame times were read (``"container PTS"``, ``"csv"``...).
        intrinsics_source: where its intrinsics came from.
        intrinsics_approximate: True when they were guessed (a field of view), not
            calibrated: the poses and joints are then less certain than their sigmas say.
    """

    camera_id: str
    source: str
    time_source: str
    intrinsics_source: str
    intrinsics_approximate: bool


@dataclass(frozen=True)
class RecordingInfo:
    """How a session was imported from a recording (``freecap import``).

    Attributes:
        manifest: the recording's manifest path.
        lidar_source: the sweeps' folder or bag; lidar_time_source: how their times were
            read (``"filename (ms)"``, ``"bag header"``...).
        level_T: (4, 4) the levelling applied to every sweep: world = level_T @ sensor.
        cameras: per camera, its source.
    """

    manifest: str
    lidar_source: str
    lidar_time_source: str
    level_T: np.ndarray
    cameras: tuple[CameraSource, ...] = ()

    def __post_init__(self) -> None:
        _check("level_T", self.level_T, (4, 4))

    def camera(self, camera_id: str) -> CameraSource | None:
        return next((c for c in self.cameras if c.camera_id == camera_id), None)


@dataclass(frozen=True)
class Session:
    """A capture session: one LiDAR, any number of moving cameras.

    Attributes:
        name: session name.
        lidar_rate_hz: nominal LiDAR rate.
        lidar_people: per-person LiDAR front-end outputs (no tracks while
            ``lidar_people_pending``).
        cameras: camera streams.
        scans: optional raw sweeps.
        ground_truth: optional simulator ground truth.
        lidar_people_pending: True for a raw recording whose LiDAR people are not computed
            yet: the learned front-end computes them from ``scans``.
        recording: how the session was imported, if it was.
    """

    name: str
    lidar_rate_hz: float
    lidar_people: LidarPeople
    cameras: tuple[CameraStream, ...]
    scans: LidarScans | None = None
    ground_truth: GroundTruth | None = None
    lidar_people_pending: bool = False
    recording: RecordingInfo | None = None

    def __post_init__(self) -> None:
        if self.lidar_people_pending and self.scans is None:
            raise ShapeError("lidar_people_pending: a session without LiDAR people needs scans")

    @property
    def duration_s(self) -> float:
        t = self.lidar_people.timestamps_s
        return float(t[-1] - t[0]) if len(t) > 1 else 0.0

    def camera(self, camera_id: str) -> CameraStream:
        for c in self.cameras:
            if c.camera_id == camera_id:
                return c
        raise KeyError(camera_id)
