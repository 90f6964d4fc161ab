"""Quality flags of a result: each camera ``ok`` / ``degraded`` / ``dropped`` with its
reasons, and each LiDAR track's association confidence per camera. No ground truth needed.

A camera is

- ``dropped`` when the pipeline left it out of the graph (:func:`drop_reasons` before the
  solve: every association it has is below ``drop_below_confidence``, or, when asked, its
  coarse PCM path is implausible), with the reasons it was dropped;
- ``degraded`` when its estimate is there but not to be trusted as it stands: fewer than
  ``min_valid_frac`` of its frames have a valid pose, its path is implausible
  (:mod:`freecap_graph.evaluation.plausibility`), it has no association, or its best
  association's confidence is below ``min_confidence`` (a camera paired on the few frames
  of one LiDAR sweep reprojects well there, and is still a guess);
- ``ok`` otherwise.

Numpy only, over the ``core.types`` of a result (``CameraTrajectory``, ``Association``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from freecap_graph.core.types import Association, CameraTrajectory
from freecap_graph.evaluation.plausibility import PlausibilityParams, camera_plausibility

Status = Literal["ok", "degraded", "dropped"]
STATUSES: tuple[Status, ...] = ("ok", "degraded", "dropped")


@dataclass(frozen=True)
class QualityParams:
    """The rules of the camera statuses, and of dropping a camera before the graph.

    Attributes:
        min_valid_frac: a camera with a valid pose in fewer than this fraction of its
            frames is ``degraded``.
        min_confidence: a camera whose best association confidence (``Association.
            confidence``, in [0, 1]) is below this is ``degraded``.
        drop_cameras: leave a camera out of the graph (``dropped``) when one of the two
            rules below fires on PCM's output; False keeps every camera (and only flags).
        drop_below_confidence: drop a camera that has associations, all of them below this
            confidence (a camera with none is kept: no factor ties it to the people).
        drop_implausible_pcm_path: drop a camera whose coarse PCM path fails the
            plausibility checks (``plausibility``) once each camera centre is replaced by
            the median of those within ``pcm_path_median_s`` around it (per-frame PnP has
            outlier frames that the graph corrects). Off by default: on healthy simulated
            sessions (humanm3_like, 10 people, 4 cameras, 15 s, seeds 0-1; tiny) the
            median path still exceeds the peak speed for 3 of 10 cameras (runs of wrong
            PnP poses last longer than the median), and the graph recovers those cameras.
        pcm_path_median_s: the running median's window, seconds.
        plausibility: the path checks' thresholds.
    """

    min_valid_frac: float = 0.5
    min_confidence: float = 0.5
    drop_cameras: bool = True
    drop_below_confidence: float = 0.2
    drop_implausible_pcm_path: bool = False
    pcm_path_median_s: float = 1.0
    plausibility: PlausibilityParams = field(default_factory=PlausibilityParams)

    def __post_init__(self) -> None:
        for name in ("min_valid_frac", "min_confidence", "drop_below_confidence"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
        if not self.pcm_path_median_s >= 0:
            raise ValueError(f"pcm_path_median_s must be >= 0, got {self.pcm_path_median_s!r}")


@dataclass(frozen=True)
class CameraQuality:
    """One camera's status.

    Attributes:
        camera_id: the camera.
        status: ``ok``, ``degraded`` or ``dropped``.
        reasons: one phrase per rule that fired (empty when ``ok``).
        valid_frac: fraction of its frames with a valid pose (NaN when dropped or no
            frames).
        confidence: its best association confidence (0 with no association; NaN for a
            dropped camera, whose reasons carry it).
        associations: how many associations it has.
        plausible: its path passed the plausibility checks (None when dropped).
    """

    camera_id: str
    status: Status
    reasons: tuple[str, ...]
    valid_frac: float
    confidence: float
    associations: int
    plausible: bool | None

    def line(self) -> str:
        """``cam1: degraded (best association confidence 0.05 < 0.5)``, or ``cam0: ok``."""
        return self.camera_id + ": " + self.status + (
            f" ({'; '.join(self.reasons)})" if self.reasons else "")

    def as_dict(self) -> dict:
        """Plain values for a JSON report."""
        return {"status": self.status, "reasons": list(self.reasons),
                "valid_frac": self.valid_frac, "confidence": self.confidence,
                "associations": self.associations, "plausible": self.plausible}


def best_confidence(associations: tuple[Association, ...]) -> float:
    """The highest ``confidence`` among ``associations`` (0 when there is none)."""
    return max((float(a.confidence) for a in associations), default=0.0)


def median_path(trajectory: CameraTrajectory, window_s: float) -> CameraTrajectory:
    """The valid poses of ``trajectory`` with each centre replaced by the per-axis median
    of the valid centres within ``window_s`` (centred; an odd count of valid frames, from
    their median interval), rotations kept; only the valid frames, all valid."""
    ok = trajectory.valid & np.isfinite(trajectory.wTc).all((-1, -2))
    t = np.asarray(trajectory.timestamps_s, np.float64)[ok]
    T = trajectory.wTc[ok].copy()
    if len(T) >= 3 and window_s > 0:
        dt = float(np.median(np.diff(t)))
        h = int(round(window_s / max(dt, 1e-9) / 2)) if dt > 0 else 0
        h = min(h, (len(T) - 1) // 2)
        if h > 0:
            c = np.pad(T[:, :3, 3], ((h, h), (0, 0)), mode="edge")
            T[:, :3, 3] = np.median(np.lib.stride_tricks.sliding_window_view(c, 2 * h + 1,
                                                                             axis=0), axis=-1)
    return CameraTrajectory(t, T, np.ones(len(T), bool))


def drop_reasons(coarse: CameraTrajectory, associations: tuple[Association, ...],
                 params: QualityParams = QualityParams()) -> tuple[str, ...]:
    """Why a camera should be left out of the graph, from PCM's output (empty: keep it).

    Args:
        coarse: PCM's coarse trajectory of the camera (``valid`` where PnP is trusted).
        associations: PCM's associations of the camera.
        params: the rules (``drop_cameras`` off: always empty).
    """
    if not params.drop_cameras:
        return ()
    out = []
    conf = best_confidence(associations)
    if associations and conf < params.drop_below_confidence:
        out.append(f"every association below confidence {params.drop_below_confidence:g} "
                   f"(best {conf:.2f})")
    if params.drop_implausible_pcm_path and coarse.valid.any():
        check = camera_plausibility("pcm", median_path(coarse, params.pcm_path_median_s),
                                    params.plausibility)
        if not check.plausible:
            out.append("implausible PCM path: " + "; ".join(check.warnings))
    return tuple(out)


def camera_quality(camera_id: str, trajectory: CameraTrajectory | None,
                   associations: tuple[Association, ...],
                   params: QualityParams = QualityParams(),
                   dropped: tuple[str, ...] = ()) -> CameraQuality:
    """The status of one camera.

    Args:
        camera_id: the camera.
        trajectory: its final poses at its frames (None: not solved, e.g. dropped).
        associations: its associations (PCM's, or the oracle's).
        params: the rules.
        dropped: the reasons it was dropped before the graph (non-empty: ``dropped``).
    """
    n = len(associations)
    if dropped or trajectory is None:  # (its associations are not the result's)
        return CameraQuality(camera_id, "dropped", tuple(dropped) or ("not solved",),
                             float("nan"), best_confidence(associations) if n else float("nan"),
                             n, None)
    conf = best_confidence(associations)
    F = len(trajectory.valid)
    ok = trajectory.valid & np.isfinite(trajectory.wTc).all((-1, -2))
    frac = float(ok.mean()) if F else float("nan")
    check = camera_plausibility(camera_id, trajectory, params.plausibility)
    reasons = []
    if not frac >= params.min_valid_frac:
        reasons.append(f"too few valid frames ({int(ok.sum())} of {F}, under "
                       f"{params.min_valid_frac:.0%})")
    if not check.plausible and check.valid_frames:
        reasons.append("implausible path: " + "; ".join(check.warnings))
    if n == 0:
        reasons.append("no association")
    elif conf < params.min_confidence:
        reasons.append(f"low association confidence (best {conf:.2f} < "
                       f"{params.min_confidence:g})")
    return CameraQuality(camera_id, "degraded" if reasons else "ok", tuple(reasons), frac,
                         conf, n, check.plausible)


def cameras_quality(camera_ids: tuple[str, ...] | list[str],
                    trajectories: dict[str, CameraTrajectory],
                    associations: dict[str, tuple[Association, ...]],
                    params: QualityParams = QualityParams(),
                    dropped: dict[str, tuple[str, ...]] | None = None
                    ) -> tuple[CameraQuality, ...]:
    """:func:`camera_quality` of each of ``camera_ids`` (in that order)."""
    dropped = dropped or {}
    return tuple(camera_quality(cid, trajectories.get(cid), tuple(associations.get(cid, ())),
                                params, tuple(dropped.get(cid, ())))
                 for cid in camera_ids)


def track_confidences(associations: dict[str, tuple[Association, ...]]
                      ) -> dict[int, dict[str, float]]:
    """LiDAR track id -> camera id -> its association confidence in that camera (the
    highest, where one LiDAR track pairs with several camera tracks); tracks sorted, and
    a track with no association absent."""
    out: dict[int, dict[str, float]] = {}
    for cid, lst in associations.items():
        for a in lst:
            row = out.setdefault(int(a.lidar_track), {})
            row[cid] = max(row.get(cid, 0.0), float(a.confidence))
    return {t: out[t] for t in sorted(out)}
