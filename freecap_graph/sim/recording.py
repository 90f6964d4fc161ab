"""A simulated session written as a recording (docs/RECORDING.md), with its ground truth.

``write_recording(result, params, seed, out)`` writes::

    OUT/recording.yaml            the manifest ``freecap import`` reads
    OUT/lidar/<ns>.pcd            one binary PCD per sweep, named by its stamp in ns
    OUT/lidar_bag/                the same sweeps as a ROS2 bag (mcap), topic /lidar/points
    OUT/videos/<camera>.mp4       one video per camera, frame PTS = the camera's own stamps
    OUT/calib/<camera>.yaml       OpenCV calibration (K, dist) for the video's size
    OUT/ground_truth/             the simulator's session on the files' clocks, and
    OUT/ground_truth/clocks.yaml  the true clock model of every camera

Clocks: every file keeps its sensor's own clock. A stamp is the simulator's time plus
``time_origin_s`` (a whole number of seconds, at least 1, so that no camera stamp is
negative), on both clocks; the cameras' offsets and drifts are in the stamps themselves, and
written nowhere else but ``ground_truth/clocks.yaml``. The ground-truth session is the
simulator's, with every time moved by the same ``time_origin_s``, so an imported recording
compares with it directly.

The sweeps are the session's raw scans as they are (the simulator's world frame: level,
ground at z = 0), so the manifest says ``level_ground: false``.

Videos are rendered by ``sim.raster`` (decimated, skinned body meshes in per-person outfits,
a court on grass, sky, skyline, soft shadows); the cameras are rendered in forked children,
one camera per core.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from freecap_graph.core.forked import fork_map, usable_cores
from freecap_graph.core.types import CameraIntrinsics, Session
from freecap_graph.io.atomic import atomic_write_text
from freecap_graph.io.errors import InputError
from freecap_graph.sim import raster
from freecap_graph.sim.cameras import SimCamera
from freecap_graph.sim.params import SceneParams
from freecap_graph.sim.scene import Scene, rng_stream

logger = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]   # (stage, done, total)

MANIFEST_NAME = "recording.yaml"
LIDAR_DIR, LIDAR_BAG_DIR = "lidar", "lidar_bag"
LIDAR_TOPIC = "/lidar/points"
GROUND_TRUTH_DIR = "ground_truth"
CLOCKS_NAME = "clocks.yaml"
_CHUNK_FRAMES = 16          # camera frames posed at once
_CLUTTER_BGR = np.array([[70, 95, 75], [120, 120, 120], [150, 90, 50], [60, 60, 70]], float)


@dataclass(frozen=True)
class RecordingReport:
    """What ``write_recording`` wrote.

    Attributes:
        folder: the recording folder.
        time_origin_s: file stamps = simulator times + this.
        lidar_sweeps: sweeps written (in ``lidar/`` and in the bag).
        video_size_px: (width, height) of the videos.
        camera_frames: camera id -> frames in its video.
        render_s_per_frame: camera id -> seconds spent rendering one frame (mean).
        stage_times_s: stage -> wall seconds (``lidar``, ``videos``, ``ground_truth``).
    """

    folder: Path
    time_origin_s: float
    lidar_sweeps: int
    video_size_px: tuple[int, int]
    camera_frames: dict[str, int]
    render_s_per_frame: dict[str, float]
    stage_times_s: dict[str, float]


def time_origin_s(session: Session) -> float:
    """The whole seconds (at least 1) added to every stamp so that none is negative."""
    lowest = min([0.0] + [float(c.people.timestamps_s.min()) for c in session.cameras
                          if len(c.people.timestamps_s)])
    return float(max(1, math.ceil(-lowest)))


def video_intrinsics(intr: CameraIntrinsics, width_px: int) -> CameraIntrinsics:
    """The intrinsics of the camera's image resized to ``width_px`` (the height keeps the
    aspect ratio, both even), pixel centres kept: c' = (c + 0.5) s - 0.5."""
    w = int(width_px) - int(width_px) % 2
    h = max(2, 2 * round(intr.height_px * w / intr.width_px / 2))
    s = np.array([w / intr.width_px, h / intr.height_px])
    K = intr.K.copy()
    K[0, 0], K[1, 1], K[0, 1] = K[0, 0] * s[0], K[1, 1] * s[1], K[0, 1] * s[0]
    K[:2, 2] = (K[:2, 2] + 0.5) * s - 0.5
    return CameraIntrinsics(K, intr.dist.copy(), w, h)


def shift_session(session: Session, dt_s: float) -> Session:
    """``session`` with every time (LiDAR, scans, camera stamps, true camera times) + dt_s."""
    lp = dataclasses.replace(session.lidar_people,
                             timestamps_s=session.lidar_people.timestamps_s + dt_s)
    cams = tuple(dataclasses.replace(c, people=dataclasses.replace(
        c.people, timestamps_s=c.people.timestamps_s + dt_s)) for c in session.cameras)
    scans = session.scans
    if scans is not None:
        scans = dataclasses.replace(scans, timestamps_s=scans.timestamps_s + dt_s)
    gt = session.ground_truth
    if gt is not None:
        gt = dataclasses.replace(gt, camera_times_s={k: v + dt_s
                                                     for k, v in gt.camera_times_s.items()})
    return dataclasses.replace(session, lidar_people=lp, cameras=cams, scans=scans,
                               ground_truth=gt)


def write_intrinsics_yaml(path: Path, intr: CameraIntrinsics) -> None:
    """An OpenCV ``FileStorage`` calibration: image size, ``camera_matrix``,
    ``distortion_coefficients`` (read back by ``io.intrinsics.load_intrinsics``)."""
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    try:
        fs.write("image_width", int(intr.width_px))
        fs.write("image_height", int(intr.height_px))
        fs.write("camera_matrix", np.asarray(intr.K, np.float64))
        fs.write("distortion_coefficients", np.asarray(intr.dist, np.float64).reshape(1, -1))
    finally:
        fs.release()


def sweep_file_name(stamp_s: float) -> str:
    """``<stamp in ns, 19 digits>.pcd``."""
    from freecap_graph.io.rosbag import s_to_ns

    return f"{s_to_ns(stamp_s):019d}.pcd"


# --- rendering --------------------------------------------------------------------------

@dataclass(frozen=True)
class RecordingLook:
    """What every frame of a recording shares.

    Attributes:
        model: the body model; mesh: its decimated render mesh.
        person_albedo: per person, (Fr, 3) face colours (its outfit).
        clutter: the clutter objects as surfaces.
        backdrop: ground, sky and skyline.
    """

    model: object
    mesh: raster.BodyRenderMesh
    person_albedo: tuple[np.ndarray, ...]
    clutter: tuple[raster.Surface, ...]
    backdrop: raster.Backdrop


def make_look(params: SceneParams, scene: Scene, model, seed: int) -> RecordingLook:
    """Meshes, outfits (``rng_stream(seed, "recording", ...)``) and backdrop of a scene."""
    mesh = raster.decimate_body_mesh(model, params.recording.mesh_cell_m)
    albedo = tuple(raster.random_outfit(rng_stream(seed, "recording", "outfit",
                                                   p.person_id)).face_albedo(mesh)
                   for p in scene.people)
    clutter = []
    for k, o in enumerate(scene.clutter):
        v, f = o.mesh()
        colour = _CLUTTER_BGR[rng_stream(seed, "recording", "clutter", k)
                              .integers(len(_CLUTTER_BGR))]
        clutter.append(raster.Surface(v, f, np.tile(colour, (len(f), 1))))
    bd = raster.make_backdrop(params.people.area_center_m, params.people.area_size_m,
                              rng_stream(seed, "recording", "backdrop"))
    return RecordingLook(model, mesh, albedo, tuple(clutter), bd)


def render_frames(look: RecordingLook, scene: Scene, cam: SimCamera,
                  intr: CameraIntrinsics, frames: range | None = None,
                  timing: list | None = None):
    """Yield (H, W, 3) uint8 BGR images of ``cam`` at its frames ``frames`` (all by default).

    ``timing``, if given, gets the seconds spent rendering each frame appended.
    """
    idx = range(len(cam.times_s)) if frames is None else frames
    faces = look.mesh.faces
    for c0 in range(idx.start, idx.stop, _CHUNK_FRAMES):
        ks = np.arange(c0, min(idx.stop, c0 + _CHUNK_FRAMES))
        t = cam.times_s[ks]
        verts, pelvis = [], []
        for person in scene.people:
            th, tr = person.sample(t)
            verts.append(raster.pose_mesh(look.model, look.mesh, th, person.beta, tr))
            pelvis.append(person.pelvis_at(t)[:, :2])
        for i, k in enumerate(ks):
            t0 = time.perf_counter()
            surf = [raster.Surface(verts[p][i], faces, look.person_albedo[p])
                    for p in range(len(scene.people))]
            img = raster.render_view(cam.wTc[k], intr.K, intr.width_px, intr.height_px,
                                     look.backdrop, surf + list(look.clutter),
                                     np.array([pl[i] for pl in pelvis]).reshape(-1, 2))
            if timing is not None:
                timing.append(time.perf_counter() - t0)
            yield img


def _write_camera_video(look: RecordingLook, scene: Scene, cam: SimCamera,
                        intr: CameraIntrinsics, path: Path, stamps_s: np.ndarray,
                        progress: Progress | None) -> float:
    """Render and encode one camera's video; the mean render seconds per frame."""
    from freecap_graph.io.video import write_video

    timing: list[float] = []
    F = len(cam.times_s)

    def frames():
        for k, img in enumerate(render_frames(look, scene, cam, intr, timing=timing)):
            if progress is not None and (k % 10 == 9 or k == F - 1):
                progress(f"video {cam.camera_id}", k + 1, F)
            yield img

    write_video(path, frames(), stamps_s)
    return float(np.mean(timing)) if timing else 0.0


# --- the recording ----------------------------------------------------------------------

def _manifest(params: SceneParams, seed: int, session: Session) -> str:
    head = (f"# Written by freecap simulate --recording (scene {params.name}, seed {seed}).\n"
            f"# lidar_bag/ holds the same sweeps as a ROS2 bag (mcap): for it, set\n"
            f"# lidar.source: {LIDAR_BAG_DIR}/ and lidar.topic: {LIDAR_TOPIC}.\n"
            f"# Stamps are each sensor's own clock; the true offsets are only in\n"
            f"# {GROUND_TRUTH_DIR}/{CLOCKS_NAME}. The sweeps are already level (ground z = 0).\n")
    m = {"format": "freecap-recording", "version": 1, "name": session.name,
         "lidar": {"source": f"{LIDAR_DIR}/", "timestamps": "filename",
                   "level_ground": False},
         "cameras": [{"id": c.camera_id, "source": f"videos/{c.camera_id}.mp4",
                      "timestamps": "auto", "intrinsics": f"calib/{c.camera_id}.yaml"}
                     for c in session.cameras],
         "ground_truth": f"{GROUND_TRUTH_DIR}/"}
    return head + yaml.safe_dump(m, sort_keys=False)


def _clocks(cams: tuple[SimCamera, ...], origin_s: float) -> str:
    head = ("# The true clocks behind the recording's stamps. Every stamp (LiDAR file names,\n"
            "# video PTS) is the simulator's time plus time_origin_s; a camera stamp is\n"
            "#   (1 + drift_ppm 1e-6) (lidar_stamp - time_origin_s) + offset_s + time_origin_s.\n"
            "# lidar_minus_camera_s: LiDAR stamp - camera stamp of the same instant, mean over\n"
            "# the camera's frames (what PCM estimates as time_offset_s).\n")
    d = {"time_origin_s": origin_s, "cameras": {
        c.camera_id: {"offset_s": float(c.time_offset_s), "drift_ppm": float(c.clock_drift_ppm),
                      "lidar_minus_camera_s": float(np.mean(c.times_s - c.timestamps_s)),
                      "first_stamp_s": float(c.timestamps_s[0] + origin_s),
                      "frames": len(c.times_s)} for c in cams}}
    return head + yaml.safe_dump(d, sort_keys=False)


def check_recording_target(params: SceneParams, out_dir: str | Path) -> None:
    """Fail early on what ``write_recording`` would refuse (before simulating).

    Raises:
        InputError: ``lidar.save_points`` is ``none`` (no raw sweeps), or ``out_dir`` exists
            and is not an empty folder.
    """
    if params.lidar.save_points == "none":
        raise InputError(params.source or "<params>", "lidar.save_points",
                         "a recording needs the raw sweeps: set it to persons or all")
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(out, "--recording", "exists and is not an empty folder (the bag "
                                             "writer does not overwrite): choose a new one")


def write_recording(result, params: SceneParams, seed: int, out_dir: str | Path, *,
                    model=None, progress: Progress | None = None,
                    workers: int | None = None) -> RecordingReport:
    """Write ``result`` (a ``sim.simulate.SimResult``) as a recording (module docs).

    Args:
        params: the scene parameters it was simulated with (``recording`` section: video
            width, mesh detail).
        seed: its seed (outfits and backdrop draw from it).
        out_dir: a new or empty folder.
        model: the body model it was simulated with (default ``anny24``, the simulator's).
        progress: optional ``progress(stage, done, total)``; the ``video <camera>`` stages
            report from forked children.
        workers: cameras rendered at once (default: one per usable core).

    Raises:
        InputError: the session has no raw scans (``lidar.save_points: none``), or
            ``out_dir`` is not empty.
    """
    from freecap_graph.io.pointcloud import write_point_cloud
    from freecap_graph.io.rosbag import write_pointcloud_bag
    from freecap_graph.io.session import write_session

    session = result.session
    check_recording_target(params, out_dir)
    if session.scans is None:
        raise InputError(params.source or "<params>", "lidar.save_points",
                         "the session has no raw sweeps")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    origin = time_origin_s(session)
    times: dict[str, float] = {}

    t0 = time.perf_counter()
    scans = session.scans
    stamps = scans.timestamps_s + origin
    clouds = [scans.frame(f).points_w for f in range(scans.num_frames)]
    (out / LIDAR_DIR).mkdir()
    for f, (t, pts) in enumerate(zip(stamps, clouds)):
        write_point_cloud(out / LIDAR_DIR / sweep_file_name(float(t)), pts)
        if progress is not None:
            progress("lidar files", f + 1, len(clouds))
    write_pointcloud_bag(out / LIDAR_BAG_DIR, LIDAR_TOPIC, stamps, clouds)
    times["lidar"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    cams = result.cameras
    intr = {c.camera_id: video_intrinsics(c.intrinsics, params.recording.width_px)
            for c in cams}
    for c in cams:
        write_intrinsics_yaml(out / "calib" / f"{c.camera_id}.yaml", intr[c.camera_id])
    look = make_look(params, result.scene, model if model is not None else _model(), seed)
    (out / "videos").mkdir()
    n = max(1, min(len(cams), workers or usable_cores()))
    per_frame = fork_map(n)(
        lambda c: _write_camera_video(look, result.scene, c, intr[c.camera_id],
                                      out / "videos" / f"{c.camera_id}.mp4",
                                      c.timestamps_s + origin, progress), cams)
    times["videos"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    gt_dir = write_session(shift_session(session, origin), out / GROUND_TRUTH_DIR)
    atomic_write_text(gt_dir / CLOCKS_NAME, _clocks(cams, origin))
    atomic_write_text(out / MANIFEST_NAME, _manifest(params, seed, session))
    times["ground_truth"] = time.perf_counter() - t0
    some = next(iter(intr.values()), None)
    return RecordingReport(out, origin, scans.num_frames,
                           (some.width_px, some.height_px) if some else (0, 0),
                           {c.camera_id: len(c.times_s) for c in cams},
                           {c.camera_id: s for c, s in zip(cams, per_frame)}, times)


def _model():
    from freecap_graph.body.model import load_body_model

    return load_body_model("anny24")
