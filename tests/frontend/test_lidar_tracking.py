"""LiDAR person front-end: ground, clusters, tracks and their scores.

Most tests run on one simulated crowd (humanm3_like, 12 people, 30 sweeps, every return
kept, built once per module, ~10 s); the merged-cluster tests use a small synthetic scene
whose split is known exactly.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from freecap_graph.core.types import LidarScans
from freecap_graph.frontend.lidar import (
    LidarFrontendParams,
    LidarTracker,
    load_lidar_frontend_params,
    track_scans,
)
from freecap_graph.frontend.lidar.cluster import connected_clusters, make_cluster, split_cluster
from freecap_graph.frontend.lidar.evaluate import (
    FrameHypotheses,
    evaluate_labels,
    mot_counts,
)
from freecap_graph.frontend.lidar.ground import GroundPlane, fit_ground_plane
from freecap_graph.frontend.lidar.params import GroundParams

# Stated bound: on this crowd the front-end scores MOTA 0.91 (345 required person-sweeps;
# nearly all errors are false positives on a pole that is never in full view, so never
# judged static); 0.85 leaves room for harmless changes, not for a broken tracker.
MOTA_MIN = 0.85


# --- fixtures ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def crowd():
    """(scans, point_person_ids, params) of a simulated 12-person crowd."""
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import run_simulation

    sp = load_scene_params("humanm3_like").with_overrides(persons=12, frames=30, cameras=0)
    sp = dataclasses.replace(sp, lidar=dataclasses.replace(sp.lidar, save_points="all"))
    res = run_simulation(sp, 0)
    params = _sim_params(sp.lidar.mount_height_m)
    return res.session.scans, res.session.ground_truth.point_person_ids, params


def _sim_params(mount_height_m: float, **tracker) -> LidarFrontendParams:
    p = load_lidar_frontend_params()
    return dataclasses.replace(p, tracker=dataclasses.replace(
        p.tracker, sensor_origin_w=(0.0, 0.0, mount_height_m), **tracker))


@pytest.fixture(scope="module")
def crowd_result(crowd):
    scans, _, params = crowd
    return track_scans(scans, params)


def _edit_frames(scans: LidarScans, pids: np.ndarray, keep_fn) -> tuple[LidarScans, np.ndarray]:
    """Rebuild scans keeping, per frame f, the points where ``keep_fn(f, pids_f)`` is True."""
    pts, pid_out, counts = [], [], []
    for f in range(scans.num_frames):
        s, e = scans.offsets[f], scans.offsets[f + 1]
        keep = keep_fn(f, pids[s:e])
        pts.append(scans.points_w[s:e][keep])
        pid_out.append(pids[s:e][keep])
        counts.append(int(keep.sum()))
    off = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    p = np.concatenate(pts).astype(np.float32)
    return (LidarScans(scans.timestamps_s, p, off, np.full(len(p), -1, np.int32)),
            np.concatenate(pid_out))


def _track_of(labels: np.ndarray, pids: np.ndarray, offsets: np.ndarray, person: int,
              frames) -> list[int]:
    """Majority track label of ``person``'s points in each frame (-1 if none/untracked)."""
    out = []
    for f in frames:
        s, e = offsets[f], offsets[f + 1]
        lab = labels[s:e][pids[s:e] == person]
        lab = lab[lab >= 0]
        out.append(int(np.bincount(lab).argmax()) if len(lab) else -1)
    return out


def _moving_person(result, pids, offsets, frames) -> int:
    """A person tracked with one id over ``frames`` whose centroid moves > 0.5 m."""
    for p in np.unique(pids[pids >= 0]):
        ids = _track_of(result.scans.labels, pids, offsets, int(p), frames)
        if len(set(ids)) == 1 and ids[0] >= 0:
            c = result.tracks.centroid_w[ids[0], list(frames)]
            if np.all(np.isfinite(c)) and np.linalg.norm(c[-1, :2] - c[0, :2]) > 0.5:
                return int(p)
    raise AssertionError("no walking person tracked with one id")


# --- the crowd --------------------------------------------------------------------------

def test_crowd_mota_above_bound(crowd, crowd_result):
    scans, pids, _ = crowd
    m = evaluate_labels(crowd_result.scans.labels, scans.offsets, pids)
    assert m.num_gt > 200  # the scene really is a crowd
    assert m.mota >= MOTA_MIN, m.as_dict()
    assert m.id_switches <= 3, m.as_dict()


def test_outputs_are_consistent(crowd, crowd_result):
    scans, _, _ = crowd
    r = crowd_result
    M, F = len(r.tracks.track_ids), scans.num_frames
    assert r.scans.labels.dtype == np.int32 and len(r.scans.labels) == len(scans.points_w)
    assert r.tracks.centroid_w.shape == (M, F, 3)
    for f in range(F):
        s, e = scans.offsets[f], scans.offsets[f + 1]
        lab = r.scans.labels[s:e]
        n = np.bincount(lab[lab >= 0], minlength=M)
        np.testing.assert_array_equal(n, r.tracks.num_points[:, f])
        for m in np.flatnonzero(n):
            np.testing.assert_allclose(r.tracks.centroid_w[m, f],
                                       scans.points_w[s:e][lab == m].mean(0), atol=1e-4)
    assert np.all(np.isnan(r.tracks.centroid_w[r.tracks.num_points == 0]))
    # Ground points (z ~ 0 in the simulator) are never labelled as a person.
    ground = np.abs(scans.points_w[:, 2]) < 0.05
    assert np.mean(r.scans.labels[ground] >= 0) < 0.01


def test_id_persists_through_short_occlusion(crowd, crowd_result):
    scans, pids, params = crowd
    person = _moving_person(crowd_result, pids, scans.offsets, range(4, 26))
    hidden = range(12, 15)  # 3 sweeps, within max_coast_frames = 5
    occ_scans, occ_pids = _edit_frames(
        scans, pids, lambda f, q: ~((q == person) & (f in hidden)))
    r = track_scans(occ_scans, params)
    ids = _track_of(r.scans.labels, occ_pids, occ_scans.offsets, person, range(4, 26))
    before, during, after = ids[:8], ids[8:11], ids[11:]
    assert during == [-1, -1, -1]
    assert len(set(before)) == 1 and before[0] >= 0
    assert set(after) == {before[0]}
    # Control: without coasting the same gap breaks the track.
    r0 = track_scans(occ_scans, _sim_params(params.tracker.sensor_origin_w[2],
                                            max_coast_frames=1))
    ids0 = _track_of(r0.scans.labels, occ_pids, occ_scans.offsets, person, range(4, 26))
    assert ids0[11] != ids0[0]


def test_empty_frames_are_coasted(crowd, crowd_result):
    scans, pids, params = crowd
    person = _moving_person(crowd_result, pids, scans.offsets, range(4, 26))
    empty = (15, 16)
    e_scans, e_pids = _edit_frames(scans, pids, lambda f, q: np.full(len(q), f not in empty))
    r = track_scans(e_scans, params)
    assert r.stats.num_empty_frames == 2
    assert r.tracks.num_points[:, list(empty)].sum() == 0
    ids = _track_of(r.scans.labels, e_pids, e_scans.offsets, person, range(4, 26))
    assert ids[11:13] == [-1, -1]
    assert set(ids[:11] + ids[13:]) == {ids[0]}


def test_person_leaving_range_ends_track(crowd, crowd_result):
    scans, pids, params = crowd
    person = _moving_person(crowd_result, pids, scans.offsets, range(4, 26))
    gone_from = 14
    g_scans, g_pids = _edit_frames(scans, pids, lambda f, q: ~((q == person) & (f >= gone_from)))
    r = track_scans(g_scans, params)
    tid = _track_of(r.scans.labels, g_pids, g_scans.offsets, person, [gone_from - 1])[0]
    assert tid >= 0
    assert np.flatnonzero(r.tracks.present[tid]).max() == gone_from - 1
    m = evaluate_labels(r.scans.labels, g_scans.offsets, g_pids)
    m_ref = evaluate_labels(crowd_result.scans.labels, scans.offsets, pids)
    assert m.false_positives <= m_ref.false_positives + 2  # no ghost left behind


def test_nonfinite_points_dropped_and_counted(crowd, caplog):
    scans, _, params = crowd
    rng = np.random.default_rng(3)
    F = 12  # a prefix is enough: the same finite points must give the same labels
    n = int(scans.offsets[F])
    pts = scans.points_w[:n].copy()
    bad = rng.choice(n, 700, replace=False)
    pts[bad[:300], rng.integers(0, 3, 300)] = np.nan
    pts[bad[300:500], 0] = np.inf
    pts[bad[500:], 2] = -np.inf
    sub = LidarScans(scans.timestamps_s[:F], pts, scans.offsets[:F + 1],
                     np.full(n, -1, np.int32))
    clean = LidarScans(scans.timestamps_s[:F], scans.points_w[:n].copy(),
                       scans.offsets[:F + 1], np.full(n, -1, np.int32))
    with caplog.at_level(logging.INFO, logger="freecap_graph.frontend.lidar"):
        r = track_scans(sub, params)
    r_clean = track_scans(clean, params)
    assert r.stats.num_nonfinite_dropped == 700
    assert any("NaN/inf" in rec.getMessage() for rec in caplog.records)
    assert np.all(r.scans.labels[bad] == -1)
    ok = np.setdiff1d(np.arange(n), bad)
    # The dropped points change nothing else; a dropped person point only shrinks counts.
    same = r.scans.labels[ok] == r_clean.scans.labels[ok]
    assert same.mean() > 0.999


# --- merged clusters (synthetic, exact) -------------------------------------------------

def _person_cloud(rng, xy, n=400):
    """Points on a crude body at ``xy``: two legs, a torso, a narrower head (metres)."""
    parts = [((0.0, 0.1), 0.08, 0.08, 0.1, 0.85), ((0.0, -0.1), 0.08, 0.08, 0.1, 0.85),
             ((0.0, 0.0), 0.12, 0.2, 0.85, 1.45), ((0.0, 0.0), 0.09, 0.09, 1.5, 1.75)]
    pts = []
    for (cx, cy), ax, ay, z0, z1 in parts:
        a = rng.uniform(0, 2 * np.pi, n // 4)
        pts.append(np.c_[xy[0] + cx + ax * np.cos(a), xy[1] + cy + ay * np.sin(a),
                         rng.uniform(z0, z1, n // 4)])
    return np.vstack(pts)


def _synthetic_scene(offsets_y, seed=0, dt=0.1, speed=1.0):
    """Two people walking along +x at lateral positions ``+-offsets_y[f]``, on a ground."""
    rng = np.random.default_rng(seed)
    pts, pid, counts = [], [], []
    for f, oy in enumerate(offsets_y):
        x = 8.0 + speed * dt * f
        a = _person_cloud(rng, (x, oy))
        b = _person_cloud(rng, (x + 0.05, -oy))
        g = np.c_[rng.uniform(2, 20, (3000, 2)) - [0, 9], rng.normal(0, 0.01, 3000)]
        pts += [a, b, g]
        pid += [np.zeros(len(a)), np.ones(len(b)), -np.ones(len(g))]
        counts.append(len(a) + len(b) + len(g))
    off = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    p = np.vstack(pts).astype(np.float32)
    scans = LidarScans(np.arange(len(offsets_y)) * dt, p, off, np.full(len(p), -1, np.int32))
    return scans, np.concatenate(pid).astype(np.int32)


def test_merged_cluster_is_split_by_tracks():
    # Apart (1.4 m between centres), then shoulder to shoulder (0.55 m: one connected
    # cluster), then apart again.
    oy = np.r_[np.full(8, 0.7), np.linspace(0.7, 0.275, 5), np.full(10, 0.275),
               np.linspace(0.275, 0.7, 5)]
    scans, pid = _synthetic_scene(oy)
    merged = [f for f in range(len(oy)) if oy[f] < 0.3]
    # The merge is real: the two people form one connected cluster there.
    f = merged[3]
    s, e = scans.offsets[f], scans.offsets[f + 1]
    body = scans.points_w[s:e][pid[s:e] >= 0, :2].astype(float)
    assert connected_clusters(body, 0.2)[1] == 1

    r = track_scans(scans, load_lidar_frontend_params())
    assert r.stats.num_merged_tracks >= len(merged) - 1
    m = evaluate_labels(r.scans.labels, scans.offsets, pid)
    assert m.id_switches == 0 and m.misses == 0 and m.false_positives == 0, m.as_dict()
    assert m.num_tracks == 2
    # Per-point split quality inside the merged sweeps.
    for f in merged:
        s, e = scans.offsets[f], scans.offsets[f + 1]
        lab, q = r.scans.labels[s:e], pid[s:e]
        for p in (0, 1):
            own = lab[q == p]
            assert np.mean(own == np.bincount(own[own >= 0]).argmax()) > 0.9


def test_oversized_cluster_split_by_size():
    # Two people seen as one cluster before any track exists (walking in arm in arm):
    # 1.5 m long, longer than one person can be, so it is cut in two along its long axis.
    p = load_lidar_frontend_params()
    rng = np.random.default_rng(1)
    pts = np.vstack([_person_cloud(rng, (10.0, 0.55)), _person_cloud(rng, (10.0, -0.55))])
    h = pts[:, 2]
    cl = make_cluster(pts, h, np.arange(len(pts)))
    assert cl.extent_m > p.cluster.max_person_extent_m
    parts = split_cluster(pts, h, cl, np.zeros((0, 2)), p.cluster)
    assert len(parts) == 2 and all(c.split == "size" for c in parts)
    ys = sorted(c.centroid_w[1] for c in parts)
    assert ys[0] < -0.2 and ys[1] > 0.2


# --- pieces -----------------------------------------------------------------------------

def test_ground_plane_recovers_tilted_plane():
    rng = np.random.default_rng(0)
    n_true = np.array([0.05, -0.03, 1.0])
    n_true /= np.linalg.norm(n_true)
    xy = rng.uniform(-20, 20, (5000, 2))
    z = (0.3 - n_true[0] * xy[:, 0] - n_true[1] * xy[:, 1]) / n_true[2]
    ground = np.c_[xy, z + rng.normal(0, 0.01, len(z))]
    clutter = np.c_[rng.uniform(-5, 5, (2000, 2)), rng.uniform(0.5, 2.0, 2000)]
    plane = fit_ground_plane(np.vstack([ground, clutter]), GroundParams(),
                             np.random.default_rng(1))
    assert plane.fitted
    assert np.degrees(np.arccos(min(1.0, plane.normal @ n_true))) < 0.3
    assert abs(plane.offset_m - 0.3) < 0.01


def test_ground_plane_fallbacks():
    gp = GroundParams(fallback_height_m=-1.8)
    rng = np.random.default_rng(0)
    empty = fit_ground_plane(np.zeros((0, 3)), gp, rng)
    assert not empty.fitted and empty.offset_m == -1.8
    prev = GroundPlane(np.array([0.0, 0.0, 1.0]), 0.2, 100, True)
    wall = np.c_[np.full(500, 3.0), rng.uniform(-2, 2, 500), rng.uniform(0.5, 2, 500)]
    got = fit_ground_plane(wall, gp, rng, prev)  # a wall is no ground: keep the previous
    assert not got.fitted and got.offset_m == 0.2


def test_tracker_rejects_bad_input():
    tr = LidarTracker(load_lidar_frontend_params())
    tr.step(0.0, np.zeros((0, 3), np.float32))
    with pytest.raises(ValueError, match="increase"):
        tr.step(0.0, np.zeros((0, 3), np.float32))
    with pytest.raises(ValueError, match="shape"):
        tr.step(0.1, np.zeros((5, 2), np.float32))


def test_params_yaml_matches_defaults():
    assert load_lidar_frontend_params() == LidarFrontendParams()


def test_params_out_of_range_name_the_field(tmp_path):
    from freecap_graph.io.errors import InputError

    path = tmp_path / "lidar.yaml"
    path.write_text("cluster:\n  min_top_height_m: 3.0\n")
    with pytest.raises(InputError) as e:
        load_lidar_frontend_params(path)
    assert (e.value.path, e.value.field) == (str(path), "cluster.min_top_height_m")
    assert e.value.reason == "must be <= max_top_height_m"


def test_mot_counts_by_hand():
    def fr(tids, pids, req):
        return FrameHypotheses(np.array(tids, np.int64), np.array(pids, np.int64),
                               np.ones(len(tids)), np.array(req, np.int64))

    frames = [
        fr([0, 1], [10, 11], [10, 11]),       # two matches
        fr([0, 2], [10, 11], [10, 11]),       # person 11 now on track 2: id switch
        fr([0, 3], [10, -1], [10, 11]),       # track 3 is false, person 11 missed
        fr([0, 5], [10, 10], [10]),           # duplicate on person 10: one false positive
        fr([0, 2], [10, 12], [10]),           # person 12 present but not required: ignored
    ]
    m = mot_counts(frames)
    assert (m.num_gt, m.num_matches, m.misses, m.false_positives, m.id_switches,
            m.num_ignored) == (8, 7, 1, 2, 1, 1)
    assert m.num_false_tracks == 2  # tracks 3 and 5 never matched
    assert m.mota == pytest.approx(1 - 4 / 8)
