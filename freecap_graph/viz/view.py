"""Everything ``freecap view`` writes for a result (and, optionally, its session).

Output folder::

    recording.rrd                          rerun recording (``freecap_graph.viz.recording``)
    topdown.png                            1000 x 1000 px: people and camera trajectories,
                                           ground truth (with a session that has it),
                                           one path check line per camera
    reprojection_<camera>_<frame>.png      image-sized (width x height of the camera): detected
                                           keypoints vs projected estimated joints on a few
                                           frames; over the session's rendered frame where
                                           one exists, else on a blank canvas (needs the
                                           session)
    errors.png                             1200 x 900 px: errors over time (needs a session
                                           with ground truth)
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from freecap_graph.core.skeleton import get_convention
from freecap_graph.core.types import Session
from freecap_graph.evaluation.plausibility import (
    CameraPlausibility,
    PlausibilityParams,
    camera_plausibility,
)
from freecap_graph.export.result import RunResult
from freecap_graph.viz.figures import errors_figure, reprojection_figure, save_png, topdown_figure
from freecap_graph.viz.geometry import (
    camera_error_series,
    interpolate_joints,
    joint_error_series,
    nearest_index,
    reprojection_frame,
)

logger = logging.getLogger(__name__)

TOPDOWN_SIZE_PX = (1000, 1000)
ERRORS_SIZE_PX = (1200, 900)
DEFAULT_FRAMES_PER_CAMERA = 3


@dataclass(frozen=True)
class ViewSummary:
    """What ``write_view`` wrote.

    Attributes:
        out_dir: output folder.
        rrd: the recording, or None when not asked for.
        figures: PNG files, in order.
        notes: one line per figure left out, with the reason.
        cameras: each camera's path check (``line()`` gives its plausibility line), in the
            result's order.
    """

    out_dir: Path
    rrd: Path | None
    figures: tuple[Path, ...]
    notes: tuple[str, ...]
    cameras: tuple[CameraPlausibility, ...] = ()


def rendered_frames(session_dir: str | Path | None, camera_ids) -> dict[str, dict[int, Path]]:
    """Camera id -> frame index -> rendered image (``cameras/<id>/frames/%06d.png``, as
    ``freecap simulate --render`` writes them)."""
    out: dict[str, dict[int, Path]] = {}
    if session_dir is None:
        return out
    for cid in camera_ids:
        d = Path(session_dir) / "cameras" / cid / "frames"
        frames = {}
        for f in sorted(d.glob("*.png")) if d.is_dir() else ():
            if f.stem.isdigit():
                frames[int(f.stem)] = f
        if frames:
            out[cid] = frames
    return out


def choose_frames(valid: np.ndarray, preferred: set[int], n: int) -> list[int]:
    """Up to ``n`` valid frame indices: the preferred ones (rendered) first, then evenly
    spaced valid frames."""
    ok = np.flatnonzero(valid)
    if ok.size == 0 or n <= 0:
        return []
    picks = [int(i) for i in ok if int(i) in preferred][:n]
    if len(picks) < n:
        rest = np.setdiff1d(ok, picks)
        if rest.size:
            take = np.unique(np.linspace(0, rest.size - 1, min(n - len(picks), rest.size))
                             .round().astype(int))
            picks += [int(i) for i in rest[take]]
    return sorted(picks)


def _read_bgr(path: Path | None) -> np.ndarray | None:
    if path is None:
        return None
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        logger.warning("%s: not a readable image; drawing on a blank canvas", path)
    return img


def video_frame(session: Session, camera_id: str, index: int) -> np.ndarray | None:
    """Frame ``index`` of an imported session's video (``Session.recording``), or None when
    the session has no video for that camera or it cannot be read any more."""
    from freecap_graph.io.errors import InputError
    from freecap_graph.io.video import open_camera_frames

    src = session.recording.camera(camera_id) if session.recording is not None else None
    if src is None or not src.source:
        return None
    try:
        frames = open_camera_frames(src.source)
        return next(iter(frames.frames(index, index + 1)), (None, None))[1]
    except (InputError, OSError, IndexError) as e:
        logger.warning("%s: video frame %d not readable (%s); drawing on a blank canvas",
                       src.source, index, e)
        return None


def write_view(result: RunResult, out_dir: str | Path, session: Session | None = None,
               session_dir: str | Path | None = None, *, rrd: bool = True,
               frames_per_camera: int = DEFAULT_FRAMES_PER_CAMERA,
               plausibility: PlausibilityParams = PlausibilityParams()) -> ViewSummary:
    """Write the recording and the figures of ``result`` into ``out_dir`` (created).

    Args:
        result: the run (``freecap_graph.export.result.read_result``).
        out_dir: output folder.
        session: the run's session, for detections, intrinsics, scans and ground truth.
        session_dir: its folder, to find rendered frames.
        rrd: also write ``recording.rrd``.
        frames_per_camera: reprojection figures per camera.
        plausibility: thresholds of the camera path checks printed under the top-down
            figure.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: list[Path] = []
    notes: list[str] = []
    track_index = {p.track_id: i for i, p in enumerate(result.people)}
    rendered = rendered_frames(session_dir, [c.camera_id for c in result.cameras])

    rrd_path = None
    if rrd:
        from freecap_graph.viz.recording import write_rrd

        rrd_path = write_rrd(out / "recording.rrd", result, session, rendered)

    gt = session.ground_truth if session is not None else None
    people = [(p.track_id, np.where(p.valid[:, None], p.joints_w[:, 0], np.nan))
              for p in result.people]
    cams = [(c.camera_id, c.trajectory.wTc[c.trajectory.valid]) for c in result.cameras]
    gt_people = [(int(pid), gt.joints_w[g, :, 0]) for g, pid in enumerate(gt.person_ids)] \
        if gt is not None else []
    gt_cams = [(cid, T) for cid, T in gt.camera_wTc.items()] if gt is not None else []
    checks = tuple(camera_plausibility(c.camera_id, c.trajectory, plausibility)
                   for c in result.cameras)
    lines = [(c.line(), not c.plausible) for c in checks]
    if gt is None:
        lines.append(("no ground truth drawn (no session with ground truth given)", False))
    figures.append(save_png(topdown_figure(people, cams, gt_people, gt_cams, TOPDOWN_SIZE_PX,
                                           lines), out / "topdown.png"))

    if session is None:
        notes.append("no session: no reprojection or error figures (pass --session)")
    else:
        figures += _reprojection_figures(result, session, rendered, out, frames_per_camera,
                                         track_index, notes)
        if gt is None:
            notes.append("the session has no ground truth: no error figure")
        else:
            lt = session.lidar_people
            js = [joint_error_series(p.track_id, p.timestamps_s,
                                     np.where(p.valid[:, None, None], p.joints_w, np.nan),
                                     lt.track_ids, lt.timestamps_s, gt, session.lidar_rate_hz)
                  for p in result.people]
            cs = [camera_error_series(c.camera_id, c.trajectory.wTc, c.trajectory.valid, gt)
                  for c in result.cameras]
            fig = errors_figure([s for s in js if s is not None], [s for s in cs if s is not None],
                                track_index, ERRORS_SIZE_PX)
            figures.append(save_png(fig, out / "errors.png"))
    for n in notes:
        logger.info("%s", n)
    return ViewSummary(out, rrd_path, tuple(figures), tuple(notes), checks)


def _reprojection_figures(result: RunResult, session: Session, rendered, out: Path,
                          frames_per_camera: int, track_index: dict[int, int],
                          notes: list[str]) -> list[Path]:
    files = []
    streams = {c.camera_id: c for c in session.cameras}
    lidar_ids = np.array([p.track_id for p in result.people], dtype=np.int64)
    for cam in result.cameras:
        stream = streams.get(cam.camera_id)
        if stream is None:
            notes.append(f"camera {cam.camera_id}: not in the session, no reprojection figure")
            continue
        tr = cam.trajectory
        det = nearest_index(stream.people.timestamps_s, tr.timestamps_s, 0.25 / stream.rate_hz)
        usable = tr.valid & (det >= 0)
        frames = choose_frames(usable, set(rendered.get(cam.camera_id, {})), frames_per_camera)
        if not frames:
            notes.append(f"camera {cam.camera_id}: no frame with a valid pose, no reprojection "
                         "figure")
            continue
        conv = get_convention(stream.people.convention)
        pairs = tuple((a.lidar_track, a.camera_track)
                      for a in result.associations.get(cam.camera_id, ()))
        k = stream.intrinsics
        for i in frames:
            t = float(tr.timestamps_s[i] + cam.time_offset_s)
            joints = np.stack([interpolate_joints(p.timestamps_s, p.joints_w, p.valid, [t])[0]
                               for p in result.people]) if result.people else np.zeros((0, 24, 3))
            fr = reprojection_frame(cam.camera_id, i, t, tr.wTc[i], k, stream.people.track_ids,
                                    stream.people.keypoints_px[:, det[i]], conv, lidar_ids,
                                    joints, pairs)
            bgr = _read_bgr(rendered.get(cam.camera_id, {}).get(i))
            if bgr is None:  # an imported recording: the video's own frame
                bgr = video_frame(session, cam.camera_id, int(det[i]))
            fig = reprojection_figure(fr, conv, k.width_px, k.height_px, None, track_index,
                                      frame_bgr=bgr)
            files.append(save_png(fig, out / f"reprojection_{cam.camera_id}_{i:06d}.png"))
    return files
