"""The scene simulator: ``simulate(params, seed) -> Session``, a pure function.

Stages (timed in ``SimResult.stage_times_s``):

1. ``scene``: motions, shapes, non-colliding trajectories (``sim.scene``).
2. ``lidar``: posed meshes at LiDAR times, ray casting, range noise (``sim.lidar``).
3. ``cameras``: camera trajectories, posed keypoints at camera times, visibility
   (``sim.cameras``).
4. ``frontends``: the front-end stand-ins and trackers (``sim.frontends``).
5. ``assemble``: raw scans with labels, ground truth, the ``Session``.

Determinism: every random draw comes from ``rng_stream(seed, component, ...)``; the same
parameters, seed and motions give the same arrays bit for bit.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.core.types import (
    CameraStream,
    GroundTruth,
    LidarScans,
    Session,
    SmplParams,
)
from freecap_graph.sim.cameras import SimCamera, build_cameras, view_geometry
from freecap_graph.sim.frontends import (
    CameraTruth,
    LidarTruth,
    camera_frontend,
    lidar_frontend,
)
from freecap_graph.sim.lidar import LidarGeometry, MeshObject, add_range_noise, cast_sweep
from freecap_graph.sim.params import SceneParams
from freecap_graph.sim.posing import Poser
from freecap_graph.sim.scene import Scene, build_scene, rng_stream

logger = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]
_CHUNK_FRAMES = 32  # frames posed at once (bounds the memory of vertex arrays)
_BODY_MODEL = "anny24"


@dataclass(frozen=True)
class SimStats:
    """Facts about one simulated session, for reports and tests.

    Attributes:
        people_seen_frac: camera id -> share of people with at least one camera track.
        people_per_frame_frac: camera id -> mean share of people detected per frame.
        camera_only_detections: camera id -> person-frames detected by the camera while
            the LiDAR does not track that person at the nearest sweep.
        lidar_points_per_frame: mean returns on people per sweep.
    """

    people_seen_frac: dict[str, float]
    people_per_frame_frac: dict[str, float]
    camera_only_detections: dict[str, int]
    lidar_points_per_frame: float


@dataclass(frozen=True)
class SimResult:
    """A simulated session and the truth behind it.

    Attributes:
        session: the session (front-end outputs, scans, ground truth).
        scene: people and clutter.
        cameras: camera truths.
        lidar_truth: what the LiDAR front-end saw.
        camera_truth: camera id -> what that camera's front-end saw.
        stage_times_s: stage name -> seconds, in pipeline order.
        stats: visibility figures.
    """

    session: Session
    scene: Scene
    cameras: tuple[SimCamera, ...]
    lidar_truth: LidarTruth
    camera_truth: dict[str, CameraTruth]
    stage_times_s: dict[str, float]
    stats: SimStats


def simulate(params: SceneParams, seed: int, *, motions: Sequence = (), model=None) -> Session:
    """Simulate a session. See ``run_simulation``."""
    return run_simulation(params, seed, motions=motions, model=model).session


def run_simulation(params: SceneParams, seed: int, *, motions: Sequence = (), model=None,
                   progress: Progress | None = None) -> SimResult:
    """Simulate a session and keep the truth and stage timings.

    Args:
        params: scene parameters (``load_scene_params``).
        seed: master seed.
        motions: optional ``freecap_graph.body.motion.Motion`` clips (e.g. retargeted BVH)
            given to the people outside sync groups, in turn.
        model: body model; ``load_body_model("anny24")`` if None.
        progress: optional ``progress(stage, done, total)`` hook (the CLI draws a bar).
    Raises:
        PlacementError (an ``InputError``): the people do not fit into the area.
    """
    model, scene, sweeps, ltruth, cams, ctruth, lidar_times, times = _stages(
        params, seed, motions, model, progress)

    t0 = time.perf_counter()
    lres = lidar_frontend(params.frontends, ltruth, lidar_times, seed)
    cres = {c.camera_id: camera_frontend(params.frontends, c, ctruth[c.camera_id], seed)
            for c in cams}
    times["frontends"] = time.perf_counter() - t0
    return _finish(params, scene, cams, ltruth, ctruth, lres, cres, sweeps, lidar_times, times)


def _stages(params: SceneParams, seed: int, motions: Sequence, model,
            progress: Progress | None):
    """Scene, LiDAR and camera stages: (model, scene, sweeps, LiDAR truth, cameras, camera
    truths, LiDAR times, stage times)."""
    if model is None:
        from freecap_graph.body.model import load_body_model

        model = load_body_model(_BODY_MODEL)
    times: dict[str, float] = {}
    poser = Poser(model)
    t0 = time.perf_counter()
    if progress is not None:
        progress("scene", 0, 1)
    scene = build_scene(params, seed, model, motions)
    times["scene"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    lidar_times = np.arange(params.lidar.frames) / params.lidar.rate_hz
    sweeps, ltruth = _run_lidar(params, scene, model, poser, lidar_times, seed, progress)
    times["lidar"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cams = build_cameras(params.cameras, scene, params.duration_s, seed)
    ctruth = {}
    for i, c in enumerate(cams):
        ctruth[c.camera_id] = simulate_camera_truth(c, scene, model, poser)
        if progress is not None:
            progress("cameras", i + 1, len(cams))
    times["cameras"] = time.perf_counter() - t0
    return model, scene, sweeps, ltruth, cams, ctruth, lidar_times, times


def simulate_windows(params: SceneParams, seed: int, window_s: float, overlap_s: float, *,
                     motions: Sequence = (), model=None, margin_s: float = 0.5,
                     progress: Progress | None = None) -> Iterator[Session]:
    """A long session as consecutive, overlapping windows, each a ``Session`` of its own.

    The scene, LiDAR, cameras and front-end stand-ins are simulated once for the whole
    session (arrays linear in its length); only the dense (track, frame) layout of the
    outputs, which grows with both the number of tracks and the number of frames, is done
    per window. Track ids are global (the same person keeps the same LiDAR track id in
    every window it spans), timestamps are session times, and a window's camera streams
    hold the camera frames within ``margin_s`` of its LiDAR frames. A window of LiDAR
    frames f0..f1-1 starts every ``window_s - overlap_s`` seconds. No raw scans:
    ``lidar.save_points`` must be ``none``.

    Raises:
        InputError: ``save_points`` is not ``none``, or the window and overlap do not fit.
    """
    from freecap_graph.io.errors import InputError
    from freecap_graph.sim.frontends import camera_track_set, lidar_track_set

    if params.lidar.save_points != "none":
        raise InputError(params.source or "<params>", "lidar.save_points",
                         "windowed simulation keeps no raw scans: set it to none")
    rate = params.lidar.rate_hz
    n_win, n_over = round(window_s * rate), round(overlap_s * rate)
    if not (n_win >= 3 and 0 <= n_over < n_win):
        raise InputError("<windows>", "window_s/overlap_s",
                         f"need a window of at least 3 frames and a smaller overlap, got "
                         f"{window_s} s / {overlap_s} s")
    model, scene, _, ltruth, cams, ctruth, lidar_times, _ = _stages(
        params, seed, motions, model, progress)
    lset = lidar_track_set(params.frontends, ltruth, lidar_times, seed)
    csets = {c.camera_id: camera_track_set(params.frontends, c, ctruth[c.camera_id], seed)
             for c in cams}
    F = len(lidar_times)
    step = n_win - n_over
    for w, f0 in enumerate(range(0, max(F - n_over, 1), step)):
        f1 = min(F, f0 + n_win)
        lres = lset.assemble(f0, f1)
        t_lo, t_hi = lidar_times[f0] - margin_s, lidar_times[f1 - 1] + margin_s
        streams, wTc, ctimes, ctp = [], {}, {}, {}
        for c in cams:
            idx = np.flatnonzero((c.times_s >= t_lo) & (c.times_s <= t_hi))
            a, b = (int(idx[0]), int(idx[-1]) + 1) if len(idx) else (0, 0)
            people, tp = csets[c.camera_id].assemble(a, b)
            streams.append(CameraStream(c.camera_id, c.intrinsics, people, c.rate_hz))
            wTc[c.camera_id], ctimes[c.camera_id] = c.wTc[a:b], c.times_s[a:b]
            ctp[c.camera_id] = tp
        sl = slice(f0, f1)
        gt = _ground_truth(scene, ltruth, sl, wTc, ctimes, lres.track_person, ctp, None)
        yield Session(f"{params.name}_w{w:03d}", rate, lres.people, tuple(streams),
                      None, gt)
        if f1 >= F:
            break


def _ground_truth(scene, ltruth, sl: slice, wTc: dict, ctimes: dict, lidar_track_person,
                  camera_track_person: dict, point_person_ids) -> GroundTruth:
    """Ground truth over LiDAR frames ``sl`` (camera arrays already cut to match)."""
    return GroundTruth(
        person_ids=np.arange(len(scene.people), dtype=np.int64),
        joints_w=ltruth.joints_w[:, sl],
        smpl=tuple(SmplParams(ltruth.theta_w[p, sl], person.beta.copy(), ltruth.trans_w[p, sl],
                              _BODY_MODEL) for p, person in enumerate(scene.people)),
        camera_wTc=wTc, camera_times_s=ctimes, lidar_track_person=lidar_track_person,
        camera_track_person=camera_track_person, point_person_ids=point_person_ids)


def _finish(params, scene, cams, ltruth, ctruth, lres, cres, sweeps, lidar_times, times
            ) -> SimResult:
    """The assemble stage: raw scans, ground truth, the ``Session`` and its statistics."""
    t0 = time.perf_counter()
    scans, point_pids = _assemble_scans(params, sweeps, lres, lidar_times)
    gt = _ground_truth(scene, ltruth, slice(None), {c.camera_id: c.wTc for c in cams},
                       {c.camera_id: c.times_s for c in cams}, lres.track_person,
                       {cid: r[1] for cid, r in cres.items()}, point_pids)
    streams = tuple(CameraStream(c.camera_id, c.intrinsics, cres[c.camera_id][0], c.rate_hz)
                    for c in cams)
    session = Session(params.name, params.lidar.rate_hz, lres.people, streams, scans, gt)
    stats = _stats(session, cams, ltruth)
    times["assemble"] = time.perf_counter() - t0
    for k, v in times.items():
        logger.debug("sim stage %s: %.2f s", k, v)
    return SimResult(session, scene, cams, ltruth, ctruth, times, stats)


# --- LiDAR stage ------------------------------------------------------------------------

@dataclass(frozen=True)
class _SweepOut:
    points_w: np.ndarray  # (N, 3) float32 with range noise
    owner: np.ndarray     # (N,) int32


def _run_lidar(params: SceneParams, scene: Scene, model, poser: Poser, lidar_times: np.ndarray,
               seed: int, progress: Progress | None) -> tuple[list[_SweepOut | None], LidarTruth]:
    lp = params.lidar
    geom = LidarGeometry.from_params(lp)
    faces = np.asarray(model.faces, np.int64)
    P, F, K = len(scene.people), len(lidar_times), len(scene.clutter)
    clutter = [MeshObject(*o.mesh(), -2 - k) for k, o in enumerate(scene.clutter)]
    joints = np.empty((P, F, 24, 3))
    theta = np.empty((P, F, 24, 3))
    trans = np.empty((P, F, 3))
    for p, person in enumerate(scene.people):
        theta[p], trans[p] = person.sample(lidar_times)
    n_pts = np.zeros((P, F), np.int64)
    occ = np.zeros((P, F))
    c_pts = np.zeros((K, F), np.int64)
    rng_m = np.array([np.linalg.norm(person.pelvis_at(lidar_times)[:, :2], axis=1)
                      for person in scene.people]).reshape(P, F)
    ground_keep = {"persons": "thin", "all": "all", "none": "none"}[lp.save_points]
    sweeps: list[_SweepOut | None] = []
    for c0 in range(0, F, _CHUNK_FRAMES):
        sl = slice(c0, min(F, c0 + _CHUNK_FRAMES))
        verts = []
        for p, person in enumerate(scene.people):
            th, tr = theta[p, sl], trans[p, sl]
            joints[p, sl] = model.forward(th, person.beta, tr, return_vertices=False).joints
            far = rng_m[p, sl].min() > lp.max_range_m + 2.0  # out of reach all chunk long
            verts.append(None if far else poser.vertices(th, person.beta, tr))
        for i, f in enumerate(range(sl.start, sl.stop)):
            objects = [MeshObject(verts[p][i], faces, p) for p in range(P)
                       if verts[p] is not None and rng_m[p, f] < lp.max_range_m + 2.0]
            objects += clutter
            sw = cast_sweep(geom, lp, objects, ground_keep, rng_stream(seed, "lidar_ground", f))
            counts = np.bincount(sw.owner[sw.owner >= 0], minlength=P)
            n_pts[:, f] = counts[:P]
            for o, vis_frac in zip(sw.owners, sw.occluded_frac()):
                if o >= 0:
                    occ[o, f] = vis_frac
            if K:
                c_pts[:, f] = np.bincount(-2 - sw.owner[sw.owner <= -2], minlength=K)[:K]
            pts = add_range_noise(geom, sw, lp.range_noise_sigma_m,
                                  rng_stream(seed, "lidar_noise", f))
            # no raw scans saved: keep no points (a 10-minute sweep list is ~7 GB)
            sweeps.append(_SweepOut(pts, sw.owner) if lp.save_points != "none" else None)
            if progress is not None:
                progress("lidar", f + 1, F)
    truth = LidarTruth(joints, theta, trans, n_pts, occ, rng_m, c_pts,
                       np.array([o.center_xy_m for o in scene.clutter]).reshape(K, 2))
    return sweeps, truth


def _assemble_scans(params: SceneParams, sweeps: list[_SweepOut], lres, lidar_times: np.ndarray
                    ) -> tuple[LidarScans | None, np.ndarray | None]:
    """Raw scans with per-point track labels, and the true person id of every point."""
    if params.lidar.save_points == "none":
        return None, None
    pts, labels, pids = [], [], []
    for f, sw in enumerate(sweeps):
        lab = np.full(len(sw.owner), -1, np.int32)
        pid = np.full(len(sw.owner), -1, np.int32)
        person = sw.owner >= 0
        pid[person] = sw.owner[person]
        lab[person] = lres.person_track[sw.owner[person], f]
        clut = sw.owner <= -2
        if np.any(clut):
            lab[clut] = lres.clutter_track[-2 - sw.owner[clut], f]
        pts.append(sw.points_w)
        labels.append(lab)
        pids.append(pid)
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in pts])]).astype(np.int64)
    scans = LidarScans(np.asarray(lidar_times, float),
                       np.concatenate(pts).astype(np.float32).reshape(-1, 3), offsets,
                       np.concatenate(labels).astype(np.int32))
    return scans, np.concatenate(pids).astype(np.int32)


# --- camera stage -----------------------------------------------------------------------

def simulate_camera_truth(cam: SimCamera, scene: Scene, model, poser: Poser) -> CameraTruth:
    P, F = len(scene.people), len(cam.times_s)
    coco = np.empty((P, F, 17, 3))
    pelvis = np.empty((P, F, 3))
    root = np.empty((P, F, 3, 3))
    theta_local = np.empty((P, F, 23, 3))
    for p, person in enumerate(scene.people):
        th, tr = person.sample(cam.times_s)
        theta_local[p] = th[:, 1:]
        root[p] = Rotation.from_rotvec(th[:, 0]).as_matrix()
        coco[p] = poser.coco17(th, person.beta, tr)
        pelvis[p] = model.forward(th, person.beta, tr, return_vertices=False).joints[:, 0]
    view = view_geometry(cam, coco, pelvis, root, scene.clutter)
    R = cam.wTc[:, :3, :3]  # (F, 3, 3)
    rel_c = np.einsum("fba,pfkb->pfka", R, coco - pelvis[:, :, None])
    return CameraTruth(view, theta_local, rel_c)


# --- statistics -------------------------------------------------------------------------

def _stats(session: Session, cams: tuple[SimCamera, ...], ltruth: LidarTruth) -> SimStats:
    gt = session.ground_truth
    P = len(gt.person_ids)
    lt = session.lidar_people.timestamps_s
    tracked = np.zeros((P, len(lt)), bool)
    for tid, p in enumerate(gt.lidar_track_person):
        if p >= 0:
            tracked[p] |= session.lidar_people.present[tid]
    seen, per_frame, cam_only = {}, {}, {}
    for cam, stream in zip(cams, session.cameras):
        tp = gt.camera_track_person[cam.camera_id]
        pres = stream.people.present  # (M, F)
        det = np.zeros((P, pres.shape[1]), bool)
        for m, p in enumerate(tp):
            if p >= 0:
                det[p] |= pres[m]
        seen[cam.camera_id] = float(det.any(1).mean()) if P else 0.0
        per_frame[cam.camera_id] = float(det.mean()) if det.size else 0.0
        nearest = np.clip(np.round(cam.times_s * session.lidar_rate_hz).astype(int), 0,
                          len(lt) - 1)
        cam_only[cam.camera_id] = int(np.sum(det & ~tracked[:, nearest]))
    pts = float(ltruth.num_points.sum(0).mean()) if ltruth.num_points.size else 0.0
    return SimStats(seen, per_frame, cam_only, pts)
