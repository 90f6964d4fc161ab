"""Quality flags in every result: each camera's status (ok / degraded / dropped) with its
reasons and each track's association confidence, in result.json, report.json, report.md
and ``freecap run``'s log; a camera whose associations are all low-confidence is dropped
before the graph, and says so."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from freecap_graph.core.types import Association, CameraTrajectory, JointEstimates
from freecap_graph.evaluation.quality import QualityParams
from freecap_graph.io.session import write_session
from freecap_graph.pipeline.outputs import write_result
from freecap_graph.pipeline.stages import PipelineParams, PipelineResult, run_pipeline


def _still(n: int) -> CameraTrajectory:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 2, 3] = 1.6
    return CameraTrajectory(np.arange(n) / 30.0, T, np.arange(n) < n // 4)


def test_statuses_and_track_confidences_in_every_result_file(tmp_path):
    t = np.arange(5) / 10.0
    joints = JointEstimates(t, np.array([0, 1], np.int64), np.zeros((2, 5, 24, 3)))
    good = CameraTrajectory(np.arange(90) / 30.0, _still(90).wTc, np.ones(90, bool))
    res = PipelineResult(
        "offline", joints, None, {"cam0": good, "cam1": _still(90)}, {},
        {"cam0": (Association(0, 0, 0.05, 1.0), Association(1, 2, 0.04, 0.25)),
         "cam1": (Association(1, 0, 0.05, 0.9),)},
        {"cam0": 0.0, "cam1": 0.0}, None, {"total": 0.0}, {},
        dropped_cameras={"cam2": ("every association below confidence 0.2 (best 0.05)",)})
    session = SimpleNamespace(name="s", cameras=[SimpleNamespace(camera_id=c)
                                                 for c in ("cam0", "cam1", "cam2")])
    out = write_result(res, session, tmp_path / "r")
    for name in ("result.json", "report.json"):
        m = json.loads((out / name).read_text())
        st = m["camera_status"]
        assert list(st) == ["cam0", "cam1", "cam2"]
        assert st["cam0"]["status"] == "ok" and st["cam0"]["reasons"] == []
        assert st["cam1"]["status"] == "degraded"
        assert st["cam1"]["reasons"][0].startswith("too few valid frames (22 of 90")
        assert st["cam2"] == {"status": "dropped", "reasons": [
            "every association below confidence 0.2 (best 0.05)"], "valid_frac": None,
            "confidence": None, "associations": 0, "plausible": None}
        assert m["track_confidence"] == {"0": {"cam0": 1.0}, "1": {"cam0": 0.25, "cam1": 0.9}}
    md = (out / "report.md").read_text()
    assert "## Camera status" in md and "| cam2 | dropped | - | - | every association" in md
    assert "| cam1 | degraded | 24% |" in md
    assert "| 1 | 0.25 | 0.90 | - |" in md


def _short_view(session, camera: int, a: int, b: int):
    """``session`` with camera ``camera`` seeing people in its frames a..b-1 only."""
    cams = list(session.cameras)
    pp = cams[camera].people
    kp, bp = pp.keypoints_px.copy(), pp.body_pose.copy()
    gone = np.ones(kp.shape[1], bool)
    gone[a:b] = False
    kp[:, gone, :, :2], kp[:, gone, :, 2], bp[:, gone] = np.nan, 0.0, np.nan
    cams[camera] = dataclasses.replace(cams[camera], people=dataclasses.replace(
        pp, keypoints_px=kp, body_pose=bp))
    return dataclasses.replace(session, cameras=tuple(cams))


@pytest.fixture(scope="module")
def glimpse(tmp_path_factory):
    """A tiny 6 s session whose cam1 sees the people for 11 frames (0.37 s) only: PCM
    pairs it on those, at a confidence below 0.2."""
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    s = _short_view(simulate(load_scene_params("tiny").with_overrides(frames=60), 0), 1,
                    30, 41)
    d = tmp_path_factory.mktemp("g") / "glimpse"
    write_session(s, d)
    return d, s


def test_a_camera_with_only_low_confidence_associations_is_dropped(glimpse):
    _, s = glimpse
    p = PipelineParams(run_smpl=False)
    res = run_pipeline(s, "offline", p)
    assert set(res.dropped_cameras) == {"cam1"}
    assert res.dropped_cameras["cam1"][0].startswith("every association below confidence 0.2")
    assert set(res.camera_trajectories) == {"cam0"} and "cam1" not in res.associations
    # the rule off: the camera is solved, and flagged
    kept = run_pipeline(s, "offline", dataclasses.replace(
        p, quality=QualityParams(drop_cameras=False)))
    assert kept.dropped_cameras == {} and set(kept.camera_trajectories) == {"cam0", "cam1"}
    best = max(a.confidence for a in kept.associations["cam1"])
    assert 0.0 < best < 0.2
    assert np.isfinite(res.joints.joints_w).any()


def test_run_logs_and_writes_the_dropped_camera(glimpse, tmp_path):
    d, _ = glimpse
    out = tmp_path / "r"
    cfg = tmp_path / "p.yaml"
    cfg.write_text("run_smpl: false\n")
    r = subprocess.run([sys.executable, "-m", "freecap_graph.cli.main", "run", str(d),
                        "--config", str(cfg), "--out", str(out), "--workers", "1"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "camera cam1 dropped before the graph: every association below" in r.stderr
    assert "camera cam1: dropped (every association below confidence 0.2" in r.stderr
    assert "camera cam0: " in r.stderr and "association confidence per track: " in r.stderr
    m = json.loads((out / "result.json").read_text())
    assert m["camera_status"]["cam1"]["status"] == "dropped"
    assert m["camera_status"]["cam0"]["status"] in ("ok", "degraded")
    assert not (out / "cameras" / "cam1.tum").exists()
    assert "| cam1 | dropped |" in (out / "report.md").read_text()
