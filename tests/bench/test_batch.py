"""The benchmark runs end to end at a toy size and reports what it measured (slow: it
starts three local clusters)."""

from __future__ import annotations

import pytest

from freecap_graph.bench.batch import run_batch_benchmark
from freecap_graph.offline.chunked import ChunkParams


@pytest.mark.slow
def test_benchmark_reports_every_figure(tmp_path):
    res = run_batch_benchmark(sessions=2, scene="tiny", frames=10, workers=(1, 2), repeats=1,
                              long_seconds=(3.0,), long_scene="tiny", long_persons=2,
                              chunking=ChunkParams(1.5, 0.4), work_dir=tmp_path)
    runs = res["throughput"]["runs"]
    assert [r["workers"] for r in runs] == [1, 2]
    assert all(r["sessions_done"] == 2 and r["sessions_per_min"] > 0 for r in runs)
    assert "2_vs_1" in res["throughput"]["speedup"]
    (long,) = res["long"]
    assert long["chunks"] == 3 and long["states"] == 30
    assert long["chunked"]["worker_peak_rss_mb"] >= long["chunked"]["worker_baseline_rss_mb"] > 0
    assert long["single"]["peak_rss_mb"] >= long["single"]["baseline_rss_mb"] > 0
    assert long["agreement"]["joint_median_mm"] < 50


def test_windowed_long_session_benchmark_reports_both_paths():
    from freecap_graph.bench.batch import bench_windowed_session

    out = bench_windowed_session(6.0, persons=2, cameras=1, window_s=3.0, overlap_s=1.0,
                                 workers=1, run_single=True)
    w, s = out["windowed"], out["single"]
    assert w["windows"] == 3 and w["worker_peak_rss_mb"] > w["worker_baseline_rss_mb"] > 0
    assert w["tracks"] >= 2 and 0 < w["mpjpe_ps_mm"] < 200 and 0 < w["coverage"] <= 1
    assert s["peak_rss_mb"] >= s["peak_rss_after_simulation_mb"] > 0
    assert abs(s["mpjpe_ps_mm"] - w["mpjpe_ps_mm"]) < 30
