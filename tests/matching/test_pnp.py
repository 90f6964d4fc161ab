"""OpenCV PnP wrapper: recovery of a known pose, and status flags on degenerate input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from freecap_graph.matching.params import PnpParams
from freecap_graph.matching.pnp import (
    PnpStatus,
    _sym3_eigvals,
    project,
    rotation_error_deg,
    solve_pnp,
    solve_pnp_fast,
)

K = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]])


def _scene(seed, n=30, noise_px=0.0):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(scale=0.5, size=3)).as_matrix()
    t = np.array([0.3, -0.2, 1.0]) + rng.normal(scale=0.5, size=3)
    Xc = rng.uniform([-2, -1, 6], [2, 1, 10], (n, 3))       # camera frame, in front
    Xw = (Xc - t) @ R                                        # so that R @ Xw + t = Xc
    uv, _ = project(R, t, K, Xw)
    assert np.isfinite(uv).all()
    return Xw, uv + rng.normal(scale=noise_px, size=uv.shape), R, t


@pytest.mark.parametrize("method", ["sqpnp", "epnp"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_known_pose(method, seed):
    Xw, uv, R, t = _scene(seed)
    r = solve_pnp(Xw, uv, K, PnpParams(method=method))
    assert r.status is PnpStatus.OK
    assert rotation_error_deg(r.R_cw, R) < 1e-5
    assert np.allclose(r.t_cw, t, atol=1e-6) and r.rms_px < 1e-6
    T = r.wTc
    assert np.allclose(T[:3, :3], R.T) and np.allclose(T[:3, 3], -R.T @ t)
    fast = solve_pnp_fast(np.ascontiguousarray(Xw), np.ascontiguousarray(uv), K,
                          PnpParams(method=method))
    assert fast is not None and np.allclose(fast[1], t, atol=1e-6)


def test_noisy_pose_is_close():
    Xw, uv, R, t = _scene(3, n=60, noise_px=1.0)
    r = solve_pnp(Xw, uv, K, PnpParams())
    assert r.ok and rotation_error_deg(r.R_cw, R) < 0.5
    assert np.linalg.norm(r.t_cw - t) < 0.1 and 0.5 < r.rms_px < 2.0


def test_degenerate_inputs_give_status_not_exceptions():
    Xw, uv, _, _ = _scene(4)
    p = PnpParams()
    assert solve_pnp(Xw[:3], uv[:3], K, p).status is PnpStatus.TOO_FEW_POINTS
    assert solve_pnp(np.zeros((0, 3)), np.zeros((0, 2)), K, p).status is PnpStatus.TOO_FEW_POINTS
    bad = Xw.copy()
    bad[4:] = np.nan                                         # only 4 finite points left
    r = solve_pnp(bad, uv, K, p)
    assert r.status is PnpStatus.TOO_FEW_POINTS and r.num_points == 4
    assert np.isnan(r.R_cw).all() and np.isnan(r.wTc[:3]).all()
    line = np.outer(np.linspace(0, 1, 20), [1.0, 0.5, 0.2]) + [0, 0, 5]
    uvl, _ = project(np.eye(3), np.zeros(3), K, line)
    assert solve_pnp(line, uvl, K, p).status is PnpStatus.DEGENERATE
    assert solve_pnp(Xw, np.full_like(uv, np.nan), K, p).status is PnpStatus.TOO_FEW_POINTS
    r = solve_pnp(np.ones((10, 3)), np.ones((10, 2)), K, p)  # all points identical
    assert r.status is PnpStatus.DEGENERATE
    with pytest.raises(ValueError):                          # a programming error, not data
        solve_pnp(Xw, uv[:-1], K, p)


def test_points_behind_camera_fail():
    Xw, uv, _, _ = _scene(5)
    r = solve_pnp(Xw, uv, K, PnpParams(min_depth_m=1e3))     # every point "too close"
    assert r.status is PnpStatus.FAILED


def test_closed_form_eigenvalues():
    rng = np.random.default_rng(0)
    for _ in range(200):
        A = rng.normal(size=(3, 3))
        A = A @ A.T * rng.uniform(1e-3, 1e3)
        assert np.allclose(_sym3_eigvals(A), np.linalg.eigvalsh(A), rtol=1e-8,
                           atol=1e-9 * np.abs(A).max())
    assert _sym3_eigvals(np.diag([3.0, 1.0, 2.0])) == (1.0, 2.0, 3.0)
