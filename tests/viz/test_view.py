"""``freecap view``: the rerun recording read back with rerun's reader, PNG sizes and content,
and the geometry behind the overlays (projection, interpolation, error series)."""

from __future__ import annotations

import cv2
import matplotlib.image as mpimg
import numpy as np
import pytest

from freecap_graph.body.model import load_body_model
from freecap_graph.cli.main import main
from freecap_graph.core.skeleton import COCO17
from freecap_graph.export.result import read_result
from freecap_graph.viz.figures import (
    pixel_figure,
    reprojection_figure,
    save_png,
    topdown_figure,
)
from freecap_graph.viz.geometry import (
    camera_error_series,
    interpolate_joints,
    joint_error_series,
    reprojection_frame,
)
from freecap_graph.viz.view import choose_frames
from tests.export.synth import (
    CAMERA_IDS,
    IMAGE_H_PX,
    IMAGE_W_PX,
    TIME_OFFSETS_S,
    TRACK_IDS,
    make_scene,
    write_result_dir,
    write_session_dir,
)

RENDERED_FRAME = 5
RED = (0, 0, 255)  # BGR


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return make_scene(load_body_model("anny24"), tmp_path_factory.mktemp("clips"))


@pytest.fixture(scope="module")
def dirs(scene, tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    res = write_result_dir(scene, root / "res")
    sess = write_session_dir(scene, root / "sess")
    frames = sess / "cameras" / "cam0" / "frames"
    frames.mkdir(parents=True)
    img = np.zeros((IMAGE_H_PX, IMAGE_W_PX, 3), np.uint8)
    img[:] = RED
    cv2.imwrite(str(frames / f"{RENDERED_FRAME:06d}.png"), img)
    out = root / "out"
    rc = main(["-q", "view", str(res), "--session", str(sess), "--out", str(out)])
    assert rc == 0
    return res, sess, out


def _rows_by_entity(path):
    """entity path -> list of record batches (rerun's own reader), or None without one."""
    try:
        from rerun.chunk import RrdReader
    except ImportError:
        return None
    out: dict[str, list] = {}
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def test_recording_is_read_back_by_rerun(dirs, scene):
    res, _, out = dirs
    rrd = out / "recording.rrd"
    data = rrd.read_bytes()
    assert data[:4] == b"RRF2" and len(data) > 10_000
    rows = _rows_by_entity(rrd)
    if rows is None:  # rerun-sdk without a reader: header and size checked above
        pytest.skip("this rerun-sdk has no RrdReader")
    result = read_result(res)
    n = lambda e: sum(b.num_rows for b in rows[e])
    for tid in TRACK_IDS:
        assert n(f"/world/people/track_{tid}/skeleton") == scene.joints_w.shape[1]
        assert n(f"/world/people/track_{tid}/joints") == scene.joints_w.shape[1]
    assert n("/world/lidar/points") == scene.session.scans.num_frames
    for cam in result.cameras:
        base = f"/world/cameras/{cam.camera_id}"
        assert n(base) == cam.trajectory.valid.sum()
        got = np.concatenate([np.array(b.column("Transform3D:translation").to_pylist())
                              .reshape(-1, 3) for b in rows[base]])
        t = np.concatenate([np.array(b.column("time").cast("int64").to_pylist())
                            for b in rows[base]]) / 1e9
        order = np.argsort(t)
        np.testing.assert_allclose(got[order], cam.trajectory.wTc[cam.trajectory.valid, :3, 3],
                                   atol=1e-5)
        np.testing.assert_allclose(t[order], cam.lidar_times_s[cam.trajectory.valid], atol=1e-6)
        pin = rows[f"{base}/image"][0]
        res_px = np.ravel(pin.column("Pinhole:resolution").to_pylist())
        assert res_px.tolist() == [IMAGE_W_PX, IMAGE_H_PX]
        for m in (7, 8):
            assert n(f"{base}/image/keypoints/track_{m}") > 0
        for tid in TRACK_IDS:
            assert n(f"{base}/image/projected/track_{tid}") > 0
    assert "/world/cameras/cam0/image/rgb" in rows
    assert "/world/ground_truth/person_0" in rows


def test_pngs_have_their_pixel_sizes_and_content(dirs):
    _, _, out = dirs
    top = mpimg.imread(out / "topdown.png")
    assert top.shape[:2] == (1000, 1000) and top[..., :3].std() > 0.01
    err = mpimg.imread(out / "errors.png")
    assert err.shape[:2] == (900, 1200) and err[..., :3].std() > 0.01
    for cid in CAMERA_IDS:
        reps = sorted(out.glob(f"reprojection_{cid}_*.png"))
        assert len(reps) == 3
        for r in reps:
            img = mpimg.imread(r)
            assert img.shape[:2] == (IMAGE_H_PX, IMAGE_W_PX)
    # the rendered frame is the background of its figure; others are on a white canvas
    rendered = mpimg.imread(out / f"reprojection_cam0_{RENDERED_FRAME:06d}.png")[..., :3]
    np.testing.assert_allclose(rendered[-3, -3], [1.0, 0.0, 0.0], atol=0.02)
    blank = mpimg.imread(min(out.glob("reprojection_cam1_*.png")))[..., :3]
    np.testing.assert_allclose(blank[IMAGE_H_PX // 2, 5], [1.0, 1.0, 1.0], atol=0.02)
    assert blank.std() > 0.01  # something is drawn


def test_without_session_only_recording_and_topdown(dirs, tmp_path, capsys):
    res, _, _ = dirs
    rc = main(["-q", "view", str(res), "--out", str(tmp_path)])
    assert rc == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["recording.rrd", "topdown.png"]
    printed = capsys.readouterr().out.splitlines()
    for cid in CAMERA_IDS:  # one path check line per camera, after the files
        line = next(x for x in printed if x.startswith(f"{cid}: path "))
        assert "m/s, height " in line and line.endswith("; plausible")


def test_view_of_an_incomplete_result_exits_2(tmp_path, capsys):
    assert main(["-q", "view", str(tmp_path)]) == 2
    assert "result.json" in capsys.readouterr().err


def test_true_poses_reproject_onto_the_keypoints(scene):
    """Keypoints were made by projecting the true joints: the overlay residual is ~0."""
    cam = scene.session.cameras[0]
    f = 10
    t = scene.camera_t_s[cam.camera_id][f] + TIME_OFFSETS_S[cam.camera_id]
    joints = np.stack([interpolate_joints(scene.lidar_t_s, scene.joints_w[p],
                                          np.ones(len(scene.lidar_t_s), bool), [t])[0]
                       for p in range(len(TRACK_IDS))])
    fr = reprojection_frame(cam.camera_id, f, t, scene.camera_wTc[cam.camera_id][f],
                            cam.intrinsics, cam.people.track_ids, cam.people.keypoints_px[:, f],
                            COCO17, np.asarray(TRACK_IDS), joints, ((3, 7), (5, 8)))
    assert set(fr.residual_px) == {3, 5}
    assert max(fr.residual_px.values()) < 1e-6
    # a wrong pairing is far off
    wrong = reprojection_frame(cam.camera_id, f, t, scene.camera_wTc[cam.camera_id][f],
                               cam.intrinsics, cam.people.track_ids,
                               cam.people.keypoints_px[:, f], COCO17, np.asarray(TRACK_IDS),
                               joints, ((3, 8),))
    assert wrong.residual_px[3] > 10.0


def test_error_series_are_zero_for_the_truth(scene):
    gt = scene.session.ground_truth
    lp = scene.session.lidar_people
    s = joint_error_series(5, scene.lidar_t_s, scene.joints_w[1], lp.track_ids, lp.timestamps_s,
                           gt, 10.0)
    assert s.person_id == 1 and np.nanmax(s.mpjpe_m) < 1e-12
    assert joint_error_series(99, scene.lidar_t_s, scene.joints_w[1], lp.track_ids,
                              lp.timestamps_s, gt, 10.0) is None
    wTc = scene.camera_wTc["cam1"].copy()
    wTc[3, :3, 3] += [0.3, 0.4, 0.0]
    valid = np.ones(len(wTc), bool)
    valid[0] = False
    c = camera_error_series("cam1", wTc, valid, gt)
    assert np.isnan(c.trans_err_m[0]) and c.trans_err_m[3] == pytest.approx(0.5)
    assert np.nanmax(np.delete(c.trans_err_m, 3)) < 1e-12 and np.nanmax(c.rot_err_deg) < 1e-6


def test_interpolate_joints_handles_gaps_and_range():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    J = np.arange(4, dtype=float)[:, None, None] * np.ones((4, 2, 3))
    valid = np.array([True, True, False, True])
    got = interpolate_joints(t, J, valid, [-0.1, 0.0, 0.25, 1.0, 1.5, 2.5, 3.0, 3.1])
    np.testing.assert_allclose(got[[1, 2, 3, 6], 0, 0], [0.0, 0.25, 1.0, 3.0])
    assert np.isnan(got[[0, 4, 5, 7]]).all()


def test_pixel_figure_sizes_are_exact(tmp_path):
    for w, h in ((321, 123), (1280, 720), (97, 1001)):
        fig = pixel_figure(w, h)
        fig.add_axes([0, 0, 1, 1]).plot([0, 1], [0, 1])
        img = mpimg.imread(save_png(fig, tmp_path / f"{w}x{h}.png"))
        assert img.shape[:2] == (h, w)


def test_choose_frames_prefers_rendered_and_valid():
    valid = np.array([False] + [True] * 9)
    assert choose_frames(valid, {0, 4}, 3) == [1, 4, 9]
    assert choose_frames(np.zeros(5, bool), set(), 3) == []


def _frame(scene, pairs, keypoints_px=None):
    cam = scene.session.cameras[0]
    f = 10
    t = scene.camera_t_s[cam.camera_id][f] + TIME_OFFSETS_S[cam.camera_id]
    joints = np.stack([interpolate_joints(scene.lidar_t_s, scene.joints_w[p],
                                          np.ones(len(scene.lidar_t_s), bool), [t])[0]
                       for p in range(len(TRACK_IDS))])
    kp = cam.people.keypoints_px[:, f] if keypoints_px is None else keypoints_px
    return cam, reprojection_frame(cam.camera_id, f, t, scene.camera_wTc[cam.camera_id][f],
                                   cam.intrinsics, cam.people.track_ids, kp, COCO17,
                                   np.asarray(TRACK_IDS), joints, pairs)


def test_residual_pools_every_camera_track_of_a_lidar_track(scene):
    """A LiDAR track paired with two camera tracks, only one detected in this frame: the
    residual comes from the detected one (not NaN because the other is absent)."""
    cam, _ = _frame(scene, ())
    kp = cam.people.keypoints_px[:, 10].copy()
    kp[1, :, 2] = 0.0  # camera track 8 not detected here
    _, fr = _frame(scene, ((3, 7), (3, 8)), kp)
    assert fr.residual_px[3] < 1e-6
    _, gone = _frame(scene, ((3, 8),), kp)
    assert np.isnan(gone.residual_px[3])


def test_reprojection_figure_draws_a_bgr_video_frame(scene, tmp_path):
    cam, fr = _frame(scene, ((3, 7), (5, 8)))
    w, h = cam.intrinsics.width_px, cam.intrinsics.height_px
    blue_bgr = np.zeros((h // 2, w // 2, 3), np.uint8)  # another size: resized
    blue_bgr[..., 0] = 255
    fig = reprojection_figure(fr, COCO17, w, h, frame_bgr=blue_bgr)
    img = mpimg.imread(save_png(fig, tmp_path / "bgr.png"))[..., :3]
    assert img.shape[:2] == (h, w)
    np.testing.assert_allclose(img[-3, -3], [0.0, 0.0, 1.0], atol=0.02)  # RGB blue
    with pytest.raises(ValueError, match="not both"):
        reprojection_figure(fr, COCO17, w, h, np.zeros((h, w, 3)), frame_bgr=blue_bgr)
    with pytest.raises(ValueError, match=r"\(h, w, 3\)"):
        reprojection_figure(fr, COCO17, w, h, frame_bgr=np.zeros((h, w)))


def _red_px(path) -> int:
    img = mpimg.imread(path)[..., :3]
    return int(((img[..., 0] > 0.55) & (img[..., 1] < 0.2) & (img[..., 2] < 0.3)).sum())


def test_topdown_draws_camera_notes_and_warnings_in_red(tmp_path):
    T = np.tile(np.eye(4), (4, 1, 1))
    T[:, 0, 3] = np.arange(4.0)
    cams = [("cam0", T)]
    people = [(0, np.stack([np.arange(4.0), np.ones(4), np.zeros(4)], -1))]
    ok = save_png(topdown_figure(people, cams, camera_notes=[("cam0: fine", False)]),
                  tmp_path / "ok.png")
    bad = save_png(topdown_figure(people, cams, camera_notes=[("cam0: IMPLAUSIBLE x", True)]),
                   tmp_path / "bad.png")
    assert mpimg.imread(bad).shape[:2] == (1000, 1000)
    assert _red_px(ok) == 0 and _red_px(bad) > 20
