"""The learned LiDAR pose front-end: shapes, view frame, checkpoints, inference, shipped net."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from safetensors.torch import save_file

from freecap_graph.body.model import BodyModel, load_body_model
from freecap_graph.core.plugins import CheckpointError
from freecap_graph.core.types import LidarPeople, LidarScans
from freecap_graph.evaluation.metrics import j_err_ps_m
from freecap_graph.frontend.lidar.learned import (
    default_checkpoint_path,
    estimate_lidar_people,
    with_learned_lidar_people,
)
from freecap_graph.sim.params import load_scene_params
from freecap_graph.sim.simulate import simulate
from learned.checkpoint_io import model_fingerprint, read_metadata
from learned.lidar_pose.checkpoint import INPUT_SPEC, load_checkpoint, save_checkpoint
from learned.lidar_pose.data import (
    MIN_POINTS,
    extract_tracks,
    resample_indices,
    view_frame_points,
    world_from_view,
)
from learned.lidar_pose.infer import LidarPoseEstimator, track_windows
from learned.lidar_pose.net import LidarPoseNet, NetConfig, WindowInputs

SMALL = NetConfig(window=4, num_points=32, point_dims=(8, 16), d_model=16, num_layers=1,
                  num_heads=2)


@pytest.fixture(scope="module")
def anny24() -> BodyModel:
    return load_body_model("anny24")


@pytest.fixture(scope="module")
def tiny_session():
    """A held-out tiny scene (the training data uses seeds >= 100000), no cameras."""
    params = load_scene_params("tiny").with_overrides(cameras=0, frames=20)
    return simulate(params, 7)


def _random_net(cfg: NetConfig = SMALL, seed: int = 0) -> LidarPoseNet:
    torch.manual_seed(seed)
    net = LidarPoseNet(cfg)
    with torch.no_grad():  # the heads start at zero; give them weights to test with
        for h in (net.head_root, net.head_rel, net.head_rot, net.head_sigma):
            h.weight.normal_(std=0.1)
    return net.eval()


def _inputs(B: int, cfg: NetConfig = SMALL, seed: int = 0) -> WindowInputs:
    g = torch.Generator().manual_seed(seed)
    T, N = cfg.window, cfg.num_points
    present = torch.ones(B, T, dtype=torch.bool)
    present[0, 1] = False
    return WindowInputs(torch.randn(B, T, N, 3, generator=g) * 0.3,
                        torch.randn(B, T, 3, generator=g) * 5.0,
                        torch.full((B, T), 100.0), present)


# --- network and geometry ---------------------------------------------------------------

def test_forward_shapes_and_rotations():
    net = _random_net()
    out = net(_inputs(3))
    T = SMALL.window
    assert out.root.shape == (3, T, 3)
    assert out.rel.shape == (3, T, 23, 3)
    assert out.rot.shape == (3, T, 23, 3, 3)
    assert out.log_sigma.shape == (3, T, 24)
    j = out.joints()
    assert j.shape == (3, T, 24, 3)
    assert torch.allclose(j[:, :, 0], out.root)
    eye = torch.eye(3).expand(3, T, 23, 3, 3)
    assert torch.allclose(out.rot @ out.rot.transpose(-1, -2), eye, atol=1e-5)
    assert torch.all(torch.isfinite(j))


def test_encoder_is_invariant_to_point_order_and_duplicates():
    net = _random_net()
    p = torch.randn(2, 32, 3)
    e = net.encode_frames(p)
    perm = torch.randperm(32)
    assert torch.allclose(e, net.encode_frames(p[:, perm]), atol=1e-6)
    dup = torch.cat([p[:, :16], p[:, :16]], dim=1)
    assert torch.allclose(net.encode_frames(dup), net.encode_frames(p[:, :16]), atol=1e-6)


def test_view_frame_round_trip_and_sensor_direction():
    rng = np.random.default_rng(0)
    c = rng.normal(size=(5, 3)) * 10
    x = c[:, None] + rng.normal(size=(5, 7, 3))
    v = view_frame_points(x, c)
    assert np.allclose(world_from_view(v, c), x)
    # the LiDAR (world origin, same height as the centroid) lies on -x of the view frame
    sensor = np.zeros((5, 1, 3))
    sensor[:, 0, 2] = c[:, 2]
    s = view_frame_points(sensor, c)[:, 0]
    assert np.allclose(s[:, 1:], 0.0, atol=1e-9)
    assert np.all(s[:, 0] < 0)


def test_resampling():
    rng = np.random.default_rng(0)
    assert sorted(resample_indices(10, 10, rng)) == list(range(10))
    few = resample_indices(3, 8, rng)
    assert len(few) == 8 and set(few) == {0, 1, 2}
    det = resample_indices(100, 8)
    assert np.array_equal(det, resample_indices(100, 8)) and len(set(det)) == 8


def test_track_windows_cover_every_present_frame():
    present = np.zeros((3, 40), bool)
    present[0, 2:37] = True
    present[1, 38:40] = True      # near the end, shorter than a window
    present[2, [5, 30]] = True    # a gap longer than a window
    w = track_windows(present, 16, 8)
    covered = np.zeros_like(present)
    for k, s, _ in w:
        covered[k, s:s + 16] = True
        assert present[k, s:s + 16].any()
    assert np.all(covered[present])


def test_extract_tracks_groups_points_and_drops_nonfinite():
    pts = np.array([[1, 0, 1], [1.2, 0, 1], [np.nan, 0, 1], [5, 5, 1],   # frame 0
                    [9, 9, 9],                                          # frame 1
                    [1, 0, 1], [np.inf, 0, 0]], np.float32)             # frame 2
    lab = np.array([3, 3, 3, 7, -1, 7, -1], np.int32)
    scans = LidarScans(np.array([0.0, 0.1, 0.2]), pts, np.array([0, 4, 5, 7]), lab)
    c = extract_tracks(scans)
    assert c.track_ids.tolist() == [3, 7]
    assert c.count.tolist() == [[2, 0, 0], [1, 0, 1]]
    assert c.num_nonfinite == 1  # the inf point is background
    cen = c.centroids()
    assert np.allclose(cen[0, 0], [1.1, 0, 1]) and np.all(np.isnan(cen[0, 1]))


# --- checkpoints ------------------------------------------------------------------------

def test_checkpoint_round_trip(anny24, tmp_path):
    net = _random_net()
    path = tmp_path / "lp.safetensors"
    save_checkpoint(path, net, anny24, {"steps": 3})
    meta = read_metadata(path)
    assert meta["model_fingerprint"] == model_fingerprint(anny24)
    assert meta["input"] == INPUT_SPEC
    net2, meta2 = load_checkpoint(path, anny24)
    assert meta2["net"] == SMALL.to_dict() and meta2["training"] == {"steps": 3}
    inp = _inputs(2)
    with torch.no_grad():
        a, b = net(inp), net2(inp)
    assert torch.allclose(a.joints(), b.joints()) and torch.allclose(a.rot, b.rot)
    # a model name is enough to load
    load_checkpoint(path, "anny24")


def test_mismatched_checkpoints_are_refused_with_a_clear_message(anny24, tmp_path):
    path = tmp_path / "lp.safetensors"
    net = _random_net()
    save_checkpoint(path, net, anny24, {})
    with pytest.raises(CheckpointError, match="body model 'anny24'.*'SMPL_NEUTRAL'"):
        load_checkpoint(path, dataclasses.replace(anny24, name="SMPL_NEUTRAL"))
    with pytest.raises(CheckpointError, match="fingerprint"):
        load_checkpoint(path, dataclasses.replace(anny24, v_template=anny24.v_template * 1.1))
    state = {k: v.contiguous() for k, v in net.state_dict().items()}
    base = read_metadata(path)
    cases = [
        ({"joint_convention": "coco17"}, "joint convention 'coco17'"),
        ({"version": "0"}, "version '0'"),
        ({"input": "points(N,6)"}, "input 'points\\(N,6\\)' does not match"),
        ({"net": json.dumps(dict(SMALL.to_dict(), d_model=32))},
         "do not fit the architecture"),
        ({"num_points": "256"}, "'num_points' metadata '256' disagrees"),
        ({"format": "freecap.smpl_solver"}, "not a LiDAR-pose checkpoint"),
    ]
    for i, (change, msg) in enumerate(cases):
        p = tmp_path / f"bad{i}.safetensors"
        save_file(state, str(p), metadata={**base, **change})
        with pytest.raises(CheckpointError, match=msg):
            load_checkpoint(p, anny24)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="not a readable safetensors"):
        load_checkpoint(junk, anny24)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.safetensors", anny24)


# --- inference on a simulated scene -----------------------------------------------------

def _damaged_scans(scans: LidarScans) -> tuple[LidarScans, int, int]:
    """Scans with NaN/inf points, an empty sweep (2) and a track cut to 3 points (sweep 4).

    Returns (scans, number of labelled non-finite points, the cut track's label)."""
    pts = scans.points_w.copy()
    lab = scans.labels.copy()
    off = scans.offsets
    keep = np.ones(len(pts), bool)
    keep[off[2]:off[3]] = False                                   # sweep 2: empty
    s, e = off[4], off[5]
    tracks = np.unique(lab[s:e][lab[s:e] >= 0])
    cut = int(tracks[0])
    idx = s + np.flatnonzero(lab[s:e] == cut)
    keep[idx[3:]] = False                                         # 3 points left
    s, e = off[6], off[7]
    person = s + np.flatnonzero(lab[s:e] >= 0)
    pts[person[:4], 0] = np.nan
    pts[person[4], 2] = np.inf
    counts = np.array([keep[off[f]:off[f + 1]].sum() for f in range(len(off) - 1)])
    new = LidarScans(scans.timestamps_s, pts[keep], np.concatenate([[0], np.cumsum(counts)]),
                     lab[keep])
    return new, 5, cut


def test_inference_handles_empty_sweeps_few_points_and_nan(tiny_session):
    scans, n_bad, cut = _damaged_scans(tiny_session.scans)
    est = LidarPoseEstimator.load(default_checkpoint_path("anny24"))
    lp = est.predict(scans)
    assert isinstance(lp, LidarPeople)
    assert est.last_timing.num_nonfinite == n_bad
    P, F = len(lp.track_ids), len(lp.timestamps_s)
    assert F == scans.num_frames and P >= 2
    present = lp.present
    assert np.array_equal(present, lp.num_points >= MIN_POINTS)
    assert not present[:, 2].any() and np.all(lp.num_points[:, 2] == 0)
    k = int(np.flatnonzero(lp.track_ids == cut)[0])
    assert lp.num_points[k, 4] == 3 and not present[k, 4]
    assert np.all(lp.keypoint_conf[~present] == 0)
    assert np.all(np.isnan(lp.body_pose[~present]))
    assert np.all(np.isfinite(lp.keypoints_w[present]))
    assert np.all(np.isfinite(lp.body_pose[present]))
    c = lp.keypoint_conf[present]
    assert np.all((c >= 0.05) & (c <= 1.0))
    # deterministic
    lp2 = est.predict(scans)
    assert np.array_equal(lp.keypoints_w, lp2.keypoints_w, equal_nan=True)


def test_inference_on_scans_without_people(tiny_session):
    scans = tiny_session.scans
    est = LidarPoseEstimator.load(default_checkpoint_path("anny24"))
    bg = LidarScans(scans.timestamps_s, scans.points_w, scans.offsets,
                    np.full(len(scans.labels), -1, np.int32))
    lp = est.predict(bg)
    assert lp.keypoints_w.shape == (0, scans.num_frames, 24, 3)
    empty = LidarScans(scans.timestamps_s, np.zeros((0, 3), np.float32),
                       np.zeros(scans.num_frames + 1, np.int64), np.zeros(0, np.int32))
    assert len(est.predict(empty).track_ids) == 0


def test_bridge_replaces_the_stand_in_and_accepts_other_labels(tiny_session):
    s = with_learned_lidar_people(tiny_session)
    assert np.array_equal(s.lidar_people.track_ids, tiny_session.lidar_people.track_ids)
    assert np.array_equal(s.lidar_people.timestamps_s, tiny_session.lidar_people.timestamps_s)
    # true person ids as labels: one track per person
    lp = estimate_lidar_people(tiny_session.scans, tiny_session.ground_truth.point_person_ids)
    assert lp.track_ids.tolist() == list(range(len(tiny_session.ground_truth.person_ids)))


def test_shipped_checkpoint_beats_the_mean_pose_on_a_held_out_scene(tiny_session):
    path = default_checkpoint_path("anny24")
    meta = read_metadata(path)
    assert meta["model_name"] == "anny24" and meta["joint_convention"] == "smpl24"
    assert path.stat().st_size < 5 * 2**20
    est = LidarPoseEstimator.load(path)
    gt = tiny_session.ground_truth
    lp = est.predict(tiny_session.scans, gt.point_person_ids)
    # sweeps that show enough of the body (a person hidden down to a few returns is out of
    # reach of any LiDAR method, the stand-in included)
    used = lp.present & (lp.num_points >= 30)
    assert used.sum() >= 15
    pred, truth = lp.keypoints_w[used], gt.joints_w[used]
    # the trivial baseline: the training data's mean pose (the net's starting point, in the
    # view frame) placed at the centroid
    mean_view = np.concatenate([est.net.root_bias.numpy()[None],
                                est.net.root_bias.numpy()[None]
                                + est.net.rel_bias.numpy().reshape(23, 3)])
    cen = extract_tracks(tiny_session.scans, gt.point_person_ids).centroids()[used]
    base = world_from_view(np.broadcast_to(mean_view, truth.shape), cen)
    err_net, err_base = j_err_ps_m(pred, truth), j_err_ps_m(base, truth)
    assert err_net < 0.6 * err_base, (err_net, err_base)
    assert err_net < 0.1, err_net  # metres
