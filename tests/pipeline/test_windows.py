"""Long sessions as windows: owned ranges partition the session, stitching is exact where
windows agree, and on a session that still fits one solve the windowed result is close to
it (measured: humanm3_like, 4 people, 2 cameras, 20 s, seed 3, 8 s windows with 2 s
overlap: MPJPE PS 48.7 windowed vs 47.8 mm whole; joints median 10.6 mm apart)."""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from freecap_graph.core.types import CameraTrajectory, JointEstimates
from freecap_graph.pipeline.windows import (
    WindowResult,
    run_windows,
    stitch_windows,
    window_jobs,
)


def _window(t0, n, tracks, value):
    t = t0 + np.arange(n) / 10.0
    J = np.broadcast_to(value, (len(tracks), n, 24, 3)).copy()
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = value
    return WindowResult("w", JointEstimates(t, np.array(tracks), J),
                        {"cam0": CameraTrajectory(t, T, np.ones(n, bool))}, {}, {})


def test_stitch_is_exact_where_windows_agree_and_blends_in_overlaps():
    a = _window(0.0, 50, [1, 2], 1.0)
    b = _window(4.0, 50, [2, 3], 1.0)
    st = stitch_windows([a, b], 10.0)
    assert len(st.timestamps_s) == 90
    assert set(st.tracks) == {1, 2, 3}
    s2, J2 = st.tracks[2].first_index, st.tracks[2].joints_w
    assert s2 == 0 and len(J2) == 90 and np.allclose(J2, 1.0)
    assert st.tracks[3].first_index == 40 and st.tracks[1].joints_w.shape[0] == 50
    cam = st.cameras["cam0"]
    assert np.allclose(cam.wTc[:, 0, 3], 1.0) and cam.valid.all()
    # disagreeing windows: each owns its edge, the overlap's middle is a ramp between them
    b2 = _window(4.0, 50, [2], 3.0)
    J = stitch_windows([a, b2], 10.0).tracks[2].joints_w
    x = J[:, 0, 0]
    assert np.allclose(x[:42], 1.0) and np.allclose(x[48:], 3.0)
    assert np.all(np.diff(x[40:50]) >= 0) and 1.0 < x[45] < 3.0


def test_owned_ranges_split_overlaps_in_the_middle():
    class W:
        def __init__(self, t0, n):
            self.lidar_people = type("L", (), {"timestamps_s": t0 + np.arange(n) / 10.0})

    jobs = list(window_jobs([W(0.0, 50), W(4.0, 50), W(8.0, 40)]))
    owns = [o for _, o in jobs]
    assert owns[0][0] == -np.inf and owns[-1][1] == np.inf
    assert owns[0][1] == owns[1][0] == pytest.approx((4.0 + 4.9) / 2)
    assert owns[1][1] == owns[2][0] == pytest.approx((8.0 + 8.9) / 2)
    assert list(window_jobs([])) == []


@pytest.fixture(scope="module")
def small_windows():
    from freecap_graph.sim.params import load_scene_params

    p = load_scene_params("humanm3_like").with_overrides(persons=3, cameras=2, frames=120)
    return dataclasses.replace(p, lidar=dataclasses.replace(p.lidar, save_points="none"))


def test_windowed_solve_is_close_to_the_whole_solve_and_executor_independent(small_windows):
    from freecap_graph.evaluation.session_eval import evaluate_joints
    from freecap_graph.pipeline.stages import PipelineParams, run_pipeline
    from freecap_graph.sim.simulate import simulate, simulate_windows

    st, res = run_windows(simulate_windows(small_windows, 3, 6.0, 2.0), map_fn=map)
    assert len(res) == 3 and np.isfinite(st.mpjpe_ps_mm) and st.coverage > 0.5
    with ThreadPoolExecutor(2) as ex:
        st2, _ = run_windows(simulate_windows(small_windows, 3, 6.0, 2.0), map_fn=ex.map)
    assert st2.mpjpe_ps_mm == st.mpjpe_ps_mm
    for t, tr in st.tracks.items():
        np.testing.assert_array_equal(st2.tracks[t].joints_w, tr.joints_w)
    session = simulate(small_windows, 3)
    whole = run_pipeline(session, "offline", PipelineParams(run_smpl=False, chunking=None))
    rep = evaluate_joints(whole.joints, session.ground_truth, 0.1)
    assert abs(st.mpjpe_ps_mm - rep.mpjpe_ps_mm) < 10.0
    # every whole-solve track with estimates is in the stitched result, close to it
    d = []
    for i, tid in enumerate(whole.joints.track_ids):
        ok_w = np.isfinite(whole.joints.joints_w[i]).all((-1, -2))
        if ok_w.sum() < 10:
            continue
        assert int(tid) in st.tracks
        a, J = st.tracks[int(tid)].first_index, st.tracks[int(tid)].joints_w
        F = whole.joints.joints_w[i, a:a + len(J)]
        ok = np.isfinite(F).all((1, 2)) & np.isfinite(J).all((1, 2))
        d.append(np.linalg.norm(F[ok] - J[ok], axis=-1).ravel())
    assert np.median(np.concatenate(d)) < 0.03


def _cli(*args):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "freecap_graph.cli.main", "-q", *args],
                          capture_output=True, text=True)


def test_cli_writes_windows_and_runs_them(tmp_path):
    import json

    sess, out = tmp_path / "long", tmp_path / "res"
    r = _cli("simulate", "--scene", "humanm3_like", "--persons", "3", "--cameras", "2",
             "--frames", "100", "--window-s", "5", "--overlap-s", "1.5", "--seed", "3",
             "--out", str(sess))
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in sess.iterdir()) == ["w000", "w001", "w002"]
    outs = {}
    for workers in ("1", "2"):
        o = tmp_path / f"res{workers}"
        r = _cli("run", str(sess), "--windows", "--workers", workers, "--out", str(o))
        assert r.returncode == 0, r.stderr
        files = json.loads((o / "result.json").read_text())["files"]
        assert all((o / f).is_file() for f in files)
        rep = json.loads((o / "report.json").read_text())
        assert rep["windows"] == 3 and 0 < rep["metrics"]["joints"]["mpjpe_ps_mm"] < 150
        tracks = sorted(f for f in files if f.startswith("people/"))
        z = np.load(o / tracks[0])
        assert z["joints_w"].shape == (len(z["timestamps_s"]), 24, 3)
        assert np.all(np.diff(z["timestamps_s"]) > 0) and z["valid"].any()
        outs[workers] = {f: np.load(o / f)["joints_w"] for f in tracks}
    assert outs["1"].keys() == outs["2"].keys()
    for f in outs["1"]:
        np.testing.assert_array_equal(outs["1"][f], outs["2"][f])
    # user mistakes: no windows inside, or an option windows do not support
    r = _cli("run", str(tmp_path), "--windows", "--out", str(out))
    assert r.returncode == 2 and "no window folders" in r.stderr and "Traceback" not in r.stderr
    r = _cli("run", str(sess), "--windows", "--mode", "online", "--out", str(out))
    assert r.returncode == 2 and "--windows" in r.stderr
