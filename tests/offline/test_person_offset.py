"""Offline ``lidar.person_offset``: a per-person LiDAR offset (AR(1) over states) instead
of per-joint absolute priors and bone vectors."""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np

from freecap_graph.factors import builders as F
from freecap_graph.factors import keys
from freecap_graph.factors.params import GraphParams
from freecap_graph.offline.solve import solve_offline
from tests.factors.synthetic import make_scene, synthetic_params


def test_offset_chain_information_is_the_ar1_precision():
    """With no keypoint, the offsets' factors are exactly a stationary AR(1) of per-axis
    sigma s and correlation time tau: their information is the inverse of
    s^2 exp(-|t_i - t_j| / tau), uneven steps and a gap included."""
    t = np.array([0.0, 0.1, 0.2, 0.35, 0.45, 2.0, 2.1])
    k_idx = np.arange(len(t))
    s, tau = 0.07, 0.8
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    kp = np.full((len(t), 24, 3), np.nan)
    n = F.add_lidar_offsets(graph, values, 3, k_idx, t, kp, np.full((len(t), 24), np.inf), s,
                            tau, F.NoiseCache(1.345))
    assert n == 0 and values.size() == len(t)
    okeys = keys.offset_keys(3, k_idx)
    ordering = gtsam.Ordering()
    for k in okeys:
        ordering.push_back(k)
    info = graph.linearize(values).hessian(ordering)[0]
    cov1 = s ** 2 * np.exp(-np.abs(t[:, None] - t[None]) / tau)
    np.testing.assert_allclose(info, np.kron(np.linalg.inv(cov1), np.eye(3)), rtol=1e-9,
                               atol=1e-6)


def test_keypoint_is_joint_minus_offset():
    """Each keypoint factor is ``BetweenFactorPoint3(o, J, z)``: its residual is
    (J - o - z) / sigma_rel, so a common shift of a person's keypoints is absorbed by the
    offset (minus the common error), at the cost of the offset's prior only."""
    t = np.array([0.0, 0.1])
    kp = np.zeros((2, 24, 3))
    kp[:, 5] = [1.0, 2.0, 3.0]
    sig = np.full((2, 24), np.inf)
    sig[:, 5] = 0.02
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    n = F.add_lidar_offsets(graph, values, 0, np.arange(2), t, kp, sig, 0.05, 1.0,
                            F.NoiseCache(1e9))
    assert n == 2
    table = keys.joint_key_table(0, np.arange(2))
    ok = keys.offset_keys(0, np.arange(2))
    shift = np.array([0.01, -0.02, 0.0])
    for i in range(2):
        values.insert(table[i][5], kp[i, 5] + shift)
        values.update(ok[i], shift)
    kp_factors = [graph.at(i) for i in range(graph.size())
                  if list(graph.at(i).keys()) in ([ok[0], table[0][5]], [ok[1], table[1][5]])]
    assert len(kp_factors) == 2
    assert sum(f.error(values) for f in kp_factors) < 1e-20       # J = z + o: satisfied
    values.update(ok[0], np.zeros(3))
    # off by the shift: 0.5 |shift|^2 / sigma^2 (sigma on the noise cache's 2 % grid)
    assert math.isclose(kp_factors[0].error(values), 0.5 * shift @ shift / 0.02 ** 2,
                        rel_tol=0.05)
    assert keys.decode(ok[1]).kind == "offset" and keys.decode(ok[1]).p == 0


def test_offline_with_offsets_absorbs_a_common_lidar_error():
    """LiDAR keypoints off by one slowly varying offset per person (plus small per-joint
    noise): the per-person offset model gets the root-relative pose better than
    independent absolute priors, and the solve runs with every variable determined."""
    scene = make_scene(seed=4, persons=3, frames=20, cameras=2, lidar_noise_m=0.005,
                       px_noise=1.0)
    rng = np.random.default_rng(0)
    prob = scene.problem
    common = rng.normal(0, 0.08, (prob.num_people, 1, 1, 3))
    drift = np.cumsum(rng.normal(0, 0.005, (prob.num_people, prob.num_states, 1, 3)), axis=1)
    prob = dataclasses.replace(prob, lidar_kp=prob.lidar_kp + common + drift)
    # the defaults' split: a 9 cm absolute sigma, 3.5 cm bone vectors (where a camera sees)
    base = synthetic_params()
    base = dataclasses.replace(base, lidar=dataclasses.replace(
        base.lidar, sigma_m=0.09, bone_vector_sigma_m=0.035))
    lid = dataclasses.replace(base.lidar, person_offset=True)
    errs = []
    for params in (base, dataclasses.replace(base, lidar=lid)):
        sol = solve_offline(prob, params)
        assert np.isfinite(sol.joints.joints_w).all()
        rel = sol.joints.joints_w - sol.joints.joints_w[:, :, :1]
        gt = scene.gt_joints - scene.gt_joints[:, :, :1]
        errs.append(float(np.linalg.norm(rel - gt, axis=-1).mean()))
    assert errs[1] < 0.8 * errs[0], errs


def test_person_offset_needs_bone_vector_sigma():
    import pytest

    scene = make_scene(seed=1, persons=1, frames=5, cameras=1)
    g = GraphParams()
    bad = dataclasses.replace(g, lidar=dataclasses.replace(g.lidar, person_offset=True,
                                                           bone_vector_sigma_m=0.0))
    with pytest.raises(ValueError, match="bone_vector_sigma_m"):
        solve_offline(scene.problem, bad)
    assert math.isfinite(g.lidar.person_offset_corr_time_s)
