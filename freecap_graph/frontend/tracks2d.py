"""Link per-frame 2D person detections of one camera into tracks (SORT-like).

Each track is a filterpy ``KalmanFilter`` on the detection box, state
``[cx, cy, w, h, vcx, vcy, vw, vh]`` (pixels, pixels per second), constant velocity. Noise
scales with the person's size in the image: the measurement sigma is
``meas_sigma_frac * h`` and the white-noise acceleration ``accel_sigma_frac_per_s2 * h``, so
a near person (tall box) and a far one are tracked alike. Per frame:

1. predict every track to the frame time;
2. match detections to confirmed tracks, then to tentative ones (Hungarian,
   ``scipy.optimize.linear_sum_assignment``) on the cost ``(1 - IoU) + d / h``: ``h`` the
   predicted box height, ``d`` the median distance of the keypoints seen in both the
   detection and the track's last detection (shifted by the predicted motion of the box),
   or the distance of the box centres when they share fewer than ``min_common_keypoints``;
   gated by ``d / h <= max_dist_frac`` (widened while a track coasts) and a height ratio
   within ``max_size_ratio``;
3. update matched tracks; an unmatched confirmed track coasts on its prediction, keeping its
   id, for up to ``max_coast_frames`` frames; a tentative track that misses a frame ends;
   an unmatched detection starts a tentative track.

A track is reported once it has ``confirm_hits`` matched frames, with all its frames.
Boxes are the detector's (``Detection2D.bbox_xyxy``: from the file, else the extent of the
visible keypoints); a detection without a finite box is skipped and counted.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment

from freecap_graph.core.skeleton import NUM_BODY_POSE_JOINTS, get_convention
from freecap_graph.core.types import CameraPeople
from freecap_graph.io.config import check_non_negative, check_positive, load_params, require
from freecap_graph.io.keypoints2d import Detection2D, Keypoints2DSequence

logger = logging.getLogger(__name__)

_H = np.hstack([np.eye(4), np.zeros((4, 4))])


@dataclass(frozen=True)
class Tracks2DParams:
    """Parameters of the 2D linker. Sizes are fractions of the box height (``_frac``).

    Attributes:
        meas_sigma_frac: box measurement noise (each of cx, cy, w, h), per box height.
        accel_sigma_frac_per_s2: white-noise acceleration of the box, box heights per s^2.
        init_vel_sigma_frac_per_s: velocity uncertainty of a new track, heights per s.
        max_dist_frac: a detection matches a track only if its distance (below) is at most
            this many predicted box heights,
        gate_growth_frac_per_s: plus this many heights per second since the track's last
            match (a coasting person may have gone farther),
        max_size_ratio: and, when the distance is that of the box centres, if its height
            differs from the predicted one by at most this factor (a box made of the
            visible keypoints shrinks when the legs are hidden, so this gate is not applied
            to keypoint distances).
        min_common_keypoints: the distance is the median distance of the keypoints both
            the detection and the track's last detection show (moved by the predicted shift
            of the box centre) when there are at least this many, else the distance of the
            box centres. Keypoints tell apart two people whose boxes overlap.
        max_coast_frames: a confirmed track unmatched for more frames than this ends.
        confirm_hits: matched frames before a track is reported.
    """

    meas_sigma_frac: float = 0.05
    accel_sigma_frac_per_s2: float = 2.0
    init_vel_sigma_frac_per_s: float = 1.0
    max_dist_frac: float = 0.5
    gate_growth_frac_per_s: float = 1.5
    max_size_ratio: float = 2.0
    min_common_keypoints: int = 3
    max_coast_frames: int = 15
    confirm_hits: int = 3

    def __post_init__(self) -> None:
        check_positive(self, "meas_sigma_frac", "accel_sigma_frac_per_s2",
                       "init_vel_sigma_frac_per_s", "max_dist_frac")
        check_non_negative(self, "gate_growth_frac_per_s", "max_coast_frames")
        require(self.min_common_keypoints >= 1, "min_common_keypoints", "must be >= 1")
        require(self.max_size_ratio >= 1, "max_size_ratio", "must be >= 1")
        require(self.confirm_hits >= 1, "confirm_hits", "must be >= 1")


def load_tracks2d_params(source: str | Path | dict | None = None) -> Tracks2DParams:
    """Load ``Tracks2DParams`` from a YAML file or dict (``None``: the defaults above).

    Raises:
        InputError: unreadable YAML, unknown key, wrong type or out-of-range value.
    """
    return load_params(Tracks2DParams, source)


@dataclass(frozen=True)
class Tracks2DStats:
    """Counts of one linking run.

    Attributes:
        num_frames: frames.
        num_detections: detections given.
        num_no_box: detections skipped for want of a finite box.
        num_linked: detections in reported tracks.
        num_tracks_started: tracks started (tentative ones included).
        num_tracks_reported: reported tracks.
    """

    num_frames: int
    num_detections: int
    num_no_box: int
    num_linked: int
    num_tracks_started: int
    num_tracks_reported: int


@dataclass(frozen=True)
class Tracks2DResult:
    """Output of ``link_detections``.

    Attributes:
        people: dense tracks, ids ``0 .. M-1`` in order of their first frame; keypoints
            x, y NaN and confidence 0 where the track has no detection (and for keypoints
            the detector gave confidence 0).
        detection_track: per frame, (n_f,) int64 reported track id of each input detection
            (in input order), -1 where it went to no reported track.
        stats: counts.
    """

    people: CameraPeople
    detection_track: tuple[np.ndarray, ...]
    stats: Tracks2DStats


def _xyxy_to_z(b: np.ndarray) -> np.ndarray:
    return np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2, b[2] - b[0], b[3] - b[1]])


def _z_to_xyxy(z: np.ndarray) -> np.ndarray:
    return np.array([z[0] - z[2] / 2, z[1] - z[3] / 2, z[0] + z[2] / 2, z[1] + z[3] / 2])


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of (A, 4) with (B, 4) xyxy boxes: (A, B)."""
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area_a = np.prod(np.clip(a[:, 2:] - a[:, :2], 0, None), axis=1)
    area_b = np.prod(np.clip(b[:, 2:] - b[:, :2], 0, None), axis=1)
    union = area_a[:, None] + area_b[None] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


@dataclass
class _Track:
    tid: int
    kf: KalmanFilter
    last_t_s: float
    last_kp: np.ndarray  # (K, 3) keypoints of the last matched detection
    last_centre: np.ndarray  # (2,) its box centre
    last_match_t_s: float
    hits: int = 1
    misses: int = 0
    confirmed: bool = False


def _size_floor_px(z: np.ndarray) -> float:
    return max(float(z[3]), 1.0)  # degenerate boxes (one keypoint) still get noise


def _new_kf(z: np.ndarray, p: Tracks2DParams) -> KalmanFilter:
    kf = KalmanFilter(dim_x=8, dim_z=4)
    kf.x = np.r_[z, np.zeros(4)]
    kf.H = _H.copy()
    h = _size_floor_px(z)
    kf.R = np.eye(4) * (p.meas_sigma_frac * h) ** 2
    kf.P = np.diag([(p.meas_sigma_frac * h) ** 2] * 4
                   + [(p.init_vel_sigma_frac_per_s * h) ** 2] * 4)
    return kf


def _predict(kf: KalmanFilter, dt_s: float, p: Tracks2DParams) -> None:
    F = np.eye(8)
    F[:4, 4:] = np.eye(4) * dt_s
    q = (p.accel_sigma_frac_per_s2 * _size_floor_px(kf.x[:4])) ** 2
    G = np.r_[np.full(4, dt_s ** 2 / 2), np.full(4, dt_s)]
    Q = np.zeros((8, 8))
    for i in range(4):  # piecewise-constant white acceleration per coordinate
        idx = [i, i + 4]
        Q[np.ix_(idx, idx)] = np.outer(G[idx], G[idx]) * q
    kf.F, kf.Q = F, Q
    kf.predict()
    kf.x[2:4] = np.maximum(kf.x[2:4], 1.0)  # a box never shrinks to nothing


def _gated_assignment(cost: np.ndarray, feasible: np.ndarray) -> list[tuple[int, int]]:
    if cost.size == 0 or not feasible.any():
        return []
    big = 1.0 + 2.0 * float(np.abs(cost[feasible]).max()) * max(cost.shape)
    r, c = linear_sum_assignment(np.where(feasible, cost, big))
    return [(int(i), int(j)) for i, j in zip(r, c) if feasible[i, j]]


def _cost(tracks: list[_Track], boxes: np.ndarray, kps: np.ndarray, t_s: float,
          p: Tracks2DParams) -> tuple[np.ndarray, np.ndarray]:
    """Cost and gate of (T tracks, D detections); ``kps`` (D, K, 3)."""
    if not tracks or len(boxes) == 0:
        z = np.zeros((len(tracks), len(boxes)))
        return z, z.astype(bool)
    pred = np.array([t.kf.x[:4] for t in tracks])  # (T, 4) cx cy w h
    pred_xyxy = np.array([_z_to_xyxy(z) for z in pred])
    det = np.array([_xyxy_to_z(b) for b in boxes])
    iou = box_iou(pred_xyxy, boxes)
    h = np.maximum(pred[:, 3:4], 1.0)
    d_centre = np.linalg.norm(pred[:, None, :2] - det[None, :, :2], axis=-1)
    # Keypoints: the last detection's, moved by the predicted shift of the box centre.
    shift = pred[:, :2] - np.array([t.last_centre for t in tracks])  # (T, 2)
    last = np.array([t.last_kp for t in tracks])  # (T, K, 3)
    moved = last[:, None, :, :2] + shift[:, None, None, :]  # (T, 1, K, 2)
    common = (last[:, None, :, 2] > 0) & (kps[None, :, :, 2] > 0)  # (T, D, K)
    dist = np.sort(np.where(common, np.linalg.norm(moved - kps[None, :, :, :2], axis=-1),
                            np.inf), axis=-1)  # the shared keypoints first
    n = common.sum(-1)
    use_kp = n >= p.min_common_keypoints
    lo = np.take_along_axis(dist, np.maximum(n - 1, 0)[..., None] // 2, -1)[..., 0]
    hi = np.take_along_axis(dist, np.minimum(n // 2, dist.shape[-1] - 1)[..., None], -1)[..., 0]
    d_kp = np.where(use_kp, 0.5 * (lo + hi), 0.0)  # median of the shared keypoints
    d = np.where(use_kp, d_kp, d_centre) / h
    age = np.array([t_s - t.last_match_t_s for t in tracks])[:, None]
    ratio = np.maximum(det[None, :, 3], 1.0) / h
    size_ok = (ratio <= p.max_size_ratio) & (ratio >= 1.0 / p.max_size_ratio)
    # Shared keypoints say more than box sizes, which jump when a body is partly hidden.
    feasible = (d <= p.max_dist_frac + p.gate_growth_frac_per_s * age) & (size_ok | use_kp)
    return (1.0 - iou) + d, feasible


def link_detections(frames: Sequence[Sequence[Detection2D]], timestamps_s: np.ndarray,
                    convention: str, params: Tracks2DParams) -> Tracks2DResult:
    """Link one camera's per-frame detections into tracks.

    Args:
        frames: F sequences of detections (any order within a frame; track ids ignored).
        timestamps_s: (F,) strictly increasing frame times (the camera's clock).
        convention: keypoint convention of the detections (``coco17``, ...).
        params: linker settings.

    Returns:
        Dense tracks, the track of every detection, counts.

    Raises:
        ValueError: ``timestamps_s`` does not match ``frames`` or does not increase, or a
            detection has the wrong number of keypoints for ``convention``.
    """
    t = np.asarray(timestamps_s, np.float64)
    F = len(frames)
    if t.shape != (F,):
        raise ValueError(f"timestamps_s: expected shape ({F},), got {t.shape}")
    if F > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("timestamps_s: must be strictly increasing")
    K = get_convention(convention).num_joints
    live: list[_Track] = []
    ended: list[_Track] = []
    next_id = 0
    assigned: list[np.ndarray] = []  # per frame, internal track id per detection
    n_det = n_nobox = 0
    for f in range(F):
        dets = list(frames[f])
        n_det += len(dets)
        for d in dets:
            if d.num_keypoints != K:
                raise ValueError(f"frame {f}: detection has {d.num_keypoints} keypoints, "
                                 f"{convention} has {K}")
        for tr in live:
            _predict(tr.kf, t[f] - tr.last_t_s, params)
            tr.last_t_s = t[f]
        ok = [j for j, d in enumerate(dets) if np.all(np.isfinite(d.bbox_xyxy))]
        n_nobox += len(dets) - len(ok)
        boxes = np.array([dets[j].bbox_xyxy for j in ok]).reshape(-1, 4)
        kps = np.array([dets[j].keypoints_px for j in ok]).reshape(-1, K, 3)
        free = list(range(len(ok)))
        pairs: list[tuple[_Track, int]] = []
        for stage in (True, False):
            cand = [tr for tr in live if tr.confirmed == stage]
            cost, feas = _cost(cand, boxes[free], kps[free], float(t[f]), params)
            got = _gated_assignment(cost, feas)
            pairs += [(cand[i], free[j]) for i, j in got]
            taken = {free[j] for _, j in got}
            free = [j for j in free if j not in taken]
        tid_of = np.full(len(dets), -1, np.int64)
        matched = set()
        for tr, j in pairs:
            z = _xyxy_to_z(boxes[j])
            tr.kf.R = np.eye(4) * (params.meas_sigma_frac * _size_floor_px(z)) ** 2
            tr.kf.update(z)
            tr.last_kp, tr.last_centre, tr.last_match_t_s = kps[j], z[:2], float(t[f])
            tr.hits += 1
            tr.misses = 0
            tr.confirmed |= tr.hits >= params.confirm_hits
            tid_of[ok[j]] = tr.tid
            matched.add(tr.tid)
        still = []
        for tr in live:
            if tr.tid not in matched:
                tr.misses += 1
                if not tr.confirmed or tr.misses > params.max_coast_frames:
                    ended.append(tr)
                    continue
            still.append(tr)
        live = still
        for j in free:
            z = _xyxy_to_z(boxes[j])
            tr = _Track(next_id, _new_kf(z, params), float(t[f]), kps[j], z[:2], float(t[f]))
            tr.confirmed = tr.hits >= params.confirm_hits
            next_id += 1
            live.append(tr)
            tid_of[ok[j]] = tr.tid
        assigned.append(tid_of)

    confirmed = {tr.tid for tr in live + ended if tr.confirmed}
    first: dict[int, int] = {}
    for f, a in enumerate(assigned):
        for tid in a[a >= 0]:
            if int(tid) in confirmed:
                first.setdefault(int(tid), f)
    order = sorted(first, key=lambda x: (first[x], x))
    new_id = {tid: m for m, tid in enumerate(order)}
    M = len(order)
    kp = np.full((M, F, K, 3), np.nan)
    kp[..., 2] = 0.0
    out_tracks = []
    n_linked = 0
    for f, a in enumerate(assigned):
        out = np.array([new_id.get(int(x), -1) for x in a], np.int64)
        for j, m in enumerate(out):
            if m < 0:
                continue
            k = np.array(frames[f][j].keypoints_px, np.float64)
            vis = k[:, 2] > 0
            kp[m, f, vis] = k[vis]
            n_linked += 1
        out_tracks.append(out)
    people = CameraPeople(t.copy(), np.arange(M, dtype=np.int64), kp, convention,
                          np.full((M, F, NUM_BODY_POSE_JOINTS, 3), np.nan))
    stats = Tracks2DStats(F, n_det, n_nobox, n_linked, next_id, M)
    if n_nobox:
        logger.info("skipped %d of %d detections without a finite box", n_nobox, n_det)
    logger.debug("linked %d of %d detections into %d tracks (%d started)", n_linked, n_det,
                 M, next_id)
    return Tracks2DResult(people, tuple(out_tracks), stats)


def link_sequence(seq: Keypoints2DSequence, rate_hz: float, params: Tracks2DParams
                  ) -> Tracks2DResult:
    """``link_detections`` on an imported sequence; frame ``i`` is at
    ``seq.frame_ids[i] / rate_hz`` seconds."""
    if not rate_hz > 0:
        raise ValueError(f"rate_hz: must be > 0, got {rate_hz}")
    return link_detections(seq.detections, seq.frame_ids / float(rate_hz), seq.convention,
                           params)
