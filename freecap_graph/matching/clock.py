"""Camera-to-LiDAR clock offset, estimated from body poses.

A camera stamps its frames with its own clock; the simulator (like real rigs) offsets it by
up to a few tenths of a second from the LiDAR's. A walker moves 0.3 m in 0.2 s, close to
PCM's reprojection threshold, so PCM estimates the offset ``offset_s`` (added to camera
stamps to get LiDAR time, the convention of ``factors.problem``) before matching.

Body poses change over time (a gait cycle is about a second), so the similarity of a LiDAR
and a camera body-pose sequence peaks when they are aligned in time. The Hungarian on the
mean cosine similarity (Eq. 1) at zero offset picks the pairs; for offsets on a grid of
``timing.offset_step_s`` within +-``timing.max_offset_s`` the LiDAR body poses are
interpolated to the shifted camera times and the pooled similarity of those same pairs is
computed; the best offset, refined by a parabola through its neighbours, wins. No geometry
and no correct matching are needed: even when most pairs are wrong, the right ones make the
peak (wrong pairs do not peak at any particular offset), and people who act in step all
peak at the true offset.

(A second, reprojection-based refinement on the same pairs was tried and was worse on the
simulator's development seeds, since those pairs are often wrong: median error 21 ms
against 6 ms, worst 93 ms against 51 ms; so there is none.)

Only camera frames in the first ``timing.offset_window_s`` seconds are used, so that the
streaming matcher can fix the offset after that window and still equal the batch matcher.
A constant offset is estimated; clock drift (tens of ppm) is ignored.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from freecap_graph.core.types import CameraPeople, LidarPeople
from freecap_graph.matching.alignment import interp_lidar
from freecap_graph.matching.params import PcmParams
from freecap_graph.matching.similarity import (
    SIM_QUANTUM,
    frame_cosine_similarity,
    hungarian,
    mean_similarity,
    normalise_body_pose,
    quantise_sum,
)

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class OffsetEstimate:
    """Estimated camera clock offset.

    Attributes:
        offset_s: add to camera timestamps to get LiDAR time (0 when not estimated).
        similarity: pooled body-pose similarity of the pairs at the best grid offset (NaN
            when not estimated).
        num_pairs: pairs the estimate rests on (0 = not estimated: disabled or no data).
    """

    offset_s: float
    similarity: float
    num_pairs: int

    @property
    def estimated(self) -> bool:
        return self.num_pairs > 0


NO_OFFSET = OffsetEstimate(0.0, float("nan"), 0)


def offset_window(people: CameraPeople, params: PcmParams) -> int:
    """Number of leading camera frames the estimate uses."""
    t = people.timestamps_s
    if len(t) == 0:
        return 0
    return int(np.searchsorted(t, t[0] + params.timing.offset_window_s, side="right"))


def shift_camera(people: CameraPeople, offset_s: float) -> CameraPeople:
    """The same people with timestamps moved onto the LiDAR clock."""
    if offset_s == 0.0:
        return people
    return dataclasses.replace(people, timestamps_s=people.timestamps_s + offset_s)


def _similarity_sums(lidar: LidarPeople, bp_valid, t_c: np.ndarray, cam_unit: np.ndarray,
                     params: PcmParams, offset: float):
    """Quantised similarity sums and counts (P, M) with LiDAR poses at t_c + offset."""
    bp = interp_lidar(lidar.timestamps_s, lidar.body_pose, bp_valid, t_c + offset,
                       params.timing.max_gap_s, params.timing.max_interp_span_s)
    sim, valid = frame_cosine_similarity(normalise_body_pose(bp), cam_unit)
    return quantise_sum(sim, valid)


def estimate_time_offset(lidar: LidarPeople, people: CameraPeople,
                         params: PcmParams) -> OffsetEstimate:
    """Estimate the camera clock offset from the first ``offset_window_s`` (see module).

    Never raises on bad data: with no usable body poses the offset is 0 and
    ``estimated`` False.
    """
    tp = params.timing
    if not tp.estimate_offset or len(lidar.track_ids) == 0 or len(people.track_ids) == 0:
        return NO_OFFSET
    n = offset_window(people, params)
    if n == 0:
        return NO_OFFSET
    lo = np.sort(lidar.track_ids)
    lorder = np.argsort(lidar.track_ids, kind="stable")
    corder = np.argsort(people.track_ids, kind="stable")
    lp = LidarPeople(lidar.timestamps_s, lo, lidar.keypoints_w[lorder],
                     lidar.keypoint_conf[lorder], lidar.body_pose[lorder],
                     lidar.num_points[lorder])
    # body poses on every 3rd window frame (10 Hz, the LiDAR's rate)
    idx = np.arange(0, n, 3)
    t_c = people.timestamps_s[idx]
    cam_unit = normalise_body_pose(people.body_pose[corder][:, idx].astype(np.float64))
    bp_valid = np.isfinite(lp.body_pose).all(axis=-1)                     # (P, F, 23)
    # the pairs are chosen once, at zero offset, so that every offset is scored on the
    # same pairs (a sum over a varying set would jump where a pair enters or leaves)
    q0, n0 = _similarity_sums(lp, bp_valid, t_c, cam_unit, params, 0.0)
    S0 = mean_similarity(q0, n0, params.similarity.min_common_frames)
    rows, cols = hungarian(-S0, -params.similarity.min_cosine)
    if len(rows) == 0:
        return NO_OFFSET
    grid = np.arange(-tp.max_offset_s, tp.max_offset_s + 1e-9, tp.offset_step_s)
    scores = []
    for d in grid.tolist():
        q, cnt = _similarity_sums(lp, bp_valid, t_c, cam_unit, params, d)
        num, den = q[rows, cols].sum(), cnt[rows, cols].sum()
        scores.append(num * SIM_QUANTUM / den if den else -np.inf)
    scores = np.asarray(scores)
    k = int(np.argmax(scores))
    coarse = float(grid[k])
    if k in (0, len(grid) - 1) and len(grid) > 2:
        # the best score at the edge of the search: the true offset may lie beyond it
        logger.warning("camera clock offset found at the search bound (%+.3f s of +-%.3g s): "
                       "the true offset may be larger; raise timing.max_offset_s if the "
                       "camera's clock is known to be further off", coarse, tp.max_offset_s)
    if 0 < k < len(grid) - 1 and np.all(np.isfinite(scores[k - 1:k + 2])):
        a_, b_, c_ = scores[k - 1], scores[k], scores[k + 1]
        den = a_ - 2 * b_ + c_
        if den < 0:
            coarse += 0.5 * (a_ - c_) / den * tp.offset_step_s
    return OffsetEstimate(coarse, float(scores[k]), len(rows))
