"""Body-pose error of OptMatch with the shipped anny24 body model."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from freecap_graph.matching.bodypose import BodyPoseJoints, body_pose_error_px, root_rotations
from freecap_graph.matching.params import PcmParams
from freecap_graph.matching.pcm import run_pcm
from tests.matching.synth import make_scene

K = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def joints():
    from freecap_graph.body.model import load_body_model

    return BodyPoseJoints(load_body_model("anny24"))


def test_local_joints_are_root_relative_mean_shape(joints):
    rest = joints.model.rest_joints(np.zeros(joints.num_betas))
    loc = joints.local_joints(np.zeros((2, 23, 3)))
    assert np.allclose(loc[0], rest - rest[0], atol=1e-12)
    bp = np.full((3, 23, 3), np.nan)
    bp[1] = 0.0
    out = joints.local_joints(bp)
    assert np.isnan(out[0]).all() and np.isnan(out[2]).all() and np.isfinite(out[1]).all()


def test_root_rotation_is_recovered(joints):
    rng = np.random.default_rng(0)
    bp = rng.normal(scale=0.3, size=(4, 23, 3))
    loc = joints.local_joints(bp)
    R = Rotation.random(4, random_state=1).as_matrix()
    world = np.einsum("nab,njb->nja", R, loc) + rng.normal(size=(4, 1, 3))
    world[2, 5:12] = np.nan                               # missing keypoints are ignored
    Rr = root_rotations(loc, world)
    assert np.allclose(Rr, R, atol=1e-9)
    assert np.isnan(root_rotations(loc[:1], np.full((1, 24, 3), np.nan))).all()


def test_body_pose_error_in_pixels(joints):
    rng = np.random.default_rng(2)
    bp = rng.normal(scale=0.3, size=(2, 23, 3))
    loc = joints.local_joints(bp)
    R_root = np.repeat(np.eye(3)[None], 2, axis=0)
    pelvis = np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 5.0]])
    same = body_pose_error_px(np.eye(3), np.zeros(3), K, loc, loc, R_root, pelvis)
    assert np.allclose(same, 0.0)
    other = body_pose_error_px(np.eye(3), np.zeros(3), K, loc, loc[::-1], R_root, pelvis)
    assert np.all(other > 5.0)                             # different poses: pixels apart
    far = body_pose_error_px(np.eye(3), np.zeros(3), K, loc, loc[::-1], R_root, pelvis * 2)
    assert np.all(far < other)                             # ... fewer of them farther away
    nan = body_pose_error_px(np.eye(3), np.zeros(3), K, loc, np.full_like(loc, np.nan),
                             R_root, pelvis)
    assert np.array_equal(nan, [0.0, 0.0])                 # no evidence either way


def test_full_pcm_with_body_pose_term(joints):
    """The shipped parameters (lambda0 = 0.1, anny24) on a scene that needs OptMatch."""
    sc = make_scene(4, 4.0, 40, sync_body_pose=True, noise_px=1.0)
    r = run_pcm(sc.lidar, sc.camera, PcmParams(), body_model=joints.model)
    assert r.diagnostics.path == "optmatch" and r.pairs() == sc.gt_pairs
