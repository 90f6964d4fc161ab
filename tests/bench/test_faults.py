"""The fault-injection suite (``freecap bench faults``): each fault changes what it names
and nothing else, on a small simulated session; the checks; the command's JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from freecap_graph.bench import fault_models as FM
from freecap_graph.bench import faults as FL
from freecap_graph.cli.main import main


@pytest.fixture(scope="module")
def session():
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    return simulate(load_scene_params("tiny").with_overrides(frames=30), 0)


def _eq(a, b) -> bool:
    return np.array_equal(a, b, equal_nan=True)


def _same_lidar(s, t) -> bool:
    a, b = s.lidar_people, t.lidar_people
    return all(_eq(getattr(a, f), getattr(b, f)) for f in
               ("timestamps_s", "track_ids", "keypoints_w", "keypoint_conf", "body_pose",
                "num_points")) and _eq(s.ground_truth.joints_w, t.ground_truth.joints_w) \
        and _eq(s.ground_truth.lidar_track_person, t.ground_truth.lidar_track_person)


def _same_camera(s, t, cid) -> bool:
    a, b = s.camera(cid).people, t.camera(cid).people
    ga, gb = s.ground_truth, t.ground_truth
    return all(_eq(getattr(a, f), getattr(b, f)) for f in
               ("timestamps_s", "track_ids", "keypoints_px", "body_pose")) and \
        _eq(ga.camera_track_person[cid], gb.camera_track_person[cid]) and \
        _eq(ga.camera_wTc[cid], gb.camera_wTc[cid])


def _changed_cameras(s, t) -> list[str]:
    return [c.camera_id for c in s.cameras if not _same_camera(s, t, c.camera_id)]


def _fingerprint(s) -> list:
    arrs = [s.lidar_people.keypoints_w, s.ground_truth.joints_w, s.scans.points_w]
    for c in s.cameras:
        arrs += [c.people.keypoints_px, c.people.timestamps_s, c.people.body_pose]
    return [a.copy() for a in arrs]


def test_every_fault_is_pure_and_seeded(session):
    before = _fingerprint(session)
    for f in FM.FAULTS:
        a, b = f.apply(session, 3), f.apply(session, 3)
        assert all(_eq(x, y) for x, y in zip(_fingerprint(a), _fingerprint(b))), f.name
        assert a is not session and (_changed_cameras(session, a) or
                                     not _same_lidar(session, a)), f.name
    assert all(_eq(x, y) for x, y in zip(before, _fingerprint(session)))


def test_false_detections_reach_their_share_and_keep_the_real_tracks(session):
    out = FM.false_camera_detections(session, 0, share=0.2)
    assert _same_lidar(session, out)
    for cam in session.cameras:
        cid, p = cam.camera_id, cam.people
        q, tp = out.camera(cid).people, out.ground_truth.camera_track_person[cid]
        M = len(p.track_ids)
        assert len(q.track_ids) > M and np.all(tp[M:] == -1)
        assert _eq(q.keypoints_px[:M], p.keypoints_px) and _eq(q.timestamps_s, p.timestamps_s)
        pres = q.present
        share = pres[tp < 0].sum() / pres.sum()
        assert 0.2 <= share < 0.3
        kp = q.keypoints_px[M:]
        on = kp[..., 2] > 0
        assert np.all((kp[on][:, 0] >= 0) & (kp[on][:, 0] < cam.intrinsics.width_px))


def test_id_switches_cut_tracks_and_keep_every_detection(session):
    assert not _changed_cameras(session, FM.camera_id_switches(session, 0, rate_per_min=0.0))
    out = FM.camera_id_switches(session, 0, rate_per_min=600.0)
    assert _same_lidar(session, out)
    for cam in session.cameras:
        cid, p = cam.camera_id, cam.people
        q, tq = out.camera(cid).people, out.ground_truth.camera_track_person[cid]
        tp = session.ground_truth.camera_track_person[cid]
        assert len(q.track_ids) > len(p.track_ids)
        assert not (q.present.sum(0) > len(p.track_ids)).any()
        for m in range(len(p.track_ids)):   # each track's detections: in itself or a piece
            rows = [m] + [k for k in range(len(p.track_ids), len(q.track_ids))
                          if tq[k] == tp[m] and (q.present[k] & p.present[m]).any()]
            got = np.where(q.present[rows][..., None, None], q.keypoints_px[rows], 0).sum(0)
            want = np.where(p.present[m][..., None, None], p.keypoints_px[m], 0)
            assert np.allclose(np.nan_to_num(got), np.nan_to_num(want))
            assert q.present[rows].sum() == p.present[m].sum()


def test_camera_dropout_removes_one_run_of_frames(session):
    out = FM.camera_dropout(session, 0, duration_s=1.0)
    (cid,) = _changed_cameras(session, out)
    assert _same_lidar(session, out)
    t0, t1 = session.camera(cid).people.timestamps_s, out.camera(cid).people.timestamps_s
    assert len(t0) - len(t1) == 30 and np.isin(t1, t0).all()
    assert np.isclose(np.diff(t1).max(), 31 / 30.0)
    assert len(out.ground_truth.camera_wTc[cid]) == len(t1)
    keep = np.isin(t0, t1)
    p, q = session.camera(cid).people, out.camera(cid).people
    tp = session.ground_truth.camera_track_person[cid]
    alive = p.present[:, keep].any(1)
    assert _eq(q.keypoints_px, p.keypoints_px[alive][:, keep])
    assert _eq(out.ground_truth.camera_track_person[cid], tp[alive])


def test_lost_sweeps_drop_frames_everywhere(session):
    out = FM.lidar_sweeps_lost(session, 0, share=0.1)
    assert not _changed_cameras(session, out)
    t0, t1 = session.lidar_people.timestamps_s, out.lidar_people.timestamps_s
    keep = np.isin(t0, t1)
    assert (~keep).sum() == 3 and keep[0] and keep[-1]
    assert _eq(out.lidar_people.keypoints_w, session.lidar_people.keypoints_w[:, keep])
    assert _eq(out.ground_truth.joints_w, session.ground_truth.joints_w[:, keep])
    assert len(out.ground_truth.smpl[0].trans) == len(t1)
    sc = out.scans
    assert sc.num_frames == len(t1) and len(sc.points_w) == sc.offsets[-1]
    f = int(np.flatnonzero(keep)[5])
    assert _eq(sc.frame(5).points_w, session.scans.frame(f).points_w)
    assert len(out.ground_truth.point_person_ids) == len(sc.points_w)


def test_wrong_association_swaps_two_tracks_over_a_stretch(session):
    out = FM.wrong_association(session, 0, duration_s=0.5)
    (cid,) = _changed_cameras(session, out)
    p, q = session.camera(cid).people.keypoints_px, out.camera(cid).people.keypoints_px
    diff = ~np.all((p == q) | (np.isnan(p) & np.isnan(q)), axis=(2, 3))      # (M, F)
    rows, frames = np.flatnonzero(diff.any(1)), np.flatnonzero(diff.any(0))
    assert len(rows) == 2 and frames.max() - frames.min() < 15
    a, b = rows
    tp = session.ground_truth.camera_track_person[cid]
    assert tp[a] != tp[b]
    assert _eq(q[a, frames], p[b, frames]) and _eq(q[b, frames], p[a, frames])


def test_clock_offset_shifts_one_camera_only(session):
    out = FM.camera_clock_offset(session, 0, offset_s=0.5)
    (cid,) = _changed_cameras(session, out)
    p, q = session.camera(cid).people, out.camera(cid).people
    assert np.allclose(q.timestamps_s - p.timestamps_s, 0.5)
    assert _eq(q.keypoints_px, p.keypoints_px)
    assert _eq(out.ground_truth.camera_times_s[cid], session.ground_truth.camera_times_s[cid])


def test_nan_keypoints_hit_their_share_and_keep_confidences(session):
    out = FM.nan_keypoints(session, 0, share=0.05)
    assert _same_lidar(session, out)
    for cam in session.cameras:
        p, q = cam.people.keypoints_px, out.camera(cam.camera_id).people.keypoints_px
        det = p[..., 2] > 0
        hit = det & np.isnan(q[..., 0])
        assert abs(hit.sum() / det.sum() - 0.05) < 0.005
        assert _eq(q[..., 2], p[..., 2]) and np.all(np.isnan(q[hit][:, 1]))
        assert _eq(q[~hit], p[~hit])


def test_frozen_frames_repeat_one_frame(session):
    out = FM.frozen_frames(session, 0, duration_s=0.5)
    (cid,) = _changed_cameras(session, out)
    p, q = session.camera(cid).people, out.camera(cid).people
    assert _eq(q.timestamps_s, p.timestamps_s)
    F = len(p.timestamps_s)

    def frozen_at(s: int) -> bool:    # frames s..s+14 show frame s, the others their own
        out = np.arange(F) < s
        out[s + 15:] = True
        return all(_eq(q.keypoints_px[:, k], p.keypoints_px[:, s]) for k in range(s, s + 15)) \
            and _eq(q.keypoints_px[:, out], p.keypoints_px[:, out])

    assert any(frozen_at(s) for s in range(F - 14))
    assert not _eq(q.keypoints_px, p.keypoints_px)


def test_reenter_gives_a_new_lidar_id_after_a_gap(session):
    out = FM.reenter_new_id(session, 0, gap_s=0.5)
    a, b = session.lidar_people, out.lidar_people
    P = len(a.track_ids)
    assert len(b.track_ids) == P + 1 and b.track_ids[-1] not in a.track_ids
    (i,) = [k for k in range(P) if not _eq(a.keypoints_w[k], b.keypoints_w[k])]
    person = out.ground_truth.lidar_track_person[-1]
    assert person == session.ground_truth.lidar_track_person[i] >= 0
    old, new = b.present[i], b.present[P]
    gap = ~old & ~new & a.present[i]
    assert 1 <= gap.sum() <= 5 and not (old & new).any()
    assert np.flatnonzero(old).max() < np.flatnonzero(gap).min() < np.flatnonzero(new).min()
    both = np.where(old[:, None, None], b.keypoints_w[i], b.keypoints_w[P])
    assert _eq(both[~gap], a.keypoints_w[i][~gap])
    g = list(out.ground_truth.person_ids).index(person)
    assert np.isnan(out.ground_truth.joints_w[g, gap]).all()
    assert _eq(np.delete(out.ground_truth.joints_w, g, 0),
               np.delete(session.ground_truth.joints_w, g, 0))
    lab = out.scans.labels
    assert (lab == b.track_ids[-1]).any() and len(lab) == len(out.scans.points_w)


def test_checks_flag_losses_and_silent_cameras():
    cam = {"ate_cm": 150.0, "status": "ok", "warned": False}
    base = {"coverage": 1.0, "cameras": {"cam0": dict(cam, ate_cm=10.0)}}
    run = {"coverage": 0.9, "cameras": {"cam0": cam}}
    lost, silent = FL._problems(run, base)
    assert lost and silent == ["cam0 150 cm"]
    assert FL._problems({"coverage": 1.0, "cameras": {"cam0": dict(cam, warned=True)}},
                        base) == ([], [])
    ok = {"ratio_ps": 1.05, "lost": [], "cameras_off_1m_without_flag": []}
    s = FL.summarise({"a": ok, "b": dict(ok, ratio_ps=1.2)})
    assert s["passed"] == ["a"] and list(s["failures"]) == ["b"] and not s["all_pass"]


def test_coverage_counts_fragments_once(session):
    lp, gt = session.lidar_people, session.ground_truth
    tp = {int(t): int(p) for t, p in zip(lp.track_ids, gt.lidar_track_person)}
    assert FL.coverage(session, lp.track_ids, lp.keypoints_w, tp) == 1.0
    half = lp.keypoints_w.copy()
    half[:, ::2] = np.nan
    assert abs(FL.coverage(session, lp.track_ids, half, tp) - 0.5) < 0.05
    ids = np.append(lp.track_ids, 99)
    j = np.concatenate([half, lp.keypoints_w[:1]])
    j[-1, ::2] = lp.keypoints_w[0, ::2]
    j[-1, 1::2] = np.nan    # a fragment of track 0's person fills its gaps: counted once
    full = FL.coverage(session, ids, j, {**tp, 99: tp[int(lp.track_ids[0])]})
    assert 0.5 < full < 1.0


def test_cli_writes_every_fault(tmp_path):
    out = tmp_path / "faults.json"
    assert main(["-q", "bench", "faults", "--scene", "tiny", "--persons", "2", "--seeds", "0",
                 "--frames", "10", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert set(res["faults"]) == set(FM.FAULT_NAMES)
    for r in list(res["faults"].values()) + [res["baseline"]]:
        assert {"mpjpe_ps_mm", "mpjpe_pst_mm", "cam_ate_cm", "cameras", "seeds"} <= set(r)
    for r in res["faults"].values():
        assert "ratio_ps" in r and set(r["seeds"]) == {"0"}
        for c in r["cameras"].values():
            assert {"ate_cm", "status", "warned"} <= set(c)
    assert res["baseline"]["mpjpe_ps_mm"] > 0
    assert {"all_pass", "passed", "failures"} <= set(res["summary"])
    assert main(["bench", "faults", "--seeds", "x"]) == 2
