"""Is an estimated camera path physically plausible? Checks that need no ground truth.

A hand-held or tripod camera moves like a person carries it: at walking speed or below, at
a roughly constant height, and a view that hardly turns (a tripod, a phone held still)
hardly travels either. An estimate that breaks one of these (a static-looking view with
metres of motion, a jump of several metres between frames) is flagged, so that a wrong
calibration is seen without ground truth. Numpy only; poses are ``CameraTrajectory``
(``wTc`` camera-to-world, metres, world z up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from freecap_graph.core.types import CameraTrajectory
from freecap_graph.evaluation.trajectory import rotation_angle_deg


@dataclass(frozen=True)
class PlausibilityParams:
    """Thresholds of the camera-path checks.

    Attributes:
        max_peak_speed_mps: the fastest a carried camera moves (a running operator is
            about 3-4 m/s); a higher peak speed is flagged.
        sample_step_s: path length and speeds are measured between poses at least this far
            apart in time (a shake or a pose jitter of a few centimetres per frame is
            neither motion nor speed).
        static_view_max_turn_deg: a view whose orientation stays within this angle of its
            mean orientation over the whole run looks static (a tripod, a phone held
            still); such a view is flagged when ...
        static_view_max_extent_m: ... a centre lies further than this from the median
            centre, or when ...
        static_view_max_mean_speed_mps: ... its path length per second of the run is above
            this (a still camera whose estimate wanders: a real one's shake stays far
            below).
        max_height_range_m: the camera height (world z) may vary by at most this much.
    """

    max_peak_speed_mps: float = 4.0
    sample_step_s: float = 0.5
    static_view_max_turn_deg: float = 5.0
    static_view_max_extent_m: float = 1.0
    static_view_max_mean_speed_mps: float = 0.3
    max_height_range_m: float = 2.0

    def __post_init__(self) -> None:
        for name in ("max_peak_speed_mps", "sample_step_s", "static_view_max_turn_deg",
                     "static_view_max_extent_m", "static_view_max_mean_speed_mps",
                     "max_height_range_m"):
            v = getattr(self, name)
            if not v > 0:   # NaN fails too
                raise ValueError(f"{name} must be > 0, got {v!r}")


@dataclass(frozen=True)
class CameraPlausibility:
    """The path of one camera estimate, summarised, with its warnings.

    Attributes:
        camera_id: camera name.
        valid_frames: number of valid poses the figures come from.
        path_length_m: summed distance between consecutive camera centres sampled every
            ``sample_step_s``.
        extent_m: largest distance of a valid centre from their median (how far the camera
            really goes, jitter aside).
        peak_speed_mps: largest speed between consecutive samples.
        height_min_m: lowest camera centre (world z).
        height_max_m: highest camera centre (world z).
        turn_max_deg: largest angle between a valid orientation and the mean orientation.
        warnings: one sentence per failed check (empty: plausible).
    """

    camera_id: str
    valid_frames: int
    path_length_m: float
    extent_m: float
    peak_speed_mps: float
    height_min_m: float
    height_max_m: float
    turn_max_deg: float
    warnings: tuple[str, ...]

    @property
    def plausible(self) -> bool:
        return not self.warnings

    @property
    def height_range_m(self) -> float:
        return self.height_max_m - self.height_min_m

    def line(self) -> str:
        """One line: ``cam0: path 12.3 m, peak 1.4 m/s, height 1.52-1.61 m (0.09), turns
        48 deg; plausible`` (or the warnings)."""
        if self.valid_frames == 0:
            return f"{self.camera_id}: no valid pose"
        head = (f"{self.camera_id}: path {self.path_length_m:.1f} m, peak "
                f"{self.peak_speed_mps:.1f} m/s, height {self.height_min_m:.2f}-"
                f"{self.height_max_m:.2f} m ({self.height_range_m:.2f}), turns "
                f"{self.turn_max_deg:.0f} deg")
        return head + ("; plausible" if self.plausible else "; IMPLAUSIBLE: "
                       + "; ".join(self.warnings))

    def as_dict(self) -> dict:
        """Plain values for a JSON report."""
        return {"valid_frames": self.valid_frames, "path_length_m": self.path_length_m,
                "extent_m": self.extent_m, "peak_speed_mps": self.peak_speed_mps,
                "height_min_m": self.height_min_m, "height_max_m": self.height_max_m,
                "height_range_m": self.height_range_m, "turn_max_deg": self.turn_max_deg,
                "plausible": self.plausible, "warnings": list(self.warnings)}


def sample_indices(t_s: np.ndarray, step_s: float) -> np.ndarray:
    """Indices of the first time at or after each ``t_s[0] + k * step_s``, plus the last.

    Args:
        t_s: (N,) increasing times, seconds.
        step_s: sampling step, seconds (> 0).
    Returns:
        (S,) increasing indices into ``t_s`` (empty for empty input).
    """
    n = len(t_s)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    grid = t_s[0] + step_s * np.arange(int(np.floor((t_s[-1] - t_s[0]) / step_s)) + 1)
    idx = np.searchsorted(t_s, grid - 1e-9)
    return np.unique(np.append(idx[idx < n], n - 1)).astype(np.int64)


def path_and_peak_speed(t_s: np.ndarray, centres_m: np.ndarray, step_s: float
                        ) -> tuple[float, float]:
    """Path length (m) and peak speed (m/s) between positions sampled every ``step_s``.

    Args:
        t_s: (N,) increasing times, seconds.
        centres_m: (N, 3) positions, metres.
        step_s: sampling step, seconds.
    Returns:
        (path_length_m, peak_speed_mps); (0, 0) for fewer than two samples.
    """
    k = sample_indices(t_s, step_s)
    if len(k) < 2:
        return 0.0, 0.0
    d = np.linalg.norm(np.diff(centres_m[k], axis=0), axis=-1)
    dt = np.diff(t_s[k])
    return float(d.sum()), float(np.max(d / np.maximum(dt, 1e-9)))


def mean_rotation(R: np.ndarray) -> np.ndarray:
    """(3, 3) chordal mean of (N, 3, 3) rotations (the SVD projection of their sum)."""
    U, _, Vt = np.linalg.svd(R.sum(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def camera_plausibility(camera_id: str, trajectory: CameraTrajectory,
                        params: PlausibilityParams = PlausibilityParams()
                        ) -> CameraPlausibility:
    """Summarise one camera's valid poses and check them against ``params``."""
    ok = trajectory.valid & np.isfinite(trajectory.wTc).all((-1, -2))
    T = trajectory.wTc[ok]
    t = np.asarray(trajectory.timestamps_s, dtype=np.float64)[ok]
    if len(T) == 0:
        nan = float("nan")
        return CameraPlausibility(camera_id, 0, nan, nan, nan, nan, nan, nan,
                                  ("no valid pose",))
    c = T[:, :3, 3]
    path, speed = path_and_peak_speed(t, c, params.sample_step_s)
    extent = float(np.linalg.norm(c - np.median(c, axis=0), axis=-1).max())
    R = T[:, :3, :3]
    turn = float(rotation_angle_deg(np.swapaxes(R, -1, -2) @ mean_rotation(R)).max())
    z_lo, z_hi = float(c[:, 2].min()), float(c[:, 2].max())
    duration_s = float(t[-1] - t[0])
    warnings = []
    if turn <= params.static_view_max_turn_deg:
        view = f"static-looking view (turns {turn:.1f} deg)"
        if extent > params.static_view_max_extent_m:
            warnings.append(f"{view} moving {extent:.1f} m from its median position (over "
                            f"{params.static_view_max_extent_m:g} m)")
        if duration_s > 0 and path / duration_s > params.static_view_max_mean_speed_mps:
            warnings.append(f"{view} with {path:.1f} m of motion in {duration_s:.1f} s (over "
                            f"{params.static_view_max_mean_speed_mps:g} m/s)")
    if speed > params.max_peak_speed_mps:
        warnings.append(f"peak speed {speed:.1f} m/s (over {params.max_peak_speed_mps:g} m/s)")
    if z_hi - z_lo > params.max_height_range_m:
        warnings.append(f"height varies by {z_hi - z_lo:.1f} m (over "
                        f"{params.max_height_range_m:g} m)")
    return CameraPlausibility(camera_id, int(len(T)), path, extent, speed, z_lo, z_hi, turn,
                              tuple(warnings))


def cameras_plausibility(trajectories: dict[str, CameraTrajectory],
                         params: PlausibilityParams = PlausibilityParams()
                         ) -> tuple[CameraPlausibility, ...]:
    """``camera_plausibility`` of every camera, in the dict's order."""
    return tuple(camera_plausibility(cid, tr, params) for cid, tr in trajectories.items())
