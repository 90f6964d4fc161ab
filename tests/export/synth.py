"""A small, coherent scene written both as a session and as a ``freecap run`` result folder.

Two people with known SMPL parameters (procedural clips of the project body model, placed in
the z-up world through ``save_amass_npz``), two cameras circling them at 30 Hz with a clock
offset, COCO-17 keypoints that are projections of the true joints, LiDAR points around the
joints, and ground truth. The result folder is written by the project's own result writer
(``freecap_graph.pipeline.outputs.write_result``) so that the readers are tested against it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np

from freecap_graph.body.amass import save_amass_npz
from freecap_graph.body.procedural import procedural_motion
from freecap_graph.core.skeleton import COCO17, mapping_to_smpl
from freecap_graph.core.types import (
    Association,
    CameraIntrinsics,
    CameraPeople,
    CameraStream,
    CameraTrajectory,
    GroundTruth,
    JointEstimates,
    LidarPeople,
    LidarScans,
    Session,
    SmplParams,
)
from freecap_graph.io.session import write_session
from freecap_graph.pipeline.outputs import write_result
from freecap_graph.pipeline.stages import PipelineResult, SmplTrackFit

LIDAR_HZ = 10.0
CAMERA_HZ = 30.0
DURATION_S = 1.0
TRACK_IDS = (3, 5)
CAMERA_IDS = ("cam0", "cam1")
TIME_OFFSETS_S = {"cam0": 0.05, "cam1": -0.02}  # LiDAR time = camera time + offset
IMAGE_W_PX, IMAGE_H_PX = 320, 240


@dataclass(frozen=True)
class Scene:
    """Everything the tests compare against.

    Attributes:
        amass: per track, the AMASS arrays (poses (T, 72) z-up world, betas, trans, ...).
        joints_w: (P, T, 24, 3) world joints of the body model for those parameters.
        lidar_t_s: (T,) LiDAR times.
        camera_t_s: camera id -> (F,) camera-clock frame times.
        camera_wTc: camera id -> (F, 4, 4) true camera poses.
        intrinsics: shared intrinsics.
        session: the session (with ground truth).
    """

    amass: dict[int, dict[str, np.ndarray]]
    joints_w: np.ndarray
    lidar_t_s: np.ndarray
    camera_t_s: dict[str, np.ndarray]
    camera_wTc: dict[str, np.ndarray]
    intrinsics: CameraIntrinsics
    session: Session


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) camera-to-world pose, OpenCV axes (x right, y down, z forward), world z up."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def _project(wTc: np.ndarray, K: np.ndarray, pts_w: np.ndarray) -> np.ndarray:
    cTw = np.linalg.inv(wTc)
    pc = pts_w @ cTw[:3, :3].T + cTw[:3, 3]
    uv, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, np.zeros(5))
    return uv.reshape(-1, 2)


def interp_joints(t_s: np.ndarray, joints: np.ndarray, at_s: np.ndarray) -> np.ndarray:
    """(P, T, J, 3) joints at times ``t_s`` -> (P, len(at_s), J, 3), linear in time."""
    i = np.clip(np.searchsorted(t_s, at_s) - 1, 0, len(t_s) - 2)
    w = ((at_s - t_s[i]) / (t_s[i + 1] - t_s[i]))[None, :, None, None]
    return (1 - w) * joints[:, i] + w * joints[:, i + 1]


def make_scene(model, tmp: Path) -> Scene:
    kinds = ("walk", "wave")
    betas = (np.linspace(-1.0, 1.0, 10), np.zeros(10))
    shifts = (np.array([0.0, 0.0, 0.0]), np.array([1.5, 0.0, 0.5]))
    amass, joints = {}, []
    for tid, kind, beta, shift in zip(TRACK_IDS, kinds, betas, shifts):
        m = procedural_motion(kind, DURATION_S, LIDAR_HZ, seed=tid, model=model, beta=beta)
        m = type(m)(m.theta, m.trans + shift, m.fps, m.name, m.beta)
        path = tmp / f"clip_{tid}.npz"
        save_amass_npz(path, m, model=model)
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["model"] = np.str_("anny24")
        amass[tid] = arrays
        poses = arrays["poses"].reshape(-1, 24, 3)
        joints.append(model.forward(poses, arrays["betas"], arrays["trans"],
                                    return_vertices=False).joints)
    joints_w = np.stack(joints)
    T = joints_w.shape[1]
    lidar_t = np.arange(T) / LIDAR_HZ
    centre = joints_w[:, :, 0].reshape(-1, 3).mean(0)

    intr = CameraIntrinsics.from_fov(IMAGE_W_PX, IMAGE_H_PX, 70.0)
    cam_t, cam_T, cams, gt_t = {}, {}, [], {}
    for c, cid in enumerate(CAMERA_IDS):
        off = TIME_OFFSETS_S[cid]
        tc = np.arange(int(DURATION_S * CAMERA_HZ) - 2) / CAMERA_HZ + 0.04 - off
        tl = tc + off
        ang = np.deg2rad(-90.0 + 60.0 * c) + 0.3 * tl
        eyes = centre + np.stack([5.0 * np.cos(ang), 5.0 * np.sin(ang), 0.6 + 0 * ang], axis=1)
        wTc = np.stack([_look_at(e, centre) for e in eyes])
        # joints at the camera's frame times (linear in time between LiDAR frames)
        kp = np.full((len(TRACK_IDS), len(tc), COCO17.num_joints, 3), np.nan)
        kp[..., 2] = 0.0
        src, dst = mapping_to_smpl(COCO17)
        jt = interp_joints(lidar_t, joints_w, tl)  # (P, F, 24, 3)
        for p in range(len(TRACK_IDS)):
            for f in range(len(tl)):
                kp[p, f, src, :2] = _project(wTc[f], intr.K, jt[p, f, dst])
                kp[p, f, src, 2] = 0.9
        people = CameraPeople(tc, np.array([7, 8], dtype=np.int64), kp, "coco17",
                              np.full((2, len(tc), 23, 3), np.nan))
        cams.append(CameraStream(cid, intr, people, CAMERA_HZ))
        cam_t[cid], cam_T[cid], gt_t[cid] = tc, wTc, tl

    rng = np.random.default_rng(0)
    pts, offsets, labels = [], [0], []
    for f in range(T):
        around = joints_w[:, f].reshape(-1, 1, 3) + rng.normal(scale=0.05, size=(48, 4, 3))
        floor = np.c_[rng.uniform(-3, 3, (200, 2)) + centre[:2], np.zeros(200)]
        frame_pts = np.concatenate([around.reshape(-1, 3), floor])
        # ``around`` is (P * 24, 4, 3): person-major, so each person owns 24 * 4 points
        lab = np.concatenate([np.repeat(np.asarray(TRACK_IDS), 24 * 4),
                              np.full(len(floor), -1)])
        pts.append(frame_pts)
        labels.append(lab)
        offsets.append(offsets[-1] + len(frame_pts))
    scans = LidarScans(lidar_t, np.concatenate(pts).astype(np.float32),
                       np.asarray(offsets, dtype=np.int64),
                       np.concatenate(labels).astype(np.int32))
    lp = LidarPeople(lidar_t, np.asarray(TRACK_IDS, dtype=np.int64), joints_w.copy(),
                     np.ones(joints_w.shape[:3]), np.zeros((2, T, 23, 3)),
                     np.full((2, T), 300, dtype=np.int64))
    smpl = tuple(SmplParams(amass[t]["poses"].reshape(-1, 24, 3), amass[t]["betas"],
                            amass[t]["trans"]) for t in TRACK_IDS)
    gt = GroundTruth(np.array([0, 1], dtype=np.int64), joints_w.copy(), smpl, cam_T, gt_t,
                     np.array([0, 1], dtype=np.int64),
                     {cid: np.array([0, 1], dtype=np.int64) for cid in CAMERA_IDS})
    session = Session("synth", LIDAR_HZ, lp, tuple(cams), scans, gt)
    return Scene(amass, joints_w, lidar_t, cam_t, cam_T, intr, session)


def write_result_dir(scene: Scene, out: Path, with_amass: tuple[int, ...] = TRACK_IDS,
                     camera_noise_m: float = 0.02, joint_noise_m: float = 0.01) -> Path:
    """The scene as a result folder; estimates are the truth plus seeded noise.

    The first camera frame of each camera is marked invalid, so that a reader must honour
    ``valid``.
    """
    rng = np.random.default_rng(1)
    est = scene.joints_w + rng.normal(scale=joint_noise_m, size=scene.joints_w.shape)
    trajs = {}
    for cid in CAMERA_IDS:
        wTc = scene.camera_wTc[cid].copy()
        wTc[:, :3, 3] += rng.normal(scale=camera_noise_m, size=(len(wTc), 3))
        valid = np.ones(len(wTc), dtype=bool)
        valid[0] = False
        trajs[cid] = CameraTrajectory(scene.camera_t_s[cid], wTc, valid)
    result = PipelineResult(
        mode="offline",
        joints=JointEstimates(scene.lidar_t_s, np.asarray(TRACK_IDS, dtype=np.int64), est),
        joints_newest=None, camera_trajectories=trajs, camera_states={},
        associations={cid: (Association(3, 7, 0.1, 1.0), Association(5, 8, 0.2, 0.9))
                      for cid in CAMERA_IDS},
        time_offsets_s=dict(TIME_OFFSETS_S), latency_ms=None, timings_s={"total": 0.0},
        graph_stats={}, smpl={t: _fit(scene, t) for t in with_amass} or None)
    return write_result(result, SimpleNamespace(name="synth"), out)


def _fit(scene: Scene, tid: int) -> SmplTrackFit:
    """A track's AMASS arrays as the pipeline's SMPL fit (over every LiDAR frame)."""
    a = scene.amass[tid]
    T = len(a["poses"])
    return SmplTrackFit(a["poses"].reshape(T, 24, 3), a["betas"], a["trans"],
                        float(a["mocap_framerate"]), str(a["model"]), np.arange(T),
                        scene.lidar_t_s[:T], np.zeros(T), str(a["gender"]))


def write_session_dir(scene: Scene, out: Path) -> Path:
    return write_session(scene.session, out)
