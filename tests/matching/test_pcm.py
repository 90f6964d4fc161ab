"""PCM end to end on small synthetic scenes (no simulator): matching, poses, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from freecap_graph.core.skeleton import COCO17, SMPL24
from freecap_graph.core.types import CameraPeople, LidarPeople
from freecap_graph.matching.params import OptMatchParams, PcmParams
from freecap_graph.matching.pcm import PcmStatus, run_pcm
from tests.matching.synth import make_scene

# Unit tests run without the body model's pose term (the body model is tested with it in
# test_bodypose.py); everything else is the shipped configuration.
PARAMS = PcmParams(optmatch=OptMatchParams(lambda0=0.0))


def _with_people(scene, **changes):
    return dataclasses.replace(scene.camera, people=dataclasses.replace(scene.camera.people,
                                                                        **changes))


def _pose_errors(result, scene):
    v = result.trajectory.valid
    est, gt = result.trajectory.wTc[v], scene.wTc[v]
    dt = np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)
    M = np.einsum("fji,fjk->fik", est[:, :3, :3], gt[:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(M, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    return dt, ang


@pytest.mark.parametrize("seed", [0, 1])
def test_noise_free_scene_is_matched_and_posed(seed):
    sc = make_scene(5, 3.0, seed)
    r = run_pcm(sc.lidar, sc.camera, PARAMS)
    assert r.status is PcmStatus.OK
    assert r.pairs() == sc.gt_pairs
    assert r.trajectory.valid.all()
    dt, ang = _pose_errors(r, sc)
    # residual error comes only from interpolating LiDAR joints to camera time
    assert np.max(dt) < 0.01 and np.max(ang) < 0.2
    assert np.nanmax(r.reproj_rms_px) < 1.0
    assert all(0 <= a.cost < 0.01 and a.confidence == 1.0 for a in r.associations)


def test_people_seen_by_one_sensor_stay_unmatched():
    sc = make_scene(4, 3.0, 4, camera_only=1, lidar_only=2)
    r = run_pcm(sc.lidar, sc.camera, PARAMS)
    assert r.pairs() == sc.gt_pairs
    matched_l = {a.lidar_track for a in r.associations}
    matched_c = {a.camera_track for a in r.associations}
    assert len(matched_l) == 4 and len(matched_c) == 4
    assert set(sc.lidar.track_ids.tolist()) - matched_l == {105, 106}


def test_synchronised_body_poses_are_resolved_by_keypoints():
    """Every person has the same body-pose sequence: pose similarity cannot tell them apart,
    so the gate must reject C_init and OptMatch decide from the keypoints."""
    sc = make_scene(5, 4.0, 5, sync_body_pose=True, noise_px=1.0, lidar_noise_m=0.01)
    r = run_pcm(sc.lidar, sc.camera, PARAMS)
    assert r.diagnostics.path == "optmatch"
    assert r.pairs() == sc.gt_pairs
    assert r.diagnostics.optmatch_frames > 0
    assert r.trajectory.valid.mean() > 0.95


def test_noisy_scene_pose_within_bounds():
    sc = make_scene(6, 3.0, 6, noise_px=2.0, lidar_noise_m=0.02)
    r = run_pcm(sc.lidar, sc.camera, PARAMS)
    assert r.pairs() == sc.gt_pairs
    dt, ang = _pose_errors(r, sc)
    assert np.median(dt) < 0.10 and np.median(ang) < 1.0
    assert r.trajectory.valid.mean() > 0.95


def _mirror_body_pose(bp: np.ndarray) -> np.ndarray:
    """Body pose of the left/right mirror image: swap sides, negate y and z of each
    axis-angle (reflection x -> -x of the SMPL canonical frame)."""
    perm = SMPL24.flip_permutation()[1:] - 1
    out = bp[..., perm, :].copy()
    out[..., 1:] *= -1
    return out


def test_left_right_symmetric_case_is_resolved_by_keypoints():
    """Two people whose body poses are mirror images; the camera's body-pose front-end
    confuses left and right, so each camera person's pose matches the *other* LiDAR person.
    Pose similarity alone swaps them; the keypoints (where the people are) do not."""
    sc = make_scene(2, 4.0, 7, noise_px=1.0)
    lp, cp = sc.lidar, sc.camera.people
    rng = np.random.default_rng(0)
    t_l, t_c = lp.timestamps_s, cp.timestamps_s
    base = rng.uniform(-0.6, 0.6, (23, 3))
    wob = lambda t: base[None] + 0.2 * np.sin(2 * np.pi * 0.5 * t)[:, None, None]
    q_l, q_c = wob(t_l), wob(t_c)
    bp_l = np.stack([q_l, _mirror_body_pose(q_l)])          # LiDAR: A = q, B = mirror(q)
    lid_order = {int(v): k for k, v in enumerate(lp.track_ids)}
    bp_c = np.empty_like(cp.body_pose)
    for a, c in sc.gt_pairs:                                  # camera: left/right confused
        k_l = lid_order[a]
        m = int(np.flatnonzero(cp.track_ids == c)[0])
        bp_c[m] = _mirror_body_pose(q_c) if k_l == 0 else q_c
    lidar = dataclasses.replace(lp, body_pose=bp_l)
    camera = _with_people(sc, body_pose=bp_c)
    r = run_pcm(lidar, camera, PARAMS)
    swapped = {(a, c) for a, c in r.diagnostics.c_init}
    assert swapped and swapped.isdisjoint(sc.gt_pairs)       # P & T alone is wrong
    assert r.diagnostics.path == "optmatch"
    assert r.pairs() == sc.gt_pairs                          # keypoints resolve it


def test_mirrored_2d_keypoints_are_tried():
    sc = make_scene(4, 3.0, 8)
    kp = sc.camera.people.keypoints_px.copy()
    kp[0] = kp[0][:, COCO17.flip_permutation()]              # detector swapped left/right
    camera = _with_people(sc, keypoints_px=kp)
    r = run_pcm(sc.lidar, camera, PARAMS)
    assert r.pairs() == sc.gt_pairs
    assert r.trajectory.valid.all() and np.nanmax(r.reproj_rms_px) < 1.0
    no_flip = dataclasses.replace(PARAMS, keypoints=dataclasses.replace(PARAMS.keypoints,
                                                                        try_flip=False))
    r2 = run_pcm(sc.lidar, camera, no_flip)
    cam0 = int(sc.camera.people.track_ids[0])
    cost = {a.camera_track: a.cost for a in r.associations}
    cost2 = {a.camera_track: a.cost for a in r2.associations}
    assert cost[cam0] < 0.01                                 # mirrored back: fits exactly
    assert cam0 not in cost2 or cost2[cam0] > 0.05           # as detected: it does not
    assert np.nanmedian(r2.reproj_rms_px) > 3 * np.nanmedian(r.reproj_rms_px)


# --- bad input ------------------------------------------------------------------------

def test_camera_without_people():
    sc = make_scene(3, 2.0, 9)
    kp = sc.camera.people.keypoints_px.copy()
    kp[..., :2] = np.nan
    kp[..., 2] = 0.0
    r = run_pcm(sc.lidar, _with_people(sc, keypoints_px=kp), PARAMS)
    assert r.status is PcmStatus.NO_CAMERA_PEOPLE
    assert r.associations == () and not r.trajectory.valid.any()
    assert np.isnan(r.trajectory.wTc).all() and np.isnan(r.reproj_rms_px).all()
    F = len(sc.camera.people.timestamps_s)
    empty = CameraPeople(sc.camera.people.timestamps_s, np.zeros(0, np.int64),
                         np.zeros((0, F, 17, 3)), "coco17", np.zeros((0, F, 23, 3)))
    r = run_pcm(sc.lidar, dataclasses.replace(sc.camera, people=empty), PARAMS)
    assert r.status is PcmStatus.NO_CAMERA_PEOPLE and r.trajectory.wTc.shape == (F, 4, 4)


def test_no_lidar_people_and_no_frames():
    sc = make_scene(3, 2.0, 10)
    F = len(sc.lidar.timestamps_s)
    none = LidarPeople(sc.lidar.timestamps_s, np.zeros(0, np.int64), np.zeros((0, F, 24, 3)),
                       np.zeros((0, F, 24)), np.zeros((0, F, 23, 3)), np.zeros((0, F), np.int64))
    r = run_pcm(none, sc.camera, PARAMS)
    assert r.status is PcmStatus.NO_LIDAR_PEOPLE and r.associations == ()
    M = len(sc.camera.people.track_ids)
    r = run_pcm(sc.lidar, _with_people(sc, timestamps_s=np.zeros(0),
                                       keypoints_px=np.zeros((M, 0, 17, 3)),
                                       body_pose=np.zeros((M, 0, 23, 3))), PARAMS)
    assert r.status is PcmStatus.NO_FRAMES and len(r.trajectory.timestamps_s) == 0


def test_nan_keypoints_and_zero_confidence_frames_degrade_gracefully():
    sc = make_scene(4, 3.0, 11)
    kp = sc.camera.people.keypoints_px.copy()
    kp[:, 10:30, :, :2] = np.nan                # NaN keypoints
    kp[:, 40:60, :, 2] = 0.0                    # frames with zero confidence
    kp[1, 62:70, 5:, 0] = np.nan                # a partly NaN person
    r = run_pcm(sc.lidar, _with_people(sc, keypoints_px=kp), PARAMS)
    assert r.status is PcmStatus.OK and r.pairs() == sc.gt_pairs
    v = r.trajectory.valid
    assert not v[10:30].any() and not v[40:60].any()
    assert np.isnan(r.trajectory.wTc[10:30]).all() and np.isnan(r.reproj_rms_px[40:60]).all()
    assert v[:10].all() and v[60:].all()


def test_missing_body_poses_fall_back_to_keypoints():
    sc = make_scene(4, 3.0, 12)
    camera = _with_people(sc, body_pose=np.full_like(sc.camera.people.body_pose, np.nan))
    r = run_pcm(sc.lidar, camera, PARAMS)
    assert np.isnan(r.diagnostics.similarity).all() and r.diagnostics.c_init == ()
    assert r.diagnostics.path == "optmatch" and r.pairs() == sc.gt_pairs


def test_lidar_gap_interpolates_and_invalidates():
    sc = make_scene(3, 3.0, 13)
    kw = sc.lidar.keypoints_w.copy()
    kw[:, 10:20] = np.nan                       # 1 s without LiDAR keypoints
    r = run_pcm(dataclasses.replace(sc.lidar, keypoints_w=kw), sc.camera, PARAMS)
    assert r.pairs() == sc.gt_pairs
    t = r.trajectory.timestamps_s
    gap = (t > 1.0 + 0.07) & (t < 1.9 - 0.07)
    assert not r.trajectory.valid[gap].any()
    assert r.trajectory.valid[t < 0.9].all()


def test_cameras_matched_in_forked_children_equal_matched_in_turn():
    from freecap_graph.core.forked import can_fork, fork_map
    from freecap_graph.matching.pcm import run_pcm_session
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    if not can_fork():
        pytest.skip("needs os.fork")
    session = simulate(load_scene_params("tiny").with_overrides(frames=20), 3)
    assert len(session.cameras) == 2
    serial = run_pcm_session(session)
    forked = run_pcm_session(session, map_fn=fork_map(2))
    assert list(forked) == list(serial)
    for cid, r in serial.items():
        assert forked[cid].associations == r.associations and r.associations
        np.testing.assert_array_equal(forked[cid].trajectory.wTc, r.trajectory.wTc)
        assert forked[cid].time_offset_s == r.time_offset_s
