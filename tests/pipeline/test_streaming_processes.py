"""The cameras' streaming matchers in forked processes beside the estimator
(``OnlineParams.matcher_processes``): same output as in one process, clear failures."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from freecap_graph.bench.graph import _simulate
from freecap_graph.core.forked import can_fork
from freecap_graph.matching.params import PcmParams, TimingParams
from freecap_graph.online.inputs import OnlineParams
from freecap_graph.pipeline import streaming as S

pytestmark = pytest.mark.skipif(not can_fork(), reason="needs os.fork")


@pytest.fixture(scope="module")
def session():
    return _simulate("tiny", 2, 3, 80, 0)


# a short clock-offset window, so that the cameras join early in this 8 s stream
PCM = PcmParams(timing=TimingParams(offset_window_s=2.0))


def _run(session, n, **kw):
    return S.run_streaming(session, online=OnlineParams(matcher_processes=n, **kw),
                           pcm_params=PCM)


def test_processes_give_the_same_stream_as_one_process(session):
    run0, run2 = _run(session, 0), _run(session, 2)
    r0, f0, s0 = run0.result, run0.matchers, run0.stats
    r2, f2, s2 = run2.result, run2.matchers, run2.stats
    assert r0.stats["matcher_processes"] == 0 and r2.stats["matcher_processes"] == 2
    assert s0.camera_join_frame and s0.camera_join_frame == s2.camera_join_frame
    assert s0.late_camera_frames == s2.late_camera_frames
    assert s0.association_changes == s2.association_changes
    np.testing.assert_array_equal(r0.joints.joints_w, r2.joints.joints_w)
    np.testing.assert_array_equal(r0.joints_newest.joints_w, r2.joints_newest.joints_w)
    for a, b in zip(r0.cameras, r2.cameras):
        np.testing.assert_array_equal(a.wTc, b.wTc)
        np.testing.assert_array_equal(a.valid, b.valid)
    assert list(f0) == list(f2) == [c.camera_id for c in session.cameras]
    assert all(f0[c].associations == f2[c].associations for c in f0)
    # at least one camera was posed, so the comparison covered the camera path
    assert any(c.valid.any() for c in r0.cameras)
    assert np.all(r2.latency_ms > 0)


def test_more_processes_than_cameras_uses_one_per_camera(session):
    one = dataclasses.replace(session, cameras=session.cameras[:1])
    r = _run(one, 4).result
    assert r.stats["matcher_processes"] == 1


def test_a_failing_matcher_process_raises_a_clear_error(session, monkeypatch):
    def boom(self, k):
        if k == 5:
            raise ValueError("broken camera feed")
    monkeypatch.setattr(S._CameraFeed, "advance", boom)
    with pytest.raises(RuntimeError, match="camera matcher process failed(.|\n)*broken camera feed"):
        _run(session, 2)


def test_matcher_processes_must_not_be_negative():
    with pytest.raises(ValueError, match="matcher_processes"):
        OnlineParams(matcher_processes=-1)


def _stream_in_daemon(session, q):
    r = S.run_streaming(session, online=OnlineParams(matcher_processes=2), pcm_params=PCM).result
    q.put((r.stats["matcher_processes"], r.joints.joints_w))


def test_a_daemonic_process_runs_the_matchers_itself(session):
    """Batch workers are daemonic and may not start processes: the stream still runs,
    with the matchers in the worker, and gives the same output."""
    import multiprocessing as mp
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    pr = ctx.Process(target=_stream_in_daemon, args=(session, q), daemon=True)
    pr.start()
    n, joints = q.get(timeout=120)
    pr.join(timeout=30)
    assert n == 0
    r0 = _run(session, 0).result
    np.testing.assert_array_equal(joints, r0.joints.joints_w)
