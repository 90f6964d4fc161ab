"""Modelling switches of the offline graph: where LiDAR bone vectors go, and per-joint
acceleration sigmas."""

from __future__ import annotations

import dataclasses

import numpy as np

from freecap_graph.factors.params import LIMB_JOINTS, GraphParams, JointSmoothness
from freecap_graph.offline.solve import build_graph, camera_seen_states
from tests.factors.synthetic import make_scene


def _bone_factor_count(problem, params) -> int:
    return build_graph(problem, params).counts["lidar_bone"]


def test_bone_vectors_only_where_a_camera_sees_the_person():
    sc = make_scene(seed=1, persons=2, frames=10, cameras=1, lidar_noise_m=0.02)
    prob = sc.problem
    cam = prob.cameras[0]
    # camera 0 loses person 1 for the last 4 states
    kp = cam.kp_px.copy()
    kp[1, 6:] = np.nan
    prob = dataclasses.replace(prob, cameras=(dataclasses.replace(cam, kp_px=kp),))
    params = GraphParams()
    seen = camera_seen_states(prob, params)
    assert seen[0].all() and seen[1, :6].all() and not seen[1, 6:].any()
    n_bones = len(SMPL24_BONES())
    assert _bone_factor_count(prob, params) == (10 + 6) * n_bones
    everywhere = dataclasses.replace(params, lidar=dataclasses.replace(params.lidar,
                                                                      bone_vector_scope="all"))
    assert _bone_factor_count(prob, everywhere) == 20 * n_bones
    # a dropped association does not count as seen
    assert not camera_seen_states(prob, params, frozenset({(0, 0)}))[0].any()
    # no camera at all: no bone vectors
    assert _bone_factor_count(dataclasses.replace(prob, cameras=()), params) == 0


def SMPL24_BONES():
    from freecap_graph.core.skeleton import SMPL24

    return SMPL24.bones


def test_limb_joints_get_their_own_acceleration_sigma():
    s = JointSmoothness(60.0, 200.0).sigma_per_joint()
    assert s.shape == (24,)
    assert np.all(s[list(LIMB_JOINTS)] == 200.0)
    assert np.all(np.delete(s, LIMB_JOINTS) == 60.0)
    assert 0 not in LIMB_JOINTS and len(LIMB_JOINTS) == 12
    assert np.all(JointSmoothness(8.0, None).sigma_per_joint() == 8.0)
