"""Camera path checks without ground truth: figures of known paths, and each warning."""

from __future__ import annotations

import numpy as np
import pytest

from freecap_graph.core.types import CameraTrajectory
from freecap_graph.evaluation.plausibility import (
    PlausibilityParams,
    camera_plausibility,
    mean_rotation,
    path_and_peak_speed,
    sample_indices,
)

RATE_HZ = 30.0
HEIGHT_M = 1.6


def _yaw(a_rad: np.ndarray) -> np.ndarray:
    """(N, 3, 3) camera rotations looking horizontally along yaw ``a`` (OpenCV axes)."""
    R = np.zeros((len(a_rad), 3, 3))
    fwd = np.stack([np.cos(a_rad), np.sin(a_rad), np.zeros_like(a_rad)], -1)
    down = np.tile([0.0, 0.0, -1.0], (len(a_rad), 1))
    R[:, :, 2] = fwd
    R[:, :, 1] = down
    R[:, :, 0] = np.cross(down, fwd)
    return R


def _traj(centres: np.ndarray, yaw_rad: np.ndarray | float = 0.0,
          valid: np.ndarray | None = None) -> CameraTrajectory:
    n = len(centres)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = _yaw(np.broadcast_to(np.asarray(yaw_rad, float), (n,)))
    T[:, :3, 3] = centres
    return CameraTrajectory(np.arange(n) / RATE_HZ, T,
                            np.ones(n, bool) if valid is None else valid)


def _still(n: int, shake_m: float = 0.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.array([2.0, -1.0, HEIGHT_M]) + rng.normal(scale=shake_m, size=(n, 3))


def test_orbit_figures_and_plausible():
    n, r_m, speed_mps = 601, 5.0, 1.0  # 20 s at 30 Hz, 1 m/s on a 5 m circle
    a = speed_mps * np.arange(n) / RATE_HZ / r_m
    c = np.stack([r_m * np.cos(a), r_m * np.sin(a), np.full(n, HEIGHT_M)], -1)
    p = camera_plausibility("cam0", _traj(c, a + np.pi))  # looking at the centre
    assert p.plausible and p.warnings == ()
    assert p.valid_frames == n
    assert p.path_length_m == pytest.approx(20.0, rel=0.01)  # chords of a 5 m circle
    assert p.peak_speed_mps == pytest.approx(1.0, rel=0.01)
    assert p.height_range_m == pytest.approx(0.0, abs=1e-12)
    assert p.turn_max_deg == pytest.approx(np.degrees(a[-1]) / 2, abs=10)
    assert p.line().startswith("cam0: path 20.0 m, peak 1.0 m/s, height 1.60-1.60 m")
    assert p.line().endswith("plausible")


def test_still_camera_with_a_real_shake_is_plausible():
    p = camera_plausibility("cam0", _traj(_still(601, shake_m=0.01)))
    assert p.plausible, p.warnings
    assert p.turn_max_deg < 1e-6 and p.extent_m < 0.06


def test_static_view_wandering_metres_is_flagged():
    n = 601
    c = _still(n)
    c[:, 0] += np.linspace(0.0, 3.0, n)  # 3 m of slow drift with a fixed view
    p = camera_plausibility("cam1", _traj(c))
    assert not p.plausible
    assert any("static-looking view" in w and "from its median" in w for w in p.warnings)
    assert "IMPLAUSIBLE" in p.line()
    # the same drift while the view turns is a walk, not flagged
    turning = camera_plausibility("cam1", _traj(c, np.linspace(0, 1.0, n)))
    assert turning.plausible, turning.warnings


def test_static_view_jittering_estimate_is_flagged():
    """A still camera whose estimate jumps 0.3 m around: little extent, metres of path."""
    p = camera_plausibility("cam0", _traj(_still(601, shake_m=0.3, seed=3)))
    assert any("m of motion in 20.0 s" in w for w in p.warnings), p.warnings


def test_peak_speed_and_height_warnings():
    n = 301
    a = np.linspace(0, 2.0, n)
    c = np.stack([np.cos(a), np.sin(a), np.full(n, HEIGHT_M)], -1)
    c[150:, 0] += 5.0  # a 5 m jump between two frames
    p = camera_plausibility("cam0", _traj(c, a))
    assert p.peak_speed_mps > 8.0
    assert [w for w in p.warnings if w.startswith("peak speed")]
    c2 = np.stack([np.cos(a), np.sin(a), HEIGHT_M + np.linspace(0, 3.0, n)], -1)
    q = camera_plausibility("cam0", _traj(c2, a))
    assert q.height_range_m == pytest.approx(3.0)
    assert [w for w in q.warnings if w.startswith("height varies by 3.0 m")]
    loose = PlausibilityParams(max_peak_speed_mps=100.0, max_height_range_m=5.0)
    assert camera_plausibility("cam0", _traj(c, a), loose).plausible
    assert camera_plausibility("cam0", _traj(c2, a), loose).plausible


def test_invalid_frames_are_ignored():
    n = 301
    a = np.linspace(0, 2.0, n)
    c = np.stack([np.cos(a), np.sin(a), np.full(n, HEIGHT_M)], -1)
    valid = np.ones(n, bool)
    c[100] = [50.0, 50.0, 30.0]  # garbage on a frame marked invalid
    valid[100] = False
    tr = _traj(c, a, valid)
    tr.wTc[200] = np.nan  # and a non-finite pose
    p = camera_plausibility("cam0", tr)
    assert p.valid_frames == n - 2 and p.plausible, p.warnings
    none = camera_plausibility("cam2", _traj(c, a, np.zeros(n, bool)))
    assert none.valid_frames == 0 and none.warnings == ("no valid pose",)
    assert none.line() == "cam2: no valid pose"


def test_sampling_and_speed_helpers():
    t = np.arange(0, 2.01, 0.1)
    np.testing.assert_array_equal(t[sample_indices(t, 0.5)], [0.0, 0.5, 1.0, 1.5, 2.0])
    assert sample_indices(np.zeros(0), 0.5).size == 0
    c = np.zeros((len(t), 3))
    c[:, 0] = 2.0 * t  # 2 m/s
    path, peak = path_and_peak_speed(t, c, 0.5)
    assert path == pytest.approx(4.0) and peak == pytest.approx(2.0)
    assert path_and_peak_speed(t[:1], c[:1], 0.5) == (0.0, 0.0)


def test_mean_rotation_of_a_symmetric_spread_is_the_middle():
    R = _yaw(np.array([-0.2, 0.0, 0.2]))
    np.testing.assert_allclose(mean_rotation(R), R[1], atol=1e-12)
