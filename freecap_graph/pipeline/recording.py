"""Importing a recording (docs/RECORDING.md) into a session: ``freecap import``.

recording.yaml -> LiDAR sweeps (levelled: world = level_T @ sensor) -> ``LidarScans``;
per camera: frame times from the video / images / bag, intrinsics, and 2D keypoints (a
``freecap detect2d`` file, OpenPose JSON or COCO results) linked into tracks -> a session
whose LiDAR people are pending (``Session.lidar_people_pending``: the learned front-end
computes them from the scans when the session runs).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from freecap_graph.core.skeleton import NUM_BODY_POSE_JOINTS
from freecap_graph.core.types import (
    CameraPeople,
    CameraSource,
    CameraStream,
    LidarPeople,
    LidarScans,
    RecordingInfo,
    Session,
)
from freecap_graph.io.errors import InputError
from freecap_graph.io.recording_manifest import CameraSpec, RecordingManifest

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]   # (stage, done, total)

LEVEL_SWEEPS = 20            # sweeps sampled for the ground plane
LEVEL_POINTS_PER_SWEEP = 5000


@dataclasses.dataclass(frozen=True)
class ImportReport:
    """What an import found, for the user.

    Attributes:
        lidar_sweeps: sweeps read; lidar_points: points in all of them.
        lidar_rate_hz: from the median step between sweep times.
        lidar_time_source: how the sweep times were read.
        level_tilt_deg: the ground's tilt that the levelling removed; level_height_m: the
            sensor's height above the ground.
        cameras: per camera, a one-line summary.
    """

    lidar_sweeps: int
    lidar_points: int
    lidar_rate_hz: float
    lidar_time_source: str
    level_tilt_deg: float
    level_height_m: float
    cameras: tuple[str, ...]


def _rate_hz(t: np.ndarray, where: Path, field: str) -> float:
    if len(t) < 2:
        raise InputError(where, field, f"needs at least 2 frames, got {len(t)}")
    return float(1.0 / np.median(np.diff(t)))


def read_scans(manifest: RecordingManifest, progress: Progress | None = None
               ) -> tuple[LidarScans, RecordingInfo, ImportReport]:
    """The manifest's LiDAR sweeps, levelled, as ``LidarScans`` (labels -1)."""
    from freecap_graph.frontend.lidar import load_lidar_frontend_params
    from freecap_graph.frontend.lidar.ground import levelling_transform
    from freecap_graph.io.lidar_sweeps import open_lidar_sweeps

    spec = manifest.lidar
    with open_lidar_sweeps(spec.source, spec.topic, spec.timestamps, manifest.base,
                           spec.rate_hz) as sweeps:
        F = len(sweeps)
        rate = _rate_hz(sweeps.timestamps_s, sweeps.source, "timestamps")
        clouds = []
        for i in range(F):
            clouds.append(np.asarray(sweeps.read(i), np.float32))
            if progress:
                progress("lidar", i + 1, F)
        times, time_source, source = sweeps.timestamps_s.copy(), sweeps.time_source, sweeps.source
    T = np.eye(4)
    tilt = height = 0.0
    if spec.level_ground:
        rng = np.random.default_rng(0)
        pick = np.unique(np.linspace(0, F - 1, min(F, LEVEL_SWEEPS)).round().astype(int))
        sample = []
        for i in pick:
            c = clouds[i]
            k = min(len(c), LEVEL_POINTS_PER_SWEEP)
            sample.append(c[rng.choice(len(c), k, replace=False)] if k < len(c) else c)
        try:
            T, plane = levelling_transform(np.concatenate(sample).astype(np.float64),
                                           load_lidar_frontend_params().ground)
        except ValueError as e:
            raise InputError(manifest.path, "lidar.level_ground",
                             f"{e}; set level_ground: false for a sensor already level") from None
        tilt = float(np.degrees(np.arccos(np.clip(plane.normal[2], -1.0, 1.0))))
        height = -float(plane.offset_m)   # the sensor (origin) above the plane n.x = d
    R, t = T[:3, :3], T[:3, 3]
    offsets = np.zeros(F + 1, np.int64)
    offsets[1:] = np.cumsum([len(c) for c in clouds])
    pts = np.empty((int(offsets[-1]), 3), np.float32)
    for i, c in enumerate(clouds):
        pts[offsets[i]:offsets[i + 1]] = (c.astype(np.float64) @ R.T + t).astype(np.float32)
    scans = LidarScans(times, pts, offsets, np.full(len(pts), -1, np.int32))
    info = RecordingInfo(str(manifest.path.resolve()), str(Path(source).resolve()), time_source, T)
    rep = ImportReport(F, len(pts), rate, time_source, tilt, height, ())
    return scans, info, rep


def detect_camera_people(spec: CameraSpec, manifest: RecordingManifest, frames,
                         progress: Progress | None = None) -> CameraPeople:
    """2D people of one camera found by the multi-person detector (``frontend.detect2d``)
    on every frame of ``frames`` (an ``io.video.CameraFrames``), stamped with its times.

    Raises:
        InputError: the detector is not installed (``make detect-setup``).
    """
    from freecap_graph.frontend.detect2d import (
        DetectorUnavailableError,
        Frame,
        MediaPipePoseLandmarker,
        detect_people,
    )

    try:
        est = MediaPipePoseLandmarker()
    except DetectorUnavailableError as e:
        raise InputError(manifest.path, f"cameras[{manifest.cameras.index(spec)}].keypoints",
                         f"camera {spec.camera_id!r} has no 2D keypoints and the detector is "
                         f"not available ({e}): run 'make detect-setup', or name keypoints "
                         "computed elsewhere (OpenPose JSON, COCO results, a detect2d .npz)"
                         ) from None
    t = frames.timestamps_s
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress:
            progress(f"detect {spec.camera_id}", done[0], len(t))

    it = (Frame(i, f"frame_{i}", float(t[i]), img) for i, img in frames.frames())
    try:
        res = detect_people(it, est, _rate_hz(t, frames.source, "timestamps"), progress=tick)
    finally:
        close = getattr(est, "close", None)
        if close:
            close()
    return res.detections.people


def _keypoint_people(spec: CameraSpec, manifest: RecordingManifest, frames,
                     progress: Progress | None = None) -> tuple[CameraPeople, str]:
    """2D keypoint tracks of one camera on the video's frame times: from ``spec.keypoints``,
    or found by the detector when the manifest names none."""
    from freecap_graph.frontend.tracks2d import link_detections, load_tracks2d_params
    from freecap_graph.io.keypoints2d import read_coco_results, read_openpose_folder

    frame_times = frames.timestamps_s
    if spec.keypoints is None:
        people = detect_camera_people(spec, manifest, frames, progress)
        return people, f"detected ({len(people.track_ids)} tracks)"
    path = Path(spec.keypoints)
    path = path if path.is_absolute() else manifest.base / path
    if path.suffix == ".npz":
        from freecap_graph.io.session import read_camera_observations

        people = read_camera_observations(path)
        if len(people.timestamps_s) == len(frame_times):
            # one row per video frame: stamp it with the container's times
            people = dataclasses.replace(people, timestamps_s=frame_times.copy())
        return people, f"{path.name} (detections)"
    seq = read_openpose_folder(path) if path.is_dir() else read_coco_results(path)
    if seq.num_frames and (seq.frame_ids.min() < 0 or seq.frame_ids.max() >= len(frame_times)):
        raise InputError(path, "frame numbers",
                         f"run {seq.frame_ids.min()}..{seq.frame_ids.max()}, but the video has "
                         f"{len(frame_times)} frames (numbers index the video's frames from 0)")
    res = link_detections(seq.detections, frame_times[seq.frame_ids], seq.convention,
                          load_tracks2d_params())
    kind = "OpenPose" if path.is_dir() else "COCO"
    return res.people, f"{path.name} ({kind}, {len(res.people.track_ids)} tracks)"


def _no_body_pose(people: CameraPeople) -> CameraPeople:
    M, F = len(people.track_ids), len(people.timestamps_s)
    if people.body_pose.shape == (M, F, NUM_BODY_POSE_JOINTS, 3):
        return people
    return dataclasses.replace(people, body_pose=np.full((M, F, NUM_BODY_POSE_JOINTS, 3), np.nan))


def read_cameras(manifest: RecordingManifest, progress: Progress | None = None
                 ) -> tuple[tuple[CameraStream, ...], tuple[CameraSource, ...], tuple[str, ...]]:
    """Each camera's stream (intrinsics, 2D tracks), its source record and a summary line."""
    from freecap_graph.io.intrinsics import load_intrinsics
    from freecap_graph.io.video import open_camera_frames

    streams, sources, lines = [], [], []
    for spec in manifest.cameras:
        frames = open_camera_frames(spec.source, spec.topic, spec.timestamps, manifest.base)
        t = frames.timestamps_s
        rate = _rate_hz(t, frames.source, "timestamps")
        intr = load_intrinsics(spec.intrinsics, frames.width_px, frames.height_px, manifest.base)
        people, kp_source = _keypoint_people(spec, manifest, frames, progress)
        streams.append(CameraStream(spec.camera_id, intr.intrinsics, _no_body_pose(people),
                                    rate))
        sources.append(CameraSource(spec.camera_id, str(Path(frames.source).resolve()),
                                    frames.time_source,
                                    intr.source, intr.approximate))
        lines.append(f"{spec.camera_id}: {len(t)} frames at {rate:.2f} Hz "
                     f"({frames.width_px}x{frames.height_px}, {frames.time_source}); "
                     f"intrinsics {intr.source}; keypoints {kp_source}")
    return tuple(streams), tuple(sources), tuple(lines)


def import_recording(manifest: RecordingManifest, progress: Progress | None = None
                     ) -> tuple[Session, ImportReport]:
    """The session of a recording (module docs) and what the import found."""
    scans, info, rep = read_scans(manifest, progress)
    cams, sources, lines = read_cameras(manifest, progress)
    return (recording_session(manifest, scans, info, rep, cams, sources),
            dataclasses.replace(rep, cameras=lines))


def recording_session(manifest: RecordingManifest, scans: LidarScans, info: RecordingInfo,
                      rep: ImportReport, cams: tuple[CameraStream, ...],
                      sources: tuple[CameraSource, ...]) -> Session:
    """The session of ``read_scans``' and ``read_cameras``' outputs: LiDAR people pending,
    the manifest's ground truth attached when it names one."""
    gt = None
    if manifest.ground_truth:
        gt = _ground_truth(manifest, scans, [c.camera_id for c in cams])
    return Session(manifest.name, rep.lidar_rate_hz, LidarPeople.empty(scans.timestamps_s),
                   cams, scans, gt, lidar_people_pending=True,
                   recording=dataclasses.replace(info, cameras=sources))


def _ground_truth(manifest: RecordingManifest, scans: LidarScans, camera_ids: list[str]):
    """The ground truth of the session named by ``manifest.ground_truth`` (the simulator's
    recordings), for evaluation; its per-point person ids are kept only when the sweeps hold
    the same points (the learned front-end scores its tracks with them)."""
    from freecap_graph.io.session import read_session

    path = Path(manifest.ground_truth)
    path = path if path.is_absolute() else manifest.base / path
    gt = read_session(path, load_scans=False).ground_truth
    if gt is None:
        raise InputError(path, "ground_truth", "that session has no ground truth")
    missing = [c for c in camera_ids if c not in gt.camera_wTc]
    if missing:
        log.warning("ground truth has no camera %s", ", ".join(missing))
    if gt.point_person_ids is not None and len(gt.point_person_ids) != len(scans.points_w):
        log.warning("ground truth's per-point ids (%d) do not match the sweeps' points (%d): "
                    "learned tracks cannot be scored by their points",
                    len(gt.point_person_ids), len(scans.points_w))
        gt = dataclasses.replace(gt, point_person_ids=None)
    return gt
