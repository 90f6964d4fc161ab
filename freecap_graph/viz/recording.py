"""A rerun recording (``.rrd``) of a run, written offline (no viewer, no network).

Entity tree (world = LiDAR frame, z up; one ``time`` timeline in seconds on the LiDAR clock)::

    world                                   ViewCoordinates RIGHT_HAND_Z_UP (static)
    world/lidar/points                      Points3D per sweep, coloured by segment label
    world/people/track_<id>/skeleton        LineStrips3D of the 23 SMPL bones per frame
    world/people/track_<id>/joints          Points3D of the 24 joints per frame
    world/trajectories/track_<id>           LineStrips3D pelvis path (static)
    world/trajectories/<camera>             LineStrips3D camera centre path (static)
    world/ground_truth/person_<id>          LineStrips3D true skeleton per frame (grey)
    world/ground_truth/trajectories/...     true camera / pelvis paths (static)
    world/cameras/<camera>                  Transform3D (wTc) per valid camera frame
    world/cameras/<camera>/image            Pinhole (OpenCV axes RDF), static, from the
                                            session's intrinsics: the frustum
    world/cameras/<camera>/image/rgb        EncodedImage where the session has a rendered
                                            frame (cameras/<id>/frames/%06d.png)
    world/cameras/<camera>/image/keypoints/track_<m>   Points2D detections (keypoint ids
                                            and the convention's class: limbs are drawn)
    world/cameras/<camera>/image/projected/track_<id>  Points2D estimated SMPL joints
                                            projected with the estimated pose

A frame where a person is not estimated clears that person's entities; an invalid camera
frame logs nothing (the camera keeps its last valid pose). Without a session there are no
point clouds, detections, frustums or ground truth.
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

import numpy as np

from freecap_graph.core.skeleton import CONVENTIONS, SMPL24, get_convention
from freecap_graph.core.types import Session
from freecap_graph.export.result import RunResult
from freecap_graph.viz.figures import track_color
from freecap_graph.viz.geometry import (
    bone_segments,
    interpolate_joints,
    nearest_index,
    project_points,
    skeleton_edges,
)

logger = logging.getLogger(__name__)

TIMELINE = "time"
APPLICATION_ID = "freecap_graph"
IMAGE_PLANE_DISTANCE_M = 0.5
_CLASS_IDS = {name: i for i, name in enumerate(sorted(CONVENTIONS))}
_GREY = (150, 150, 150)
_BACKGROUND = (110, 110, 110)


def _rgb(index: int) -> tuple[int, int, int]:
    return tuple(round(255 * c) for c in track_color(index))


def write_rrd(path: str | Path, result: RunResult, session: Session | None = None,
              rendered_frames: dict[str, dict[int, Path]] | None = None) -> Path:
    """Write the recording to ``path`` (atomically: a temporary file, then a rename).

    Args:
        path: output ``.rrd``.
        result: the run.
        session: its session, for point clouds, detections, intrinsics and ground truth.
        rendered_frames: camera id -> frame index -> image file, logged as camera images.
    """
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    rec = rr.RecordingStream(APPLICATION_ID)  # a fresh recording id per call
    try:
        rec.save(tmp)
        rec.send_recording_name(f"{result.session_name or 'run'} ({result.mode})")
        _log_static(rec, rr, result, session)
        _log_people(rec, rr, result)
        if session is not None:
            _log_scans(rec, rr, result, session)
            _log_ground_truth(rec, rr, session)
        _log_cameras(rec, rr, result, session, rendered_frames or {})
        rec.flush()
        rec.disconnect()
        os.replace(tmp, path)
    except BaseException:
        rec.disconnect()
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    logger.info("wrote %s (%.1f kB)", path, path.stat().st_size / 1e3)
    return path


def _log_static(rec, rr, result: RunResult, session: Session | None) -> None:
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    classes = []
    for name, cid in _CLASS_IDS.items():
        sk = get_convention(name)
        classes.append(rr.ClassDescription(
            info=rr.AnnotationInfo(id=cid, label=name),
            keypoint_annotations=[rr.AnnotationInfo(id=k, label=n)
                                  for k, n in enumerate(sk.joint_names)],
            keypoint_connections=list(skeleton_edges(sk))))
    rec.log("world", rr.AnnotationContext(classes), static=True)
    for i, p in enumerate(result.people):
        path = p.joints_w[:, 0]
        ok = np.isfinite(path).all(-1)
        if ok.sum() >= 2:
            rec.log(f"world/trajectories/track_{p.track_id}",
                    rr.LineStrips3D([path[ok]], colors=[_rgb(i)], radii=0.01), static=True)
    for cam in result.cameras:
        T = cam.trajectory.wTc[cam.trajectory.valid]
        if len(T) >= 2:
            rec.log(f"world/trajectories/{cam.camera_id}",
                    rr.LineStrips3D([T[:, :3, 3]], colors=[(20, 20, 20)], radii=0.01),
                    static=True)


def _log_people(rec, rr, result: RunResult) -> None:
    for i, p in enumerate(result.people):
        base = f"world/people/track_{p.track_id}"
        color = _rgb(i)
        for k, t in enumerate(p.timestamps_s):
            rec.set_time(TIMELINE, duration=float(t))
            if not p.valid[k]:
                rec.log(base, rr.Clear(recursive=True))
                continue
            rec.log(f"{base}/skeleton", rr.LineStrips3D(bone_segments(p.joints_w[k]),
                                                        colors=[color], radii=0.012))
            rec.log(f"{base}/joints", rr.Points3D(p.joints_w[k], colors=[color], radii=0.02))


def _log_scans(rec, rr, result: RunResult, session: Session) -> None:
    scans = session.scans
    if scans is None:
        return
    color_of = {p.track_id: _rgb(i) for i, p in enumerate(result.people)}
    for f in range(scans.num_frames):
        fr = scans.frame(f)
        colors = np.tile(np.array(_BACKGROUND, dtype=np.uint8), (len(fr.points_w), 1))
        for tid, c in color_of.items():
            colors[fr.labels == tid] = c
        rec.set_time(TIMELINE, duration=float(fr.timestamp_s))
        rec.log("world/lidar/points", rr.Points3D(fr.points_w, colors=colors, radii=0.015))


def _log_ground_truth(rec, rr, session: Session) -> None:
    gt = session.ground_truth
    if gt is None:
        return
    t = session.lidar_people.timestamps_s
    for g, pid in enumerate(gt.person_ids):
        base = f"world/ground_truth/person_{int(pid)}"
        J = gt.joints_w[g]
        for k in range(min(len(t), len(J))):
            if not np.isfinite(J[k]).all():
                continue
            rec.set_time(TIMELINE, duration=float(t[k]))
            rec.log(base, rr.LineStrips3D(bone_segments(J[k]), colors=[_GREY], radii=0.006))
        ok = np.isfinite(J[:, 0]).all(-1)
        if ok.sum() >= 2:
            rec.log(f"world/ground_truth/trajectories/person_{int(pid)}",
                    rr.LineStrips3D([J[ok, 0]], colors=[_GREY], radii=0.006), static=True)
    for cid, T in gt.camera_wTc.items():
        ok = np.isfinite(T).all((-1, -2))
        if ok.sum() >= 2:
            rec.log(f"world/ground_truth/trajectories/{cid}",
                    rr.LineStrips3D([T[ok, :3, 3]], colors=[_GREY], radii=0.006), static=True)


def _log_cameras(rec, rr, result: RunResult, session: Session | None,
                 rendered_frames: dict[str, dict[int, Path]]) -> None:
    streams = {c.camera_id: c for c in session.cameras} if session is not None else {}
    color_of = {p.track_id: _rgb(i) for i, p in enumerate(result.people)}
    smpl_class = _CLASS_IDS[SMPL24.name]
    for cam in result.cameras:
        base = f"world/cameras/{cam.camera_id}"
        stream = streams.get(cam.camera_id)
        tr = cam.trajectory
        pairs = {a.camera_track: a.lidar_track for a in result.associations.get(cam.camera_id, ())}
        if stream is not None:
            k = stream.intrinsics
            rec.log(f"{base}/image", rr.Pinhole(
                image_from_camera=k.K, resolution=[k.width_px, k.height_px],
                camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=IMAGE_PLANE_DISTANCE_M),
                static=True)
        else:
            rec.log(base, rr.TransformAxes3D(0.3), static=True)
        lidar_t = tr.timestamps_s + cam.time_offset_s
        frames = rendered_frames.get(cam.camera_id, {})
        det = None if stream is None else nearest_index(
            stream.people.timestamps_s, tr.timestamps_s, 0.25 / stream.rate_hz)
        for i, t in enumerate(lidar_t):
            rec.set_time(TIMELINE, duration=float(t))
            if tr.valid[i]:
                rec.log(base, rr.Transform3D(translation=tr.wTc[i, :3, 3],
                                             mat3x3=tr.wTc[i, :3, :3]))
            if i in frames:
                rec.log(f"{base}/image/rgb", rr.EncodedImage(path=frames[i]))
            if stream is None:
                continue
            if det[i] >= 0:
                _log_detections(rec, rr, f"{base}/image/keypoints", stream, int(det[i]), pairs,
                                color_of)
            if tr.valid[i]:
                for p in result.people:
                    j = interpolate_joints(p.timestamps_s, p.joints_w, p.valid, [t])[0]
                    uv = project_points(tr.wTc[i], stream.intrinsics, j)
                    ent = f"{base}/image/projected/track_{p.track_id}"
                    ok = np.isfinite(uv).all(-1)
                    if ok.any():
                        rec.log(ent, rr.Points2D(uv[ok], keypoint_ids=np.flatnonzero(ok),
                                                 class_ids=smpl_class, radii=2.0,
                                                 colors=[color_of[p.track_id]]))
                    else:
                        rec.log(ent, rr.Clear(recursive=False))


def _log_detections(rec, rr, base: str, stream, i: int, pairs: dict[int, int],
                    color_of: dict[int, tuple]) -> None:
    people = stream.people
    cls = _CLASS_IDS[people.convention]
    for m, ct in enumerate(people.track_ids):
        kp = people.keypoints_px[m, i]
        conf = (kp[:, 2] > 0) & np.isfinite(kp[:, :2]).all(-1)
        ent = f"{base}/track_{int(ct)}"
        if not conf.any():
            rec.log(ent, rr.Clear(recursive=False))
            continue
        color = color_of.get(pairs.get(int(ct), -10**9), _GREY)
        rec.log(ent, rr.Points2D(kp[conf, :2], keypoint_ids=np.flatnonzero(conf),
                                 class_ids=cls, radii=3.0, colors=[color]))
