"""Streaming PCM: same result as batch, online re-checks on id switches, and bounded
memory without changing the online output."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from freecap_graph.core.forked import can_fork
from freecap_graph.core.types import CameraPeople, LidarPeople
from freecap_graph.matching.alignment import align_camera_frames
from freecap_graph.matching.frame_store import slice_frames
from freecap_graph.matching.params import (
    OptMatchParams,
    PcmParams,
    StreamingParams,
    TimingParams,
)
from freecap_graph.matching.pcm import PcmCore, run_pcm
from freecap_graph.matching.streaming import StreamingPCM
from tests.matching.synth import make_scene

# a short clock-offset window so that these short streams start producing updates early,
# its backlog caught up at once and re-checks in force after 0.5 s (these streams are a few
# seconds long; the live pacing of the catch-up has its own test)
PARAMS = PcmParams(optmatch=OptMatchParams(lambda0=0.0),
                   timing=TimingParams(offset_window_s=1.0),
                   streaming=StreamingParams(backlog_frames_per_call=1000,
                                             decision_delay_frames=15))


# where a background re-check runs (a forked child needs os.fork)
WHERE = ["thread", pytest.param("process", marks=pytest.mark.skipif(not can_fork(),
                                                                      reason="needs os.fork"))]


def _streaming(params, **changes):
    return dataclasses.replace(params, streaming=dataclasses.replace(params.streaming,
                                                                     **changes))


def _lidar_slice(lp: LidarPeople, a: int, b: int) -> LidarPeople:
    return LidarPeople(lp.timestamps_s[a:b], lp.track_ids, lp.keypoints_w[:, a:b],
                       lp.keypoint_conf[:, a:b], lp.body_pose[:, a:b], lp.num_points[:, a:b])


def _camera_slice(cp: CameraPeople, a: int, b: int) -> CameraPeople:
    return CameraPeople(cp.timestamps_s[a:b], cp.track_ids, cp.keypoints_px[:, a:b],
                        cp.convention, cp.body_pose[:, a:b])


def _stream(scene, params, seed):
    """Feed LiDAR and camera frames in random interleaved chunks."""
    s = StreamingPCM(scene.camera.camera_id, scene.camera.intrinsics, "coco17", params)
    rng = np.random.default_rng(seed)
    lp, cp = scene.lidar, scene.camera.people
    il = ic = 0
    Fl, Fc = len(lp.timestamps_s), len(cp.timestamps_s)
    updates = []
    while il < Fl or ic < Fc:
        if il < Fl and (ic >= Fc or rng.random() < 0.3):
            n = int(rng.integers(1, 4))
            updates += s.push_lidar(_lidar_slice(lp, il, il + n))
            il += n
        else:
            n = int(rng.integers(1, 9))
            updates += s.push_camera(_camera_slice(cp, ic, ic + n))
            ic += n
    return s, updates


def _posed(s: StreamingPCM, scene, updates):
    """Those of ``updates`` whose camera frame is the nearest to a LiDAR frame (the frames
    posed online)."""
    t_l = scene.lidar.timestamps_s
    t = scene.camera.people.timestamps_s + s.offset.offset_s   # (the updates' clock)
    half = 0.5 * np.diff(t, prepend=t[0] - 1.0)
    near = np.min(np.abs(t[:, None] - t_l[None, :]), axis=1) <= half + 1e-9
    return [u for u in updates if near[u.frame_index]]


def _split_track(scene, m: int, at: int, new_id: int):
    """Camera track m changes its id to new_id from frame ``at`` on (an id switch)."""
    cp = scene.camera.people
    kp = np.concatenate([cp.keypoints_px, cp.keypoints_px[m:m + 1]], axis=0)
    bp = np.concatenate([cp.body_pose, cp.body_pose[m:m + 1]], axis=0)
    kp[m, at:, :, :2] = np.nan
    kp[m, at:, :, 2] = 0.0
    bp[m, at:] = np.nan
    kp[-1, :at, :, :2] = np.nan
    kp[-1, :at, :, 2] = 0.0
    bp[-1, :at] = np.nan
    ids = np.concatenate([cp.track_ids, [new_id]]).astype(np.int64)
    people = CameraPeople(cp.timestamps_s, ids, kp, cp.convention, bp)
    return dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, people=people))


def _assert_same(rb, rs):
    assert rb.associations == rs.associations
    assert rb.time_offset_s == rs.time_offset_s and rb.offset == rs.offset
    assert rb.status == rs.status and rb.diagnostics.path == rs.diagnostics.path
    assert np.array_equal(rb.trajectory.timestamps_s, rs.trajectory.timestamps_s)
    assert np.array_equal(rb.trajectory.valid, rs.trajectory.valid)
    assert np.allclose(rb.trajectory.wTc, rs.trajectory.wTc, atol=1e-9, equal_nan=True)
    assert np.allclose(rb.reproj_rms_px, rs.reproj_rms_px, atol=1e-9, equal_nan=True)
    assert np.array_equal(rb.diagnostics.votes, rs.diagnostics.votes)


@pytest.mark.parametrize("kind", ["plain", "sync", "single_sensor", "clock_offset"])
def test_streaming_equals_batch(kind):
    kw = {"plain": {}, "sync": {"sync_body_pose": True, "noise_px": 1.0},
          "single_sensor": {"camera_only": 1, "lidar_only": 1, "noise_px": 1.0},
          "clock_offset": {"clock_offset_s": -0.15, "max_speed_mps": 1.5}}[kind]
    sc = make_scene(4, 4.0, 20, **kw)
    rb = run_pcm(sc.lidar, sc.camera, PARAMS)
    s, updates = _stream(sc, PARAMS, 1)
    rs = s.finish()
    _assert_same(rb, rs)
    assert rb.pairs() == sc.gt_pairs
    assert [u.frame_index for u in updates] == list(range(len(sc.camera.people.timestamps_s)))
    assert s.finish() is not rs and s.finish().associations == rs.associations   # idempotent
    with pytest.raises(RuntimeError):
        s.push_camera(_camera_slice(sc.camera.people, 0, 1))


def test_streaming_rechecks_on_id_switch():
    sc = make_scene(3, 6.0, 21)
    m = 0
    old_id = int(sc.camera.people.track_ids[m])
    lid = next(a for a, c in sc.gt_pairs if c == old_id)
    sc = _split_track(sc, m, at=90, new_id=99)
    rb = run_pcm(sc.lidar, sc.camera, PARAMS)
    assert {(lid, old_id), (lid, 99)} <= rb.pairs()           # both fragments matched
    s, updates = _stream(sc, PARAMS, 2)
    _assert_same(rb, s.finish())
    # the new id, unpartnered, triggers a re-check once it has been seen for
    # recheck_unmatched_frames frames (not at once: one frame says little)
    sp = PARAMS.streaming
    first = 90 + sp.recheck_unmatched_frames - 1
    assert not any(u.rechecked for u in updates[91:first])
    # (it takes effect decision_delay_frames after it was due)
    assert any(u.rechecked for u in updates[
        first:first + sp.min_recheck_gap_frames + sp.decision_delay_frames + 1])
    later = [u for u in updates[90:] if (lid, 99) in
             {(a.lidar_track, a.camera_track) for a in u.associations}]
    assert later and later[0].frame_index <= 90 + PARAMS.streaming.recheck_every_frames
    posed = _posed(s, sc, updates[100:])
    assert 0.25 < len(posed) / len(updates[100:]) < 0.45        # 10 Hz of 30 fps
    assert np.mean([u.valid for u in posed]) > 0.9
    others = [u for u in updates[100:] if u not in posed]
    assert others and not any(u.valid or np.isfinite(u.wTc).any() for u in others)


def test_online_updates_before_finish():
    sc = make_scene(3, 4.0, 22)
    s, updates = _stream(sc, PARAMS, 3)
    # before the end of the stream the online associations already match the truth
    tail = updates[-30:]
    assert all({(a.lidar_track, a.camera_track) for a in u.associations} == sc.gt_pairs
               for u in tail)
    posed = _posed(s, sc, tail)
    assert len(posed) >= 9 and all(u.valid and u.reproj_rms_px < 1.0 for u in posed)


def test_summary_ends_a_stream_where_it_stands_without_a_new_decision():
    sc = make_scene(3, 4.0, 22, clock_offset_s=-0.1, max_speed_mps=1.5)
    s, updates = _stream(sc, PARAMS, 3)
    decisions = dict(s.decisions)
    summ = s.summary()
    assert summ.camera_id == sc.camera.camera_id
    assert summ.associations == s.associations == updates[-1].associations
    assert {(a.lidar_track, a.camera_track) for a in summ.associations} == sc.gt_pairs
    assert summ.time_offset_s == s.offset.offset_s != 0.0
    assert s.decisions == decisions                     # no decision was taken for it
    # hindsight (every frame) gives the same pairs here, with costs over all frames
    assert s.finish().pairs() == {(a.lidar_track, a.camera_track) for a in summ.associations}


@pytest.mark.parametrize("where", WHERE)
def test_background_clock_offset_equals_inline(where):
    """The clock offset estimated in the background (a thread or a child process) is the
    one estimated inline."""
    sc = make_scene(3, 4.0, 22, clock_offset_s=-0.15, max_speed_mps=1.5)
    inline = dataclasses.replace(PARAMS, streaming=dataclasses.replace(
        PARAMS.streaming, decision_delay_frames=0))
    s0, _ = _stream(sc, inline, 3)
    s1, ups = _stream(sc, _streaming(PARAMS, recheck_in=where), 3)
    assert s1.offset == s0.offset and abs(abs(s1.offset.offset_s) - 0.15) < 0.05
    assert any(u.valid for u in ups)              # it took effect before the stream ended
    s0.close()
    s1.close()


def test_every_frame_posed_when_asked():
    sc = make_scene(3, 4.0, 22)
    p = dataclasses.replace(PARAMS, streaming=dataclasses.replace(
        PARAMS.streaming, pose_lidar_frames_only=False))
    _, updates = _stream(sc, p, 3)
    assert all(u.valid and u.reproj_rms_px < 1.0 for u in updates[-30:])


def _first_recheck(params, scene, seed):
    s, updates = _stream(scene, params, seed)
    s.close()
    return next(u for u in updates if u.rechecked), updates


@pytest.mark.parametrize("where", WHERE)
def test_background_recheck_takes_effect_after_fixed_delay(where):
    """A re-check run in the background (a thread or a child process) gives what an
    inline one gives, exactly ``decision_delay_frames`` frames later, and the stream is
    deterministic."""
    sc = _split_track(make_scene(3, 6.0, 21), 0, at=90, new_id=99)
    # (no clock-offset estimate: it too would run in a child, and shift the stream)
    base = dataclasses.replace(PARAMS, timing=dataclasses.replace(PARAMS.timing,
                                                                  estimate_offset=False))
    inline = dataclasses.replace(base, streaming=dataclasses.replace(
        base.streaming, decision_delay_frames=0, min_recheck_gap_frames=40))
    forked = dataclasses.replace(base, streaming=dataclasses.replace(
        base.streaming, decision_delay_frames=4, min_recheck_gap_frames=40, recheck_in=where))
    u0, _ = _first_recheck(inline, sc, 2)
    u1, ups1 = _first_recheck(forked, sc, 2)
    assert u1.frame_index == u0.frame_index + 4
    assert u1.associations == u0.associations and u0.associations
    # before the forked result lands, the associations in force are the old ones
    assert ups1[u1.frame_index - 1].associations != u1.associations
    _, ups2 = _first_recheck(forked, sc, 2)
    assert [(u.frame_index, u.associations, u.rechecked) for u in ups1] == \
        [(u.frame_index, u.associations, u.rechecked) for u in ups2]


def test_streaming_rejects_out_of_order_input():
    sc = make_scene(2, 2.0, 23)
    s = StreamingPCM("cam0", sc.camera.intrinsics, "coco17", PARAMS)
    s.push_lidar(_lidar_slice(sc.lidar, 0, 5))
    with pytest.raises(ValueError):
        s.push_lidar(_lidar_slice(sc.lidar, 2, 4))
    s.push_camera(_camera_slice(sc.camera.people, 0, 5))
    with pytest.raises(ValueError):
        s.push_camera(_camera_slice(sc.camera.people, 3, 6))


@pytest.mark.parametrize("where", WHERE)
def test_background_recheck_hands_its_poses_to_the_matcher_cache(where):
    """A background re-check computes per-frame poses for its window on its snapshot;
    they come back with its result and join the matcher's cache (else every background
    re-check re-poses its whole window), and they are the poses the matcher would compute
    itself."""
    sc = _split_track(make_scene(3, 6.0, 21), 0, at=90, new_id=99)
    base = dataclasses.replace(PARAMS, timing=dataclasses.replace(PARAMS.timing,
                                                                  estimate_offset=False))
    forked = dataclasses.replace(base, streaming=dataclasses.replace(
        base.streaming, decision_delay_frames=4, min_recheck_gap_frames=40, recheck_in=where))
    s, _ = _stream(sc, forked, 2)
    s.close()
    core = s.core
    assert s.decisions and sum(s.decisions.values()) >= 2
    # the cache holds records the parent never computed: unrefined gate / rejection poses
    # (the parent only poses its online frames, refined)
    unrefined = [k for k in core.poses.records if k[2] is False]
    assert unrefined
    key = unrefined[0]
    rec = core.poses.records.pop(key)
    f, pairs, refine = key
    core.poses.compute(core.frames, pairs, np.array([f]), np.ones((len(pairs), 1), bool),
                       {f: key}, refine)
    again = core.poses.records[key]
    assert again.pose.status == rec.pose.status
    np.testing.assert_allclose(again.pose.R_cw, rec.pose.R_cw, atol=1e-9)
    np.testing.assert_allclose(again.pose.t_cw, rec.pose.t_cw, atol=1e-9)


def test_pose_cache_marks_and_merge():
    sc = make_scene(2, 3.0, 5)
    s, _ = _stream(sc, PARAMS, 1)
    s.close()
    core = s.core
    mark = core.pose_cache_mark()
    assert core.pose_cache_since(mark) == []
    before = dict(core.poses.records)
    core.poses.records[("x",)] = (1,)
    assert core.pose_cache_since(mark) == [(("x",), (1,))]
    # merging keeps a record already there (records are a pure function of their key)
    core.merge_pose_cache([(("x",), (2,)), (("y",), (3,))])
    assert core.poses.records[("x",)] == (1,) and core.poses.records[("y",)] == (3,)
    assert all(core.poses.records[k] is v for k, v in before.items())


# --- bounded memory (streaming.retain_all_frames off) -------------------------------------

# a short re-check window (and frequent re-checks) so that a 10-12 s stream is many windows
SHORT = _streaming(PARAMS, recheck_window_frames=40, recheck_every_frames=30,
                   recheck_unmatched_frames=15)


def _key(u):
    return (u.frame_index, u.timestamp_s, u.wTc.tobytes(), u.valid,
            np.float64(u.reproj_rms_px).tobytes(), u.associations, u.rechecked)


@pytest.mark.parametrize("delay,where", [(0, "thread"), (4, "thread"), pytest.param(
    4, "process", marks=pytest.mark.skipif(not can_fork(), reason="needs os.fork"))])
def test_forgetting_leaves_every_frame_update_unchanged(delay, where):
    """retain_all_frames off gives the same updates, bit for bit, as keeping everything:
    inline re-checks (delay 0) and background ones (a thread, a child process), with the
    clock offset estimated, a backlog (the random chunks let camera frames wait for LiDAR),
    an id switch and people seen by one sensor only."""
    sc = make_scene(3, 10.0, 21, camera_only=1, lidar_only=1, noise_px=1.0)
    sc = _split_track(sc, 0, at=90, new_id=99)
    on = _streaming(SHORT, decision_delay_frames=delay, recheck_in=where)
    off = _streaming(on, retain_all_frames=False)
    s_on, u_on = _stream(sc, on, 5)
    s_off, u_off = _stream(sc, off, 5)
    assert len(u_on) == len(sc.camera.people.timestamps_s)
    assert [_key(u) for u in u_on] == [_key(u) for u in u_off]
    assert sum(u.rechecked for u in u_on) >= 5 and sum(u.valid for u in u_on) > 50
    assert s_off.decisions == s_on.decisions
    # (and it did forget: frames, and LiDAR frames)
    assert s_off.core.first_frame > 200 and s_on.core.first_frame == 0
    assert len(s_off._lidar.times) < len(s_on._lidar.times) // 4
    assert s_off.summary() == s_on.summary()
    with pytest.raises(RuntimeError, match="retain_all_frames"):
        s_off.finish()
    s_on.close()


def _live(scene, params, check):
    """Feed the stream as a live capture would: each LiDAR frame after the camera frames up
    to its time; ``check(s)`` after every push."""
    s = StreamingPCM(scene.camera.camera_id, scene.camera.intrinsics, "coco17", params)
    lp, cp = scene.lidar, scene.camera.people
    ic, updates = 0, []
    for il in range(len(lp.timestamps_s)):
        ic1 = int(np.searchsorted(cp.timestamps_s, lp.timestamps_s[il], side="right"))
        if ic1 > ic:
            updates += s.push_camera(_camera_slice(cp, ic, ic1))
            ic = ic1
            check(s)
        updates += s.push_lidar(_lidar_slice(lp, il, il + 1))
        check(s)
    return s, updates


def _held(s: StreamingPCM) -> dict[str, int]:
    """How much per-frame state the matcher holds."""
    core = s.core
    cache_frames = {k[0] for k in core.poses.records}
    assert not cache_frames or min(cache_frames) >= core.first_frame
    assert all(f >= core.first_frame for f in core.matches)
    pres = (core.lidar_presence, core.camera_presence)
    return {
        "frames": core.num_frames - core.first_frame,
        "chunk_frames": sum(cf.num_frames for cf in core.frames.chunks),
        "stamps": sum(len(t) for t in core.frames.times),
        "optmatch": len(core.matches),
        "cache_frames": len(cache_frames),
        "cache": len(core.poses.records),
        "mirror": core.stats.mirror_memo_size,
        "per_frame": max(len(p._per_frame) for p in pres),
        "columns": max(p._a.shape[1] for p in pres),
        "rows": max(len(p.rows) for p in pres),
        "lidar": len(s._lidar.times),
    }


def test_retained_state_is_bounded_by_the_recheck_window():
    """A stream 9 re-check windows long (new camera ids appear along it) holds at most a
    window and a tenth of frames, and so on; with everything kept it holds them all."""
    sc = make_scene(3, 12.0, 22, noise_px=1.0)
    sc = _split_track(sc, 0, at=90, new_id=99)
    sc = _split_track(sc, 1, at=200, new_id=98)
    sp = SHORT.streaming
    W = sp.recheck_window_frames
    F = len(sc.camera.people.timestamps_s)
    assert F >= 8 * W
    # a window, the step it is freed in, and one push of camera frames (a LiDAR period)
    bound = W + W // 10 + 4
    peak: dict[str, int] = {}

    def check(s):
        for k, v in _held(s).items():
            # (LiDAR frames are all kept until the clock offset, which reads them, is fixed)
            if k != "lidar" or s.offset is not None:
                peak[k] = max(peak.get(k, 0), v)

    s, updates = _live(sc, _streaming(SHORT, retain_all_frames=False), check)
    assert len(updates) == F and sum(u.valid for u in updates) > F // 4
    assert peak["frames"] <= bound
    assert peak["chunk_frames"] <= bound and peak["stamps"] <= bound
    assert peak["per_frame"] <= bound and peak["columns"] <= 256
    assert peak["optmatch"] <= bound // SHORT.optmatch.stride_frames + 1
    assert peak["cache_frames"] <= bound and peak["cache"] <= 4 * bound
    assert peak["rows"] <= 4                  # 3 tracks in view (the old ids are dropped)
    assert peak["mirror"] <= 3 * 5
    assert peak["lidar"] <= 3
    held = _held(s)
    s.close()
    # the same stream with everything kept holds it all
    s_all, u_all = _live(sc, SHORT, lambda s: None)
    assert [_key(u) for u in u_all] == [_key(u) for u in updates]
    full = _held(s_all)
    s_all.close()
    assert full["frames"] == full["chunk_frames"] == full["per_frame"] == F
    assert full["columns"] >= F and full["lidar"] == len(sc.lidar.timestamps_s)
    assert full["cache_frames"] > 1.5 * bound and full["rows"] == 5
    assert held["frames"] <= bound < full["frames"]


def test_forget_before_keeps_windowed_results():
    """PcmCore.forget_before: frames, poses and decisions on windows inside the frames
    held are exactly those of a core that keeps everything; earlier frames raise."""
    sc = make_scene(3, 6.0, 24, camera_only=1, lidar_only=1, noise_px=1.0)
    sc = _split_track(sc, 0, at=70, new_id=99)
    cam = sc.camera
    cf = align_camera_frames(sc.lidar, cam.people, cam.intrinsics, PARAMS)
    F = cf.num_frames
    ref = PcmCore(cam.camera_id, cam.intrinsics, PARAMS)
    ref.ingest(cf)
    ref.ensure_optmatch()
    core = PcmCore(cam.camera_id, cam.intrinsics, PARAMS)
    a = 0
    for n in [7, 1, 30, 13, 25, 40, 9] + [F]:           # chunks: forgetting splits some
        if a < F:
            core.ingest(slice_frames(cf, a, min(F, a + n)))
            core.ensure_optmatch()
            a += n
    W = 50
    for f0 in [37, 38, 51, 90, 91, 120]:
        core.forget_before(f0)
        assert core.first_frame == f0
        assert len(core.timestamps()) == F - f0
        assert np.array_equal(core.timestamps(), ref.timestamps()[f0:])
        for f in (f0, f0 + 11, F - 1):
            assert core.frame_time(f) == ref.frame_time(f)
            fi, fr = core.frame_inputs(f), ref.frame_inputs(f)
            assert all(np.array_equal(x, y, equal_nan=True)
                       for x, y in zip(fi, fr))
        for window in (range(f0, min(F, f0 + W)), range(f0 + 5, F)):
            d, dr = core.decide(window), ref.decide(window)
            assert d.pairs == dr.pairs and d.pairs
            assert core.associations(d) == ref.associations(dr)
            for name in ("status", "R_cw", "t_cw", "rms_px", "mean_err_m"):
                assert np.array_equal(getattr(d.eval.poses, name),
                                      getattr(dr.eval.poses, name)[f0:], equal_nan=True)
            assert np.array_equal(d.eval.poses.pair_err_m, dr.eval.poses.pair_err_m[:, f0:],
                                  equal_nan=True)
            assert d.diagnostics.path == dr.diagnostics.path
            assert d.diagnostics.optmatch_frames == dr.diagnostics.optmatch_frames
            assert np.array_equal(d.diagnostics.similarity, dr.diagnostics.similarity,
                                  equal_nan=True)
            assert np.array_equal(d.diagnostics.votes, dr.diagnostics.votes)
            f = window.stop - 1
            p, pr = core.frame_pose(f, list(d.pairs)), ref.frame_pose(f, list(d.pairs))
            assert p[0] == pr[0] and all(np.array_equal(x, y, equal_nan=True)
                                         for x, y in zip(p[1], pr[1]))
        # the mirrored body-pose similarity (from the frames held and the sums of those
        # forgotten) of every pair, including tracks that ended before f0
        pairs = [(int(a), int(b)) for a in sc.lidar.track_ids for b in
                 cam.people.track_ids]
        m = core.mirrored_similarity(pairs)
        assert np.isfinite(m).sum() >= len(pairs) - 4
        assert np.array_equal(m, ref.mirrored_similarity(pairs), equal_nan=True)
    with pytest.raises(IndexError):
        core.frame_time(f0 - 1)
    with pytest.raises(IndexError):
        core.frame_pose(f0 - 1, list(d.pairs))
    with pytest.raises(IndexError):
        core.decide(range(f0 - 1, F))
    with pytest.raises(RuntimeError):
        core.decide()
    core.forget_before(f0 - 10)                              # (never goes back)
    assert core.first_frame == f0


def test_forget_before_keeps_contests_and_completion():
    """The contest and completion steps (which pose and read frames by column of the
    presence matrices) give what a core that keeps everything gives: a LiDAR-only person
    tied in the votes with the true partner of a camera track, everyone with the same body
    pose, on a window after forgotten frames (as in test_contest.py)."""
    sc = make_scene(4, 4.0, 11, sync_body_pose=True, lidar_only=1, noise_px=1.0,
                    lidar_noise_m=0.01)
    a, b = min(sc.gt_pairs)
    x = int(max(set(sc.lidar.track_ids.tolist()) - {p for p, _ in sc.gt_pairs}))
    clear = sorted(sc.gt_pairs - {(a, b)})
    cand = sorted(clear + [(x, b)])
    cam = sc.camera
    cf = align_camera_frames(sc.lidar, cam.people, cam.intrinsics, PARAMS)
    F = cf.num_frames
    window = range(50, F)
    out = []
    for f0 in (0, 40):
        core = PcmCore(cam.camera_id, cam.intrinsics, PARAMS)
        core.ingest(cf)
        core.forget_before(f0)
        lids, cids, pl, pc = core.presence()                # restricted to the window
        inside = np.zeros(pl.shape[1], bool)
        inside[window.start - f0:window.stop - f0] = True
        pl, pc = pl & inside, pc & inside
        votes = np.zeros((len(lids), len(cids)), np.int64)
        for (p, m), v in {**{pr: 6 for pr in clear}, (x, b): 3, (a, b): 3}.items():
            votes[np.searchsorted(lids, p), np.searchsorted(cids, m)] = v
        cop = np.full(votes.shape, 6, np.int64)
        S, _ = core.c_init(lids, cids, pl, pc)
        pairs, changed = core.resolve_contested(cand, votes, cop, S, lids, cids, pl, pc)
        ev = core.evaluate(clear, lids, cids, pl, pc, np.arange(window.start, window.stop))
        out.append((pairs, changed, core.completion_costs(ev, lids, cids, pl, pc)))
    (p0, ch0, c0), (p1, ch1, c1) = out
    assert set(p0) == sc.gt_pairs and ch0 == [(x, b)]
    assert p1 == p0 and ch1 == ch0
    assert np.isfinite(c0).sum() >= 16 and np.array_equal(c0, c1, equal_nan=True)


def test_backlog_is_caught_up_a_few_frames_per_call():
    """The frames that waited for the clock offset (3 s here: ~90 frames) are taken
    backlog_frames_per_call per call beyond those pushed since the offset was fixed, not
    all at once (a stall of a live stream), and the matcher then catches up."""
    sc = make_scene(3, 10.0, 20)
    sp = dataclasses.replace(PARAMS.streaming, backlog_frames_per_call=4)
    params = dataclasses.replace(PARAMS, streaming=sp,
                                 timing=dataclasses.replace(PARAMS.timing, offset_window_s=3.0))
    s = StreamingPCM(sc.camera.camera_id, sc.camera.intrinsics, "coco17", params)
    lp, cp = sc.lidar, sc.camera.people
    t_l, t_c = lp.timestamps_s, cp.timestamps_s
    ic, sizes = 0, []
    for il in range(len(t_l)):
        j = int(np.searchsorted(t_c, t_l[il], side="right"))
        n = len(s.push_camera(_camera_slice(cp, ic, j))) if j > ic else 0
        ic = j
        n += len(s.push_lidar(_lidar_slice(lp, il, il + 1)))
        if s.offset is not None:
            sizes.append(n)
    # per LiDAR frame: two calls, each at most 4 + the ~3 frames pushed since the last
    # (and the last 2 re-check gaps, which go online together)
    bound = 2 * (sp.backlog_frames_per_call + 3) + 2 * sp.min_recheck_gap_frames
    assert max(sizes) <= bound, (max(sizes), bound)
    processed = sum(sizes)
    assert processed > 200                                    # the backlog went through
    assert len(s._pending) <= 2 * sp.min_recheck_gap_frames   # and it caught up


@pytest.mark.skipif(not can_fork(), reason="needs os.fork")
def test_thread_and_process_rechecks_give_the_same_stream():
    """Where a background re-check runs does not change a single update: the thread
    decides on a snapshot of the matcher taken when it is due, the child on the fork's
    copy, while the matcher goes on ingesting, posing and forgetting."""
    sc = make_scene(3, 10.0, 21, camera_only=1, lidar_only=1, noise_px=1.0)
    sc = _split_track(sc, 0, at=90, new_id=99)
    p = _streaming(SHORT, decision_delay_frames=4, retain_all_frames=False)
    s_t, u_t = _stream(sc, _streaming(p, recheck_in="thread"), 5)
    s_p, u_p = _stream(sc, _streaming(p, recheck_in="process"), 5)
    assert sum(u.rechecked for u in u_t) >= 5
    assert [_key(u) for u in u_t] == [_key(u) for u in u_p]
    assert s_t.summary() == s_p.summary()


def test_recheck_in_is_validated():
    with pytest.raises(ValueError, match="recheck_in"):
        StreamingParams(recheck_in="gpu")


def test_snapshot_decides_as_the_core_did_when_it_was_taken():
    """PcmCore.snapshot: a decision on it, after the core has gone on ingesting frames,
    running OptMatch, posing with other pairs and forgetting the window's first frames,
    equals the decision the core took at the snapshot; and the core is unchanged by it."""
    sc = make_scene(3, 6.0, 24, camera_only=1, lidar_only=1, noise_px=1.0)
    sc = _split_track(sc, 0, at=70, new_id=99)
    cam = sc.camera
    # (no C_init gate: the decision goes through OptMatch's votes, which the core keeps
    # adding to after the snapshot)
    params = dataclasses.replace(PARAMS, gate=dataclasses.replace(PARAMS.gate, enabled=False))
    cf = align_camera_frames(sc.lidar, cam.people, cam.intrinsics, params)
    F, half = cf.num_frames, cf.num_frames // 2
    core = PcmCore(cam.camera_id, cam.intrinsics, params)
    core.ingest(slice_frames(cf, 0, half))
    core.ensure_optmatch()
    window = range(half - 50, half)
    snap = core.snapshot()
    d_then = core.decide(window)
    # the core goes on: more frames and OptMatch votes, poses, forgetting
    core.ingest(slice_frames(cf, half, F))
    core.ensure_optmatch()
    for f in range(half, F, 7):
        core.frame_pose(f, list(d_then.pairs))
    core.forget_before(window.start + 20)
    cache, grid = dict(core.poses.records), {n: a.copy() for n, a in core.stats.grid._a.items()}
    d = snap.decide(window)
    assert d.pairs == d_then.pairs and d.pairs
    assert snap.associations(d) == core.associations(d_then)
    for name in ("status", "R_cw", "t_cw", "rms_px", "mean_err_m", "pair_err_m"):
        assert np.array_equal(getattr(d.eval.poses, name), getattr(d_then.eval.poses, name),
                              equal_nan=True)
    dg, dt = d.diagnostics, d_then.diagnostics
    assert dg.path == dt.path == "optmatch" and dg.votes.sum() > 0
    for name in ("votes", "copresent", "similarity"):
        assert np.array_equal(getattr(dg, name), getattr(dt, name), equal_nan=True)
    assert dg.optmatch_frames == dt.optmatch_frames
    assert snap.num_frames == half and core.num_frames == F
    # (and the core's sums did move on: a decision sharing them would have seen it)
    lids, cids = dt.lidar_ids, dt.camera_ids
    assert not np.array_equal(core.stats.grid.get("votes", lids, cids), dt.votes)
    # the snapshot's work did not reach the core
    assert core.poses.records == cache and all(np.array_equal(grid[n], a)
                                             for n, a in core.stats.grid._a.items())


def test_a_stale_background_recheck_gives_the_same_stream(monkeypatch):
    """The thread's snapshot at its most stale: each background job runs only when its
    result is asked for (frames later, after the matcher ingested, posed and forgot
    meanwhile). The stream equals the one with jobs run at once, inline at the moment
    they are due (a forked child's view)."""
    import freecap_graph.matching.streaming as streaming

    class Lazy:
        def __init__(self, fn, apply_at=0.0, cset=None):
            self.fn, self.apply_at, self.cset = fn, apply_at, cset or set()

        def done(self):
            return True

        def result(self, raise_errors=False):
            return self.fn()

    class Eager(Lazy):
        def __init__(self, fn, apply_at=0.0, cset=None):
            super().__init__(fn, apply_at, cset)
            self.value = fn()

        def result(self, raise_errors=False):
            return self.value

    sc = make_scene(3, 10.0, 21, camera_only=1, lidar_only=1, noise_px=1.0)
    sc = _split_track(sc, 0, at=90, new_id=99)
    p = _streaming(SHORT, decision_delay_frames=4, retain_all_frames=False, recheck_in="thread")
    out = []
    for cls in (Eager, Lazy):
        monkeypatch.setattr(streaming, "Background", cls)
        s, ups = _stream(sc, p, 5)
        out.append(([_key(u) for u in ups], s.summary()))
        assert sum(u.rechecked for u in ups) >= 5
    assert out[0] == out[1]
