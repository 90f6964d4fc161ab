"""Live replay of a recorded session (``OnlineParams.replay_speed``) and the online bench."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from freecap_graph.bench.graph import _simulate, run_online_benchmark
from freecap_graph.online.inputs import OnlineParams
from freecap_graph.pipeline.streaming import run_streaming


@pytest.fixture(scope="module")
def session():
    return _simulate("tiny", 2, 1, 30, 0)


def test_live_replay_is_paced_and_counts_latency_from_arrival(session):
    speed = 4.0
    t0 = time.perf_counter()
    live = run_streaming(session, online=OnlineParams(replay_speed=speed)).result
    wall = time.perf_counter() - t0
    t_l = session.lidar_people.timestamps_s
    # frames arrive at their stamps / speed: the replay cannot end before the last one
    assert wall >= (t_l[-1] - t_l[0]) / speed
    fast = run_streaming(session, online=OnlineParams(replay_speed=0.0)).result
    # same data in the same order: the same estimates, whatever the pacing
    assert np.allclose(live.joints.joints_w, fast.joints.joints_w, equal_nan=True)
    assert np.all(live.latency_ms > 0) and np.all(np.isfinite(live.latency_ms))


def test_replay_speed_must_not_be_negative():
    with pytest.raises(ValueError, match="replay_speed"):
        OnlineParams(replay_speed=-1.0)


def test_online_bench_reports_live_and_fast_figures():
    out = run_online_benchmark("tiny", 2, [1], 30, [0])
    on, off = out["online"], out["offline"]
    for k in ("realtime_factor", "realtime_factor_with_smpl", "p50_ms", "p99_ms", "max_ms",
              "asap_p50_ms", "asap_p99_ms", "peak_rss_mb", "mpjpe_ps_mm"):
        assert k in on and math.isfinite(on[k]), k
    # 3 s is shorter than the clock-offset window: the camera never joins, so no ATE
    assert "cam_ate_cm" in on
    assert on["realtime_factor"] >= on["realtime_factor_with_smpl"] > 0
    assert on["p50_ms"] <= on["p99_ms"] <= on["max_ms"]
    assert on["peak_rss_mb"] >= on["rss_before_mb"]
    if math.isfinite(on["peak_tree_pss_mb"]):     # (Linux)
        assert on["peak_tree_pss_mb"] >= on["tree_pss_before_mb"] > 0 and on["processes"] >= 1
    assert math.isfinite(off["mpjpe_ps_mm"])
