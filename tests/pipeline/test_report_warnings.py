"""The result's report carries each camera's path check and a warning for an implausible
one (report.json and report.md), with no ground truth needed."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np

from freecap_graph.core.types import CameraTrajectory, JointEstimates
from freecap_graph.pipeline.outputs import write_result
from freecap_graph.pipeline.stages import PipelineResult

RATE_HZ = 30.0


def _camera(n: int, jump_m: float) -> CameraTrajectory:
    a = np.linspace(0.0, 1.5, n)  # a turning view, 1 m circle
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = np.cos(a), np.sin(a), 1.6
    c, s = np.cos(a), np.sin(a)
    T[:, :3, :3] = np.stack([np.stack([s, -c, 0 * a], -1), np.tile([0.0, 0.0, -1.0], (n, 1)),
                             np.stack([c, s, 0 * a], -1)], -1)
    T[n // 2:, 0, 3] += jump_m
    return CameraTrajectory(np.arange(n) / RATE_HZ, T, np.ones(n, bool))


def _result(cams: dict[str, CameraTrajectory]) -> PipelineResult:
    t = np.arange(5) / 10.0
    joints = JointEstimates(t, np.array([0], np.int64), np.zeros((1, 5, 24, 3)))
    return PipelineResult("offline", joints, None, cams, {}, {c: () for c in cams},
                          {c: 0.0 for c in cams}, None, {"total": 0.0}, {})


def test_implausible_camera_is_warned_in_the_report(tmp_path):
    out = write_result(_result({"cam0": _camera(150, 0.0), "cam1": _camera(150, 6.0)}),
                       SimpleNamespace(name="s"), tmp_path / "res")
    rep = json.loads((out / "report.json").read_text())
    paths = rep["camera_paths"]
    assert paths["cam0"]["plausible"] and not paths["cam1"]["plausible"]
    assert paths["cam1"]["peak_speed_mps"] > 10.0
    assert 1.45 < paths["cam0"]["path_length_m"] <= 1.5  # 1.5 rad of a 1 m circle (chords)
    assert len(rep["warnings"]) == 1 and rep["warnings"][0].startswith("camera cam1: peak speed")
    md = (out / "report.md").read_text()
    assert "## Warnings" in md and rep["warnings"][0] in md
    assert "| cam1 |" in md and "| NO |" in md and "| yes |" in md


def test_plausible_cameras_give_no_warning(tmp_path):
    out = write_result(_result({"cam0": _camera(150, 0.0)}), SimpleNamespace(name="s"),
                       tmp_path / "res")
    rep = json.loads((out / "report.json").read_text())
    assert rep["warnings"] == []
    assert "## Warnings" not in (out / "report.md").read_text()
