"""Offline smoothing: noise-free recovery, fusion gain under noise, observability flags."""

from __future__ import annotations

import dataclasses

import numpy as np

from freecap_graph.factors.params import CameraPrior, CameraSmoothness, GraphParams, SolverParams
from freecap_graph.offline.solve import build_graph, drop_associations, solve_offline
from tests.factors.synthetic import make_scene, synthetic_params


def _cam_err(sol, scene):
    out = []
    for c, T in enumerate(scene.gt_wTc):
        out.append(np.linalg.norm(sol.cameras[c].wTc[:, :3, 3] - T[:, :3, 3], axis=-1).max())
    return max(out)


def test_noise_free_recovery_to_1e5():
    scene = make_scene(seed=1, persons=2, frames=10, cameras=2)
    # The random-walk camera chain and the weak prior at the (perturbed) initial pose are
    # not satisfied at ground truth; make both negligible so that the noise-free optimum
    # is ground truth to within the test tolerance. Every other factor is exact here.
    params = dataclasses.replace(GraphParams(), camera_smoothness=CameraSmoothness(sigma_accel_rot_deg_per_s2=1e6, sigma_accel_trans_mps2=1e5),
                                 camera_prior=CameraPrior(3000.0, 500.0),
                                 # a direct solver: PCG stops at a relative residual (pcg_relative_tol)
                                 solver=SolverParams(linear_solver="multifrontal_cholesky"))
    sol = solve_offline(scene.problem, params)
    assert np.nanmax(np.abs(sol.joints.joints_w - scene.gt_joints)) < 1e-5
    assert _cam_err(sol, scene) < 1e-5
    for c, T in enumerate(scene.gt_wTc):
        np.testing.assert_allclose(sol.cameras[c].wTc[:, :3, :3], T[:, :3, :3], atol=1e-5)
        assert sol.cameras[c].valid.all()


def test_cameras_reduce_joint_error_under_lidar_noise():
    scene = make_scene(seed=2, persons=3, frames=20, cameras=2, lidar_noise_m=0.05, px_noise=2.0)
    seen = scene.problem.cameras[0].smpl_idx  # joints with a 2D keypoint
    err_lidar = np.linalg.norm(scene.problem.lidar_kp - scene.gt_joints, axis=-1)
    no_cam = dataclasses.replace(scene.problem, cameras=())
    params = synthetic_params()
    err_nocam = np.linalg.norm(solve_offline(no_cam, params).joints.joints_w - scene.gt_joints, axis=-1)
    sol = solve_offline(scene.problem, params)
    err = np.linalg.norm(sol.joints.joints_w - scene.gt_joints, axis=-1)
    # smoothing alone helps on white noise; cameras help on top, most on the joints they see
    assert err_nocam.mean() < 0.7 * err_lidar.mean()
    assert err.mean() < 0.9 * err_nocam.mean()
    assert err[..., seen].mean() < 0.7 * err_nocam[..., seen].mean(), (err_nocam.mean(), err.mean())
    assert _cam_err(sol, scene) < 0.3


def test_unobserved_camera_states_are_flagged_not_confident():
    scene = make_scene(seed=3, persons=1, frames=12, cameras=1)
    cam = scene.problem.cameras[0]
    kp = cam.kp_px.copy()
    kp[:, 4:8, :, 2] = 0.0  # the camera loses the person for 0.4 s
    kp[:, 8, 2:, 2] = 0.0   # and sees only 2 keypoints in one frame
    prob = dataclasses.replace(scene.problem, cameras=(dataclasses.replace(cam, kp_px=kp),))
    sol = solve_offline(prob, synthetic_params(), marginals=True)  # must not raise "Indeterminate linear system"
    v = sol.cameras[0].valid
    assert not v[4:9].any()
    assert v[:4].all() and v[9:].all()
    rot_sd = np.degrees(np.sqrt(sol.camera_cov[0][:, 0, 0]))
    assert rot_sd[6] > 1.5 * rot_sd[1]  # marginals widen where the camera sees nobody
    assert sol.joints.covariances is not None and np.all(np.isfinite(sol.joints.covariances[0, :, 0]))


def test_camera_without_any_observation_is_left_out():
    scene = make_scene(seed=4, persons=1, frames=8, cameras=2)
    cam = scene.problem.cameras[1]
    kp = cam.kp_px.copy()
    kp[..., 2] = 0.0
    prob = dataclasses.replace(scene.problem, cameras=(scene.problem.cameras[0],
                                                       dataclasses.replace(cam, kp_px=kp)))
    sol = solve_offline(prob)
    assert not sol.cameras[1].valid.any()
    assert sol.cameras[0].valid.all()


def test_bad_association_is_dropped_by_outlier_pass():
    scene = make_scene(seed=5, persons=4, frames=12, cameras=1, px_noise=1.0)
    cam = scene.problem.cameras[0]
    kp = cam.kp_px.copy()
    # Person 1's "observations" are actually person 0's, shifted: a wrong association.
    kp[1, ..., :2] = kp[0, ..., :2] + np.array([250.0, -40.0])
    prob = dataclasses.replace(scene.problem, cameras=(dataclasses.replace(cam, kp_px=kp),))
    sol = solve_offline(prob, synthetic_params())
    assert ("cam0", 101) in sol.dropped_associations
    assert ("cam0", 100) not in sol.dropped_associations
    err = np.linalg.norm(sol.joints.joints_w - scene.gt_joints, axis=-1)
    assert np.nanmean(err) < 0.02


def test_dropping_associations_from_a_built_graph_equals_building_without_them():
    # the outlier pass removes factors instead of rebuilding: same graph, same flags
    scene = make_scene(seed=5, persons=4, frames=12, cameras=2, px_noise=1.0)
    cam = scene.problem.cameras[1]
    kp = cam.kp_px.copy()
    kp[:3, 4:, :, 2] = 0.0           # camera 1 then sees only person 3 from state 4 on
    prob = dataclasses.replace(scene.problem, cameras=(scene.problem.cameras[0],
                                                       dataclasses.replace(cam, kp_px=kp)))
    params = synthetic_params()
    drop = frozenset({(0, 1), (1, 3)})
    built = build_graph(prob, params)
    rebuilt = build_graph(prob, params, drop=drop)
    removed = drop_associations(prob, built, params, drop)
    assert removed.graph.nrFactors() == rebuilt.graph.nrFactors() < built.graph.size()
    assert removed.graph.error(built.values) > 0
    np.testing.assert_allclose(removed.graph.error(built.values),
                               rebuilt.graph.error(built.values), rtol=1e-12)
    for a, b in zip(removed.observable, rebuilt.observable):
        np.testing.assert_array_equal(a, b)
    assert removed.observable[1][:4].all() and not removed.observable[1][4:].any()

