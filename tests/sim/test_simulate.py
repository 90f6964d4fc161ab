"""The simulator end to end: determinism, the written session, ground-truth consistency,
placement, visibility."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from freecap_graph.io.errors import InputError
from freecap_graph.io.session import read_session, write_session
from freecap_graph.sim.cameras import project_points, world_to_camera
from freecap_graph.sim.params import SyncGroupParams, load_scene_params
from freecap_graph.sim.scene import build_scene, min_separation_m
from freecap_graph.sim.simulate import run_simulation, simulate


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_same_seed_gives_the_same_bytes(tmp_path, body_model):
    params = load_scene_params("tiny")
    a = write_session(simulate(params, 7, model=body_model), tmp_path / "a")
    b = write_session(simulate(params, 7, model=body_model), tmp_path / "b")
    c = write_session(simulate(params, 8, model=body_model), tmp_path / "c")
    fa, fb, fc = _files(a), _files(b), _files(c)
    assert fa.keys() == fb.keys() and any(k.endswith(".npz") for k in fa)
    for k in fa:
        assert fa[k] == fb[k], k
    assert fa["lidar/people.npz"] != fc["lidar/people.npz"]


def test_written_session_reads_back(tmp_path, tiny_result):
    s = tiny_result.session
    r = read_session(write_session(s, tmp_path / "s"))
    np.testing.assert_array_equal(r.lidar_people.keypoints_w, s.lidar_people.keypoints_w)
    np.testing.assert_array_equal(r.scans.points_w, s.scans.points_w)
    np.testing.assert_array_equal(r.ground_truth.point_person_ids, s.ground_truth.point_person_ids)
    for a, b in zip(r.cameras, s.cameras):
        np.testing.assert_array_equal(a.people.keypoints_px, b.people.keypoints_px)
        np.testing.assert_array_equal(r.ground_truth.camera_wTc[a.camera_id],
                                      s.ground_truth.camera_wTc[b.camera_id])
    assert len(s.cameras) == 2 and len(s.ground_truth.person_ids) == 2


def test_ground_truth_is_the_body_model_at_lidar_times(tiny_result, body_model):
    gt = tiny_result.session.ground_truth
    for p, smpl in enumerate(gt.smpl):
        out = body_model.forward(smpl.theta, smpl.beta, smpl.trans, return_vertices=True)
        np.testing.assert_allclose(out.joints, gt.joints_w[p], atol=1e-9)
        low = np.asarray(out.vertices)[..., 2].min(-1)  # feet on the ground z = 0
        assert low.min() > -0.03 and np.median(low) < 0.05


def test_point_labels_match_the_people(tiny_result, body_model):
    s = tiny_result.session
    gt = s.ground_truth
    for f in range(s.scans.num_frames):
        a, b = s.scans.offsets[f], s.scans.offsets[f + 1]
        pts, pid, lab = s.scans.points_w[a:b], gt.point_person_ids[a:b], s.scans.labels[a:b]
        for p, smpl in enumerate(gt.smpl):
            mine = pts[pid == p].astype(np.float64)
            if len(mine) == 0:
                continue
            v = np.asarray(body_model.forward(smpl.theta[f:f + 1], smpl.beta, smpl.trans[f:f + 1],
                                              return_vertices=True).vertices[0])
            d = np.min(np.linalg.norm(mine[::4, None] - v[None], axis=-1), axis=1)
            assert np.median(d) < 0.05
            tracks = np.flatnonzero(gt.lidar_track_person == p)
            live = [t for t in tracks if s.lidar_people.present[t, f]]
            assert set(np.unique(lab[pid == p])) == set(live or [-1])
        false_tracks = set(np.flatnonzero(gt.lidar_track_person < 0).tolist())
        assert set(np.unique(lab[pid < 0]).tolist()) <= {-1} | false_tracks


def test_camera_keypoints_follow_the_true_person(tiny_result):
    s = tiny_result.session
    gt = s.ground_truth
    checked = {}
    for cam in s.cameras:
        truth = tiny_result.camera_truth[cam.camera_id]
        checked[cam.camera_id] = 0
        for m, p in enumerate(gt.camera_track_person[cam.camera_id]):
            kp = cam.people.keypoints_px[m]
            seen = kp[..., 2] > 0
            if p < 0 or not seen.any():
                continue
            err = [np.median(np.linalg.norm(kp[..., :2] - uv, axis=-1)[seen])
                   for uv in truth.view.uv_px]                       # against every person
            assert err[p] < 15.0
            # the check tells people apart: another person's truth is far off
            assert all(e > 15.0 for q, e in enumerate(err) if q != p), err
            checked[cam.camera_id] += 1
    # tiny: 2 people, each camera tracks both
    assert checked == {cam.camera_id: 2 for cam in s.cameras}


def test_camera_truth_projects_the_posed_model(tiny_result, body_model):
    cam = tiny_result.cameras[0]
    person = tiny_result.scene.people[0]
    k = len(cam.times_s) // 2
    th, tr = person.sample(cam.times_s[k:k + 1])
    coco = body_model.coco17(body_model.forward(th, person.beta, tr,
                                                return_vertices=True).vertices)[0]
    uv = project_points(world_to_camera(cam.wTc[k], coco), cam.intrinsics)
    np.testing.assert_allclose(uv, tiny_result.camera_truth[cam.camera_id].view.uv_px[0, k],
                               atol=1e-6)


def test_camera_clocks(tiny_result):
    for cam in tiny_result.cameras:
        np.testing.assert_allclose(np.diff(cam.timestamps_s), 1 / cam.rate_hz, atol=1e-12)
        np.testing.assert_allclose(cam.timestamps_s, (1 + cam.clock_drift_ppm * 1e-6)
                                   * cam.times_s + cam.time_offset_s, atol=1e-12)
        stream = tiny_result.session.camera(cam.camera_id)
        np.testing.assert_array_equal(stream.people.timestamps_s, cam.timestamps_s)


def test_people_keep_apart_and_groups_move_in_step(body_model):
    params = load_scene_params("humanm3_like").with_overrides(persons=12, frames=40)
    scene = build_scene(params, 5, body_model)
    assert len(scene.people) == 12
    assert min_separation_m(scene) >= params.people.min_separation_m
    group = [p for p in scene.people if p.group == 0]
    assert len(group) == 3
    for p in group[1:]:
        np.testing.assert_allclose(p.theta_w[:, 1:], group[0].theta_w[:, 1:], atol=1e-12)
    speeds = [np.linalg.norm(np.diff(p.pelvis_w[:, :2], axis=0), axis=1).mean() * 30
              for p in scene.people]
    assert max(speeds) > 0.8  # someone walks or runs


def test_long_session_places_walks_in_continuous_segments(body_model):
    # 150 s: longer than a whole-path placement can manage for crowds (a 10-minute,
    # 10-person session used to fail); walks are placed in 10 s segments end to end
    params = load_scene_params("humanm3_like").with_overrides(persons=6, frames=1500)
    scene = build_scene(params, 2, body_model)
    assert len(scene.people) == 6
    assert min_separation_m(scene) >= params.people.min_separation_m
    half = np.asarray(params.people.area_size_m) / 2 + 1.0
    for p in scene.people:
        xy = p.pelvis_w[:, :2]
        assert np.all(np.abs(xy - params.people.area_center_m) <= half)
        # no jumps at segment joins: under 15 m/s between 30 Hz frames
        assert np.linalg.norm(np.diff(xy, axis=0), axis=1).max() < 0.5
    moved = [np.linalg.norm(np.diff(p.pelvis_w[:, :2], axis=0), axis=1).sum() for p in scene.people]
    assert max(moved) > 100.0  # someone walked for the whole session


def test_too_many_people_for_the_area_is_a_clear_error(body_model):
    params = load_scene_params("tiny")
    params = replace(params, people=replace(params.people, count=12, area_size_m=(2.0, 2.0),
                                            placement_attempts=64))
    with pytest.raises(InputError, match="people.count"):
        build_scene(params, 0, body_model)


def test_cameras_see_people_the_lidar_misses(body_model):
    params = load_scene_params("tiny")
    params = replace(params, lidar=replace(params.lidar, max_range_m=4.5),
                     people=replace(params.people, count=3, area_center_m=(7.0, 0.0)))
    r = run_simulation(params, 2, model=body_model)
    assert sum(r.stats.camera_only_detections.values()) > 0


def test_a_camera_sees_only_some_people(stats_result):
    fr = list(stats_result.stats.people_per_frame_frac.values())
    assert all(0.0 < f < 1.0 for f in fr), fr


def test_sync_group_in_a_custom_scene(body_model):
    params = load_scene_params("tiny")
    params = replace(params, people=replace(params.people, count=2, sync_groups=(
        SyncGroupParams(2, "jump", 1.0),)))
    r = run_simulation(params, 0, model=body_model)
    a, b = r.session.ground_truth.smpl
    np.testing.assert_allclose(a.theta[:, 1:], b.theta[:, 1:], atol=1e-12)
    assert not np.allclose(a.beta, b.beta)


@pytest.mark.parametrize("mode", ["all", "none"])
def test_save_points_modes(tmp_path, body_model, tiny_result, mode):
    params = load_scene_params("tiny").with_overrides(frames=3)
    params = replace(params, lidar=replace(params.lidar, save_points=mode))
    s = simulate(params, 0, model=body_model)
    r = read_session(write_session(s, tmp_path / mode))
    if mode == "none":
        assert r.scans is None and r.ground_truth.point_person_ids is None
        return
    persons = tiny_result.session.scans
    per_frame_all = len(r.scans.points_w) / 3
    per_frame_persons = len(persons.points_w) / persons.num_frames
    assert per_frame_all > 10 * per_frame_persons  # every ground return is kept
    ground = r.ground_truth.point_person_ids < 0
    assert np.median(np.abs(r.scans.points_w[ground, 2])) < 0.05


def test_slerp_matches_scipy_and_quaternion_helpers_round_trip():
    from scipy.spatial.transform import Rotation, Slerp

    from freecap_graph.sim.scene import (
        quat_mul,
        quat_to_rotvec,
        rotvec_to_quat,
        slerp_rotvec,
    )

    rng = np.random.default_rng(0)
    t = np.arange(10) / 10.0
    rv = rng.normal(size=(10, 3))
    q = np.linspace(0.0, 0.9, 37)
    ref = Slerp(t, Rotation.from_rotvec(rv))(q).as_matrix()
    np.testing.assert_allclose(Rotation.from_rotvec(slerp_rotvec(t, rv, q)).as_matrix(), ref,
                               atol=1e-12)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    np.testing.assert_allclose(
        Rotation.from_rotvec(quat_to_rotvec(quat_mul(rotvec_to_quat(a), rotvec_to_quat(b))))
        .as_matrix(), (Rotation.from_rotvec(a) * Rotation.from_rotvec(b)).as_matrix(),
        atol=1e-12)


def test_fast_posing_equals_the_body_model(body_model):
    from freecap_graph.sim.posing import Poser

    rng = np.random.default_rng(3)
    theta = rng.normal(scale=0.4, size=(6, 24, 3))
    beta, trans = rng.normal(size=10), rng.normal(size=(6, 3))
    poser = Poser(body_model)
    assert poser.exact_lbs
    ref = body_model.forward(theta, beta, trans, return_vertices=True)
    np.testing.assert_allclose(poser.vertices(theta, beta, trans), ref.vertices, atol=1e-10)
    np.testing.assert_allclose(poser.coco17(theta, beta, trans),
                               body_model.coco17(ref.vertices), atol=1e-10)


def test_windows_cut_the_same_session_with_global_track_ids(body_model):
    import dataclasses

    from freecap_graph.sim.simulate import simulate_windows

    params = load_scene_params("humanm3_like").with_overrides(persons=4, cameras=2, frames=120)
    params = dataclasses.replace(params, lidar=dataclasses.replace(params.lidar,
                                                                   save_points="none"))
    full = run_simulation(params, 6, model=body_model).session
    wins = list(simulate_windows(params, 6, 5.0, 1.0, model=body_model))
    # 12 s in 5 s windows every 4 s: frames 0-49, 40-89, 80-119
    assert [len(w.lidar_people.timestamps_s) for w in wins] == [50, 50, 40]
    lp = full.lidar_people
    for w, f0 in zip(wins, (0, 40, 80)):
        wl = w.lidar_people
        f1 = f0 + len(wl.timestamps_s)
        np.testing.assert_array_equal(wl.timestamps_s, lp.timestamps_s[f0:f1])
        # every track seen in the window, with its global id and the same values
        seen = np.isfinite(lp.keypoints_w[:, f0:f1]).any((1, 2, 3))
        np.testing.assert_array_equal(wl.track_ids, lp.track_ids[seen])
        np.testing.assert_array_equal(wl.keypoints_w, lp.keypoints_w[seen, f0:f1])
        np.testing.assert_array_equal(w.ground_truth.lidar_track_person,
                                      full.ground_truth.lidar_track_person[seen])
        np.testing.assert_array_equal(w.ground_truth.joints_w,
                                      full.ground_truth.joints_w[:, f0:f1])
        for wc, fc in zip(w.cameras, full.cameras):
            t = wc.people.timestamps_s
            a = int(np.searchsorted(fc.people.timestamps_s, t[0]))
            cols = slice(a, a + len(t))
            np.testing.assert_array_equal(t, fc.people.timestamps_s[cols])
            pos = np.searchsorted(fc.people.track_ids, wc.people.track_ids)
            np.testing.assert_array_equal(wc.people.keypoints_px,
                                          fc.people.keypoints_px[pos, cols])
            # no camera track with keypoints in the window is missing
            has = (fc.people.keypoints_px[:, cols, :, 2] > 0).any((1, 2))
            assert set(fc.people.track_ids[has]) <= set(wc.people.track_ids)
    with pytest.raises(InputError, match="save_points"):
        next(simulate_windows(load_scene_params("tiny"), 0, 5.0, 1.0, model=body_model))
