"""The learned camera-side lifter: normalisation, network, checkpoints, shipped net."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from freecap_graph.body.model import load_body_model
from freecap_graph.core.plugins import CheckpointError
from freecap_graph.core.rotations import axis_angle_to_matrix
from freecap_graph.core.types import CameraPeople
from freecap_graph.frontend.camera_lifter import default_checkpoint_path, lift_camera_people
from freecap_graph.sim.params import load_scene_params
from learned.lifter.checkpoint import load_checkpoint, save_checkpoint
from learned.lifter.data import (
    MIN_KEYPOINTS,
    normalise_keypoints,
    present_runs,
    simulate_camera_tracks,
    tracks_to_runs,
)
from learned.lifter.infer import BodyPoseLifter
from learned.lifter.net import LifterNet, NetConfig, fk_joints

RNG = np.random.default_rng(3)


def _kp(T=5):
    kp = np.zeros((T, 17, 3))
    kp[..., :2] = RNG.uniform(100, 300, (T, 17, 2))
    kp[..., 2] = RNG.uniform(0.3, 1.0, (T, 17))
    return kp


def test_normalisation_removes_image_position_and_scale():
    kp = _kp()
    f, present = normalise_keypoints(kp)
    moved = kp.copy()
    moved[..., :2] = kp[..., :2] * 2.5 + np.array([400.0, -80.0])
    f2, _ = normalise_keypoints(moved)
    assert present.all() and f.shape == (5, 51) and f.dtype == np.float32
    np.testing.assert_allclose(f2, f, atol=1e-5)
    xy = f.reshape(5, 17, 3)[..., :2]
    assert np.abs(xy).max() <= 0.5 + 1e-6  # the larger box side spans [-0.5, 0.5]
    np.testing.assert_allclose(np.abs(xy).max((1, 2)), 0.5, atol=1e-6)


def test_hidden_keypoints_are_zero_and_sparse_frames_absent():
    kp = _kp(3)
    kp[0, 5:, 2] = 0.0  # 5 seen
    kp[1, :, :2] = np.nan
    kp[1, :MIN_KEYPOINTS - 1, :2] = 150.0  # too few seen
    kp[2, 3] = np.nan
    f, present = normalise_keypoints(kp)
    assert present.tolist() == [True, False, True]
    k = f.reshape(3, 17, 3)
    assert np.all(k[0, 5:] == 0) and np.all(k[1] == 0) and np.all(k[2, 3] == 0)
    assert np.isfinite(f).all()
    with pytest.raises(ValueError, match="17"):
        normalise_keypoints(np.zeros((4, 33, 3)))


def test_present_runs_bridge_short_gaps():
    p = np.array([1, 1, 0, 0, 1, 0, 0, 0, 0, 1, 1], bool)
    assert present_runs(p) == [(0, 2), (4, 5), (9, 11)]
    assert present_runs(p, max_gap=2) == [(0, 5), (9, 11)]
    assert present_runs(p, max_gap=4) == [(0, 11)]
    assert present_runs(np.zeros(4, bool), 3) == []


def test_network_gives_rotations_for_any_length_and_fk_matches_the_model():
    net = LifterNet(NetConfig(hidden=32)).eval()
    for T in (1, 7, 90):
        R = net(torch.randn(2, T, 51))
        assert R.shape == (2, T, 23, 3, 3)
        eye = R @ R.transpose(-1, -2)
        assert torch.allclose(eye, torch.eye(3).expand_as(eye), atol=1e-5)
        assert torch.allclose(torch.linalg.det(R), torch.ones(2, T, 23), atol=1e-5)
    model = load_body_model("anny24")
    theta = RNG.normal(0, 0.4, (4, 24, 3))
    theta[:, 0] = 0.0
    want = model.forward(theta, np.zeros(10), np.zeros((4, 3)), return_vertices=False).joints
    got = fk_joints(torch.tensor(axis_angle_to_matrix(theta[:, 1:])),
                    torch.tensor(model.rest_joints(np.zeros(10))), torch.tensor(model.parents))
    np.testing.assert_allclose(got.numpy(), want, atol=1e-6)


def test_checkpoint_round_trip_and_refusals(tmp_path):
    model = load_body_model("anny24")
    net = LifterNet(NetConfig(hidden=16, dilations=(1, 3))).eval()
    path = tmp_path / "l.safetensors"
    save_checkpoint(path, net, model, {"note": "test"}, window=27)
    back, meta = load_checkpoint(path)
    x = torch.randn(1, 20, 51)
    with torch.no_grad():
        assert torch.allclose(back(x), net(x))
    assert meta["training"] == {"note": "test"} and tuple(meta["net"]["dilations"]) == (1, 3)
    from freecap_graph.frontend.lidar.learned import default_checkpoint_path as lidar_ckpt

    with pytest.raises(CheckpointError, match="not a lifter checkpoint"):
        load_checkpoint(lidar_ckpt())
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.safetensors")
    # metadata that promises another architecture than the tensors hold
    from learned.checkpoint_io import read_metadata, save_net

    meta = read_metadata(path)
    meta["net"] = meta["net"].replace('"hidden": 16', '"hidden": 24')
    bad = tmp_path / "bad.safetensors"
    save_net(bad, net, meta)
    with pytest.raises(CheckpointError, match="do not fit"):
        load_checkpoint(bad)


@pytest.fixture(scope="module")
def held_out_tracks():
    params = load_scene_params("tiny").with_overrides(frames=60)
    return simulate_camera_tracks(params, 11)


def test_shipped_lifter_beats_the_mean_pose_on_a_held_out_scene(held_out_tracks):
    path = default_checkpoint_path()
    assert path is not None and path.is_file(), "the shipped lifter checkpoint is missing"
    lifter = BodyPoseLifter.load(path)
    model = load_body_model("anny24")
    from freecap_graph.core.rotations import matrix_to_axis_angle
    from learned.lifter.net import rot6d_to_matrix

    mean_bp = matrix_to_axis_angle(
        rot6d_to_matrix(lifter.net.mean_pose_6d.reshape(23, 6)).double().numpy())

    def fk(bp):
        th = np.zeros((len(bp), 24, 3))
        th[:, 1:] = bp
        return model.forward(th, np.zeros(10), np.zeros((len(bp), 3)), return_vertices=False).joints

    errs, base = [], []
    for kp, truth, _ in held_out_tracks:
        est = lifter.lift_track(kp)
        ok = np.isfinite(est).all((1, 2)) & np.isfinite(truth).all((1, 2))
        _, present = normalise_keypoints(kp)
        assert not np.isfinite(est[~present]).any()  # absent frames stay NaN
        if ok.any():
            J = fk(truth[ok])
            errs.append(np.linalg.norm(fk(est[ok]) - J, axis=-1).mean(-1))
            base.append(np.linalg.norm(fk(np.broadcast_to(mean_bp, truth[ok].shape)) - J,
                                       axis=-1).mean(-1))
    e, b = np.concatenate(errs).mean(), np.concatenate(base).mean()
    assert len(np.concatenate(errs)) > 200
    assert e < 0.8 * b, (e, b)  # learned something beyond the average pose


def test_lift_camera_people_replaces_body_pose_and_converts_conventions(held_out_tracks):
    kp = np.stack([t[0] for t in held_out_tracks[:2]])
    M, F = kp.shape[:2]
    people = CameraPeople(np.arange(F) / 30.0, np.arange(M), kp, "coco17",
                          np.zeros((M, F, 23, 3)))
    out = lift_camera_people(people)
    assert out.body_pose.shape == (M, F, 23, 3)
    assert np.isfinite(out.body_pose).any() and not np.all(out.body_pose == 0)
    np.testing.assert_array_equal(out.keypoints_px, kp)
    from freecap_graph.core.skeleton import convert_keypoints

    blaze = dataclasses.replace(people, keypoints_px=convert_keypoints(kp, "coco17",
                                                                       "blazepose33"),
                                convention="blazepose33")
    np.testing.assert_allclose(lift_camera_people(blaze).body_pose, out.body_pose, atol=1e-6,
                               equal_nan=True)


def test_training_runs_cut_tracks_at_long_gaps(held_out_tracks):
    feats, poses, valid, scenes = tracks_to_runs(held_out_tracks, 4)
    assert len(feats) == len(poses) == len(valid) == len(scenes) and set(scenes) == {4}
    for f, p, v in zip(feats, poses, valid):
        assert f.shape == (len(v), 51) and p.shape == (len(v), 23, 3)
        assert v[0] and v[-1] and np.isfinite(p).all()
