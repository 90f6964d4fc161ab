"""How large and how correlated the front-end stand-ins' errors are, measured against truth.

For each stand-in: the mean error (mm for 3D keypoints and body poses in PS terms, px for
2D keypoints), the share of it that is left after a plain temporal filter, and the lag-1 s
autocorrelation of the error. The filter is a centred moving average over ``window_s``
applied to the error signal (estimate minus truth): what is left is the error a smoother
cannot remove even if it kept the true motion intact. White noise would leave about
``1/sqrt(window)`` of itself and have no autocorrelation; the stand-ins are meant to leave
most of their error (biases correlated over 0.5-1 s and pose-dependent terms).

Body-pose errors are measured as FreeCap does for PCM: the joints of a mean-shape body
posed with each body pose (root orientation and translation zero), so they are PS joint
errors in mm.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from freecap_graph.sim.simulate import SimResult


@dataclass(frozen=True)
class StandInError:
    """One stand-in's measured error.

    Attributes:
        name: ``lidar_keypoints``, ``lidar_body_pose``, ``camera_body_pose``,
            ``keypoints_2d``.
        unit: ``mm`` or ``px``.
        mean, median: error per joint/keypoint, averaged over tracks, frames and joints.
        filtered_mean: mean norm of the moving average of the error.
        remaining_frac: ``filtered_mean / mean``.
        autocorr_1s: autocorrelation of the error components at a lag of 1 s, without
            gross errors (over 4x the median).
        samples: joint/keypoint observations measured.
    """

    name: str
    unit: str
    mean: float
    median: float
    filtered_mean: float
    remaining_frac: float
    autocorr_1s: float
    samples: int


@dataclass(frozen=True)
class FrontendErrorReport:
    """Errors of all stand-ins of one session.

    Attributes:
        entries: one per stand-in.
        lidar_pst_mm: LiDAR keypoint error with translation (world frame), mm.
        kp2d_low_conf_px, kp2d_high_conf_px: mean 2D error of keypoints with confidence
            below 0.5 and at least 0.8.
        window_s: the moving-average window.
    """

    entries: tuple[StandInError, ...]
    lidar_pst_mm: float
    kp2d_low_conf_px: float
    kp2d_high_conf_px: float
    window_s: float

    def format(self) -> str:
        lines = [(f"{'stand-in':18s} {'mean':>8s} {'median':>8s} {'filtered':>9s} "
                  f"{'left':>6s} {'acf(1s)':>8s} {'n':>9s}")]
        for e in self.entries:
            lines.append(f"{e.name:18s} {e.mean:6.1f}{e.unit:2s} {e.median:6.1f}{e.unit:2s} "
                         f"{e.filtered_mean:7.1f}{e.unit:2s} {e.remaining_frac:6.2f} "
                         f"{e.autocorr_1s:8.2f} {e.samples:9d}")
        lines.append(f"lidar keypoints PST {self.lidar_pst_mm:.1f} mm; 2D error at conf<0.5 "
                     f"{self.kp2d_low_conf_px:.1f} px vs conf>=0.8 "
                     f"{self.kp2d_high_conf_px:.1f} px; filter: centred moving average "
                     f"over {self.window_s:g} s")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return asdict(self)


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average along axis 0 over ``2 * (window // 2) + 1`` samples, ignoring
    NaN; NaN where the input is NaN."""
    valid = np.isfinite(x)
    v = np.where(valid, x, 0.0)
    half = window // 2
    w = 2 * half + 1
    pad = [(half + 1, half)] + [(0, 0)] * (x.ndim - 1)  # the extra leading zero starts cumsum
    cs = np.cumsum(np.pad(v, pad), axis=0)
    cn = np.cumsum(np.pad(valid.astype(float), pad), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (cs[w:] - cs[:-w]) / (cn[w:] - cn[:-w])
    return np.where(valid, out, np.nan)


def lag_autocorr(series: list[np.ndarray], lag: int) -> float:
    """Pooled autocorrelation at ``lag`` of (F, D) error series with NaN gaps.

    Taken about zero, not about each series' mean: an error is meant to be zero-mean, and
    a bias that persists over a track is exactly the correlation a filter cannot remove
    (removing per-track means would also bias the estimate low on short tracks)."""
    num = den = 0.0
    for e in series:
        if len(e) <= lag:
            continue
        a, b = e[:-lag], e[lag:]
        ok = np.isfinite(a) & np.isfinite(b)
        num += float(np.sum(np.where(ok, a * b, 0.0)))
        den += float(np.sum(np.where(ok, 0.5 * (a * a + b * b), 0.0)))
    return num / den if den > 0 else float("nan")


def _entry(name: str, unit: str, scale: float, est: list[np.ndarray], gt: list[np.ndarray],
           window: int, lag: int) -> StandInError:
    """est, gt: per track (F, J, D) arrays with NaN where absent."""
    errs, ferrs, series = [], [], []
    for e, g in zip(est, gt):
        diff = e - g
        d = np.linalg.norm(diff, axis=-1)
        ok = np.isfinite(d)
        errs.append(d[ok])
        ferrs.append(np.linalg.norm(moving_average(diff, window), axis=-1)[ok])
        series.append(diff)
    err = np.concatenate(errs) * scale if errs else np.zeros(0)
    ferr = np.concatenate(ferrs) * scale if ferrs else np.zeros(0)
    if err.size == 0:
        nan = float("nan")
        return StandInError(name, unit, nan, nan, nan, nan, nan, 0)
    # The autocorrelation describes the regular error: gross failures (beyond 4x the
    # median) are left out so that a few huge, short errors do not dominate the variance.
    gross = 4.0 * float(np.median(err)) / scale
    regular = []
    for diff in series:
        big = np.linalg.norm(diff, axis=-1) > gross
        regular.append(np.where(big[..., None], np.nan, diff).reshape(len(diff), -1))
    mean, fmean = float(err.mean()), float(ferr.mean())
    return StandInError(name, unit, mean, float(np.median(err)), fmean,
                        fmean / mean if mean > 0 else 0.0,
                        lag_autocorr(regular, lag), int(err.size))


def _fk_mean_shape(model, body_pose: np.ndarray) -> np.ndarray:
    """(N, 23, 3) body poses -> (N, 24, 3) joints of a mean-shape body (NaN kept)."""
    n = len(body_pose)
    out = np.full((n, 24, 3), np.nan)
    ok = np.all(np.isfinite(body_pose), axis=(1, 2))
    if ok.any():
        theta = np.zeros((int(ok.sum()), 24, 3))
        theta[:, 1:] = body_pose[ok]
        out[ok] = model.forward(theta, np.zeros(10), np.zeros((len(theta), 3)),
                                return_vertices=False).joints
    return out


def _masked(x: np.ndarray, present: np.ndarray) -> np.ndarray:
    out = np.array(x, dtype=float, copy=True)
    out[~present] = np.nan
    return out


def measure_frontend_errors(result: SimResult, model, window_s: float = 1.0
                            ) -> FrontendErrorReport:
    """Measure every stand-in of ``result`` against its truth.

    Args:
        result: a simulation with its truth (``run_simulation``).
        model: the body model the session was simulated with.
        window_s: moving-average window of the temporal filter.
    """
    s = result.session
    gt = s.ground_truth
    lp = s.lidar_people
    lw, llag = max(1, round(window_s * s.lidar_rate_hz)), max(1, round(s.lidar_rate_hz))
    kp_ps_e, kp_ps_g, kp_pst_e, kp_pst_g, bp_e, bp_g = [], [], [], [], [], []
    for t, p in enumerate(gt.lidar_track_person):
        if p < 0:
            continue
        pres = lp.present[t]
        est = _masked(lp.keypoints_w[t], pres)
        tru = _masked(gt.joints_w[p], pres)
        kp_pst_e.append(est)
        kp_pst_g.append(tru)
        kp_ps_e.append(est - est[:, :1])
        kp_ps_g.append(tru - tru[:, :1])
        bp_e.append(_fk_mean_shape(model, _masked(lp.body_pose[t], pres)))
        bp_g.append(_fk_mean_shape(model, _masked(result.lidar_truth.theta_w[p, :, 1:], pres)))
    entries = [
        _entry("lidar_keypoints", "mm", 1000.0, kp_ps_e, kp_ps_g, lw, llag),
        _entry("lidar_body_pose", "mm", 1000.0, bp_e, bp_g, lw, llag),
    ]
    pst = _entry("pst", "mm", 1000.0, kp_pst_e, kp_pst_g, lw, llag).mean
    cbp_e, cbp_g, uv_e, uv_g, confs = [], [], [], [], []
    cw = clag = 1
    for cam in s.cameras:
        truth = result.camera_truth[cam.camera_id]
        cw = max(1, round(window_s * cam.rate_hz))
        clag = max(1, round(cam.rate_hz))
        for m, p in enumerate(gt.camera_track_person[cam.camera_id]):
            if p < 0:
                continue
            kp = cam.people.keypoints_px[m]
            seen = kp[..., 2] > 0
            uv_e.append(np.where(seen[..., None], kp[..., :2], np.nan))
            uv_g.append(np.where(seen[..., None], truth.view.uv_px[p], np.nan))
            confs.append(np.where(seen, kp[..., 2], np.nan))
            pres = np.all(np.isfinite(cam.people.body_pose[m]), axis=(1, 2))
            cbp_e.append(_fk_mean_shape(model, cam.people.body_pose[m]))
            cbp_g.append(_fk_mean_shape(model, _masked(truth.theta_local[p], pres)))
    entries.append(_entry("camera_body_pose", "mm", 1000.0, cbp_e, cbp_g, cw, clag))
    entries.append(_entry("keypoints_2d", "px", 1.0, uv_e, uv_g, cw, clag))
    if uv_e:
        d = np.concatenate([np.linalg.norm(e - g, axis=-1).ravel() for e, g in zip(uv_e, uv_g)])
        c = np.concatenate([x.ravel() for x in confs])
        ok = np.isfinite(d)
        d, c = d[ok], c[ok]
        low = float(d[c < 0.5].mean()) if np.any(c < 0.5) else float("nan")
        high = float(d[c >= 0.8].mean()) if np.any(c >= 0.8) else float("nan")
    else:
        low = high = float("nan")
    return FrontendErrorReport(tuple(entries), pst, low, high, window_s)
