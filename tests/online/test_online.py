"""Online estimation: agreement with offline, bounded memory, dropouts and changes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from freecap_graph.offline.solve import solve_offline
from freecap_graph.online.estimator import OnlineEstimator, frames_from_problem, run_online
from freecap_graph.online.inputs import FrameInput, OnlineParams
from tests.factors.synthetic import make_scene, synthetic_params


def _err(est, gt):
    return float(np.nanmean(np.linalg.norm(est - gt, axis=-1)))


@pytest.mark.parametrize("camera_backend,person_backend,workers",
                         [("pnp", "kalman", 0), ("copies", "isam2", 2)])
def test_stream_ends_close_to_offline(camera_backend, person_backend, workers):
    sc = make_scene(seed=2, persons=3, frames=30, cameras=2, lidar_noise_m=0.05, px_noise=2.0)
    pr = sc.problem
    off = solve_offline(pr, synthetic_params())
    on = run_online(frames_from_problem(pr), pr.timestamps_s, pr.track_ids,
                    tuple(c.camera_id for c in pr.cameras), synthetic_params(),
                    online=OnlineParams(camera_backend=camera_backend,
                                        person_backend=person_backend, workers=workers))
    e_off, e_lag, e_new = _err(off.joints.joints_w, sc.gt_joints), _err(on.joints.joints_w, sc.gt_joints), \
        _err(on.joints_newest.joints_w, sc.gt_joints)
    e_lidar = _err(pr.lidar_kp, sc.gt_joints)
    assert np.isfinite(on.joints.joints_w).all()
    assert e_lag < 1.4 * e_off, (e_off, e_lag)  # the benchmark reports the real gap
    assert e_lag < e_new < e_lidar, (e_lag, e_new, e_lidar)
    for c in range(2):
        t_err = np.linalg.norm(on.cameras[c].wTc[:, :3, 3] - sc.gt_wTc[c][:, :3, 3], axis=-1)
        assert np.median(t_err) < 0.2


def _stream(frames, online):
    est = OnlineEstimator(online=online)
    outs = [est.step(f) for f in frames]
    return est, outs


def test_state_and_memory_bounded_over_10x_window():
    sc = make_scene(seed=3, persons=2, frames=100, cameras=1, lidar_noise_m=0.03, px_noise=1.0)
    frames = frames_from_problem(sc.problem)  # 10 s = 10x the 1 s window
    online = OnlineParams(workers=0)
    with OnlineEstimator(synthetic_params(), online=online) as est:
        sizes, hist = [], []
        for f in frames:
            est.step(f)
            sizes.append(sum(t.sm.num_keys() for t in est.cameras.values()))
            hist.append(len(est._local.bank.hist))
    # after the window fills, nothing grows: keys in the camera smoother and the Kalman
    # history stay at their window sizes
    assert max(sizes[20:]) == max(sizes[20:40])
    assert max(sizes[20:]) <= 2 * 11
    assert max(hist) == online.lag_s * online.rate_hz + 1


def test_survives_dropout_new_person_and_association_change():
    sc = make_scene(seed=4, persons=3, frames=50, cameras=2, lidar_noise_m=0.03, px_noise=1.0)
    frames = frames_from_problem(sc.problem)
    tids = [int(t) for t in sc.problem.track_ids]
    edited = []
    for f in frames:
        lidar = dict(f.lidar)
        cams = list(f.cameras)
        if f.k < 20:  # the third person enters at frame 20
            lidar.pop(tids[2])
            cams = [dataclasses.replace(c, people={t: v for t, v in c.people.items() if t != tids[2]})
                    for c in cams]
        if 15 <= f.k < 35:  # camera 1 loses track for 2 s
            cams = [c for c in cams if c.camera_id != "cam1"]
        if f.k >= 30:  # association change: camera 0's tracks of persons 0 and 1 swap ids
            c0 = cams[0]
            ppl = dict(c0.people)
            ppl[tids[0]], ppl[tids[1]] = c0.people[tids[1]], c0.people[tids[0]]
            cams[0] = dataclasses.replace(c0, people=ppl)
        edited.append(FrameInput(f.k, f.t_s, lidar, tuple(cams)))
    on = run_online(edited, sc.problem.timestamps_s, sc.problem.track_ids, ("cam0", "cam1"),
                    synthetic_params(), online=OnlineParams(workers=0))
    # person 2 is estimated from its entry on, and not before
    assert np.isnan(on.joints.joints_w[2, :20]).all() and np.isfinite(on.joints.joints_w[2, 21:]).all()
    # camera 1's pose is flagged invalid while it sees nobody, and valid again after
    assert not on.cameras[1].valid[17:35].any()
    assert on.cameras[1].valid[40:48].all()
    # a wrong (swapped) association from frame 30 on, for two of the three people camera 0
    # sees: gating and the robust kernels bound the damage to the swapped people, and the
    # third person stays better than its LiDAR input
    e = np.linalg.norm(on.joints.joints_w - sc.gt_joints, axis=-1)
    e_lidar = np.linalg.norm(sc.problem.lidar_kp - sc.gt_joints, axis=-1)
    assert np.isfinite(on.joints.joints_w[:, 30:]).all()
    assert np.nanmean(e[:2, 30:]) < 1.5 * np.nanmean(e_lidar[:2, 30:])
    assert np.nanmean(e[2, 30:]) < np.nanmean(e_lidar[2, 30:])
