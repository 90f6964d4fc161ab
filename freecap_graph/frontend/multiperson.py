"""Multi-person 2D detection from a single-image pose detector: tiles, merging, plausibility.

BlazePose's person detector is made for near, large people: on a wide outdoor frame one
whole-image pass finds few of the people 70-230 px tall. So the image is cut into
overlapping square tiles (``tile_px`` wide, every ``stride_px``), each tile and the whole
image (downscaled) go through the detector, and the poses found are mapped back to
image pixels. Then, over all the poses of one frame:

1. a pose whose keypoint box reaches an edge of its tile that lies inside the image is
   probably cut by the tile: its score is multiplied by ``cut_penalty``, so that the whole
   view of the same person (from another tile or the whole image) wins the merge;
2. duplicates are merged greedily by score (non-maximum suppression on the keypoint boxes):
   two poses are one person when their shared keypoints are within ``same_kp_frac`` of
   the box height (median distance), or when their keypoint boxes overlap by IoU >=
   ``same_iou`` (people standing one behind the other overlap in IoU but not in
   keypoints);
3. implausible poses are rejected (``plausible``): a low score, too few confident
   keypoints, a tiny box, limbs out of proportion with the torso or with each other, an
   upside-down body, and a foot-to-height check: on a roughly level camera over flat
   ground a person's image height grows linearly with how low its feet are in the image,
   so a robust line ``height_px = a * foot_y_px + b`` is fitted to all the poses of a
   video and a pose more than ``max_height_ratio`` off it is rejected (a "person" in a
   tree is too small for where its feet are).

Everything here is numpy over keypoint arrays in ``blazepose33`` order: ``kp`` (N, 33, 3)
x_px, y_px, confidence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from freecap_graph.core.skeleton import BLAZEPOSE33
from freecap_graph.frontend.tracks2d import box_iou
from freecap_graph.io.config import check_non_negative, check_positive, require

_J = {name: i for i, name in enumerate(BLAZEPOSE33.joint_names)}
_L_SH, _R_SH, _L_HIP, _R_HIP = (_J[n] for n in ("left_shoulder", "right_shoulder",
                                                 "left_hip", "right_hip"))
# (side, segment) pairs of joint indices: upper arm, forearm, thigh, shin.
_SEGMENTS = {
    "upper_arm": ((_J["left_shoulder"], _J["left_elbow"]),
                  (_J["right_shoulder"], _J["right_elbow"])),
    "forearm": ((_J["left_elbow"], _J["left_wrist"]), (_J["right_elbow"], _J["right_wrist"])),
    "thigh": ((_J["left_hip"], _J["left_knee"]), (_J["right_hip"], _J["right_knee"])),
    "shin": ((_J["left_knee"], _J["left_ankle"]), (_J["right_knee"], _J["right_ankle"])),
}
_ANKLES = (_J["left_ankle"], _J["right_ankle"], _J["left_heel"], _J["right_heel"])
_HEAD = tuple(range(0, 11))  # nose, eyes, ears, mouth


@dataclass(frozen=True)
class TileParams:
    """Where the detector looks.

    Attributes:
        tile_px: side of a square tile, pixels of the full image.
        stride_px: step between tiles (< ``tile_px``: tiles overlap by the difference).
        whole_image_px: longer side of the downscaled whole image that also goes through
            the detector (for people larger than a tile); 0 = no whole-image pass.
        cut_margin_px: a pose whose keypoint box comes this close to an inner tile edge is
            taken as cut by the tile.
        cut_penalty: score factor of a cut pose, in (0, 1].
    """

    tile_px: int = 512
    stride_px: int = 384
    whole_image_px: int = 640
    cut_margin_px: float = 4.0
    cut_penalty: float = 0.5

    def __post_init__(self) -> None:
        check_positive(self, "tile_px", "stride_px")
        check_non_negative(self, "whole_image_px", "cut_margin_px")
        require(self.stride_px <= self.tile_px, "stride_px", "must be <= tile_px")
        require(0.0 < self.cut_penalty <= 1.0, "cut_penalty", "must be in (0, 1]")


@dataclass(frozen=True)
class MergeParams:
    """When two poses are the same person (see the module docs).

    Attributes:
        same_kp_frac: median distance of the shared keypoints, per box height.
        same_iou: keypoint-box IoU.
        min_conf: keypoints with at least this confidence count as seen.
        min_shared_keypoints: fewer shared keypoints: only the IoU test applies.
    """

    same_kp_frac: float = 0.1
    same_iou: float = 0.7
    min_conf: float = 0.3
    min_shared_keypoints: int = 5

    def __post_init__(self) -> None:
        check_positive(self, "same_kp_frac", "same_iou")
        require(0.0 <= self.min_conf <= 1.0, "min_conf", "must be in [0, 1]")
        require(self.min_shared_keypoints >= 1, "min_shared_keypoints", "must be >= 1")


@dataclass(frozen=True)
class PlausibilityParams:
    """What a person pose must look like (see the module docs).

    Attributes:
        min_score: pose score (detector presence), in [0, 1].
        min_keypoints: keypoints with confidence >= ``min_conf``.
        min_conf: keypoint confidence that counts as seen.
        min_height_px: keypoint-box height.
        max_segment_torso: every limb segment at most this many torso lengths.
        min_leg_torso: the longer leg (hip-knee-ankle) at least this many torso lengths.
        max_side_ratio: left vs right limb length (arms + legs summed per side).
        require_upright: shoulders above hips above ankles in the image.
        max_height_ratio: foot-to-height check: a pose whose height is off the fitted
            line by more than this factor either way is rejected.
        min_fit_poses: the foot-to-height line is fitted only with this many poses.
    """

    min_score: float = 0.5
    min_keypoints: int = 12
    min_conf: float = 0.3
    min_height_px: float = 16.0
    max_segment_torso: float = 1.5
    min_leg_torso: float = 0.35
    max_side_ratio: float = 2.5
    require_upright: bool = True
    max_height_ratio: float = 2.2
    min_fit_poses: int = 8

    def __post_init__(self) -> None:
        require(0.0 <= self.min_score <= 1.0, "min_score", "must be in [0, 1]")
        require(0.0 <= self.min_conf <= 1.0, "min_conf", "must be in [0, 1]")
        check_non_negative(self, "min_keypoints", "min_height_px", "min_leg_torso")
        check_positive(self, "max_segment_torso")
        require(self.max_side_ratio >= 1.0, "max_side_ratio", "must be >= 1")
        require(self.max_height_ratio > 1.0, "max_height_ratio", "must be > 1")
        require(self.min_fit_poses >= 3, "min_fit_poses", "must be >= 3")


# --- tiles ----------------------------------------------------------------------------------

def _starts(size_px: int, tile_px: int, stride_px: int) -> list[int]:
    if size_px <= tile_px:
        return [0]
    n = math.ceil((size_px - tile_px) / stride_px)
    out = [min(i * stride_px, size_px - tile_px) for i in range(n + 1)]
    return sorted(set(out))


def tile_windows(width_px: int, height_px: int, p: TileParams) -> list[tuple[int, int, int, int]]:
    """Overlapping square tiles ``(x0, y0, x1, y1)`` (x1, y1 exclusive) that cover the image;
    the last row and column are moved in to end at the image edge, a side shorter than a
    tile gets one tile of the image's size."""
    xs = _starts(width_px, p.tile_px, p.stride_px)
    ys = _starts(height_px, p.tile_px, p.stride_px)
    tw, th = min(p.tile_px, width_px), min(p.tile_px, height_px)
    return [(x, y, x + tw, y + th) for y in ys for x in xs]


def whole_image_size(width_px: int, height_px: int, p: TileParams) -> tuple[int, int] | None:
    """(w, h) of the downscaled whole image (never upscaled); None without that pass."""
    if p.whole_image_px <= 0:
        return None
    s = min(1.0, p.whole_image_px / max(width_px, height_px))
    return max(1, round(width_px * s)), max(1, round(height_px * s))


# --- boxes and scores ---------------------------------------------------------------------

def keypoint_boxes(kp: np.ndarray, min_conf: float = 0.0) -> np.ndarray:
    """(N, 4) xyxy extent of the keypoints with confidence >= ``min_conf`` (all finite ones
    when ``min_conf`` is 0); NaN for a pose with none."""
    kp = np.asarray(kp, np.float64).reshape(-1, BLAZEPOSE33.num_joints, 3)
    ok = np.isfinite(kp[..., :2]).all(-1) & (kp[..., 2] >= min_conf)
    x = np.where(ok, kp[..., 0], np.nan)
    y = np.where(ok, kp[..., 1], np.nan)
    out = np.full((len(kp), 4), np.nan)
    has = ok.any(-1)
    if has.any():
        out[has] = np.stack([np.nanmin(x[has], -1), np.nanmin(y[has], -1),
                             np.nanmax(x[has], -1), np.nanmax(y[has], -1)], -1)
    return out


def box_iou_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of (A, 4) with (B, 4) xyxy boxes (any array-like): (A, B); 0 for NaN boxes
    (``tracks2d.box_iou``, which gives 0 where a union is not positive or NaN)."""
    return box_iou(np.asarray(a, np.float64).reshape(-1, 4),
                   np.asarray(b, np.float64).reshape(-1, 4))


def cut_by_tile(boxes: np.ndarray, windows: np.ndarray, width_px: int, height_px: int,
                margin_px: float) -> np.ndarray:
    """(N,) bool: box ``i`` (xyxy) reaches an edge of its window ``i`` (x0, y0, x1, y1)
    that lies inside the image (an image border cuts nothing a tile could fix)."""
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    w = np.asarray(windows, np.float64).reshape(-1, 4)
    m = float(margin_px)
    left = (w[:, 0] > 0) & (b[:, 0] <= w[:, 0] + m)
    top = (w[:, 1] > 0) & (b[:, 1] <= w[:, 1] + m)
    right = (w[:, 2] < width_px) & (b[:, 2] >= w[:, 2] - m)
    bottom = (w[:, 3] < height_px) & (b[:, 3] >= w[:, 3] - m)
    return left | top | right | bottom


def _shared_kp_distance(a: np.ndarray, b: np.ndarray, min_conf: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Median distance of the keypoints seen in both, (A, B), and their count (A, B)."""
    seen_a = (a[:, :, 2] >= min_conf) & np.isfinite(a[:, :, :2]).all(-1)
    seen_b = (b[:, :, 2] >= min_conf) & np.isfinite(b[:, :, :2]).all(-1)
    both = seen_a[:, None] & seen_b[None]  # (A, B, K)
    d = np.linalg.norm(a[:, None, :, :2] - b[None, :, :, :2], axis=-1)
    d = np.where(both, d, np.nan)
    n = both.sum(-1)
    with np.errstate(all="ignore"):
        med = np.where(n > 0, np.nanmedian(np.where(n[..., None] > 0, d, 0.0), axis=-1),
                       np.inf)
    return med, n


def merge_duplicates(kp: np.ndarray, scores: np.ndarray, p: MergeParams) -> np.ndarray:
    """Greedy non-maximum suppression of the poses of one frame.

    Args:
        kp: (N, 33, 3) poses in image pixels.
        scores: (N,) their scores (higher wins).
        p: the same-person tests.
    Returns:
        (M,) int64 indices of the kept poses, best score first.
    """
    kp = np.asarray(kp, np.float64).reshape(-1, BLAZEPOSE33.num_joints, 3)
    scores = np.asarray(scores, np.float64).reshape(-1)
    if len(kp) == 0:
        return np.zeros(0, np.int64)
    boxes = keypoint_boxes(kp, p.min_conf)
    iou = box_iou_pairs(boxes, boxes)
    med, n = _shared_kp_distance(kp, kp, p.min_conf)
    h = np.nan_to_num(boxes[:, 3] - boxes[:, 1], nan=0.0)
    h_pair = np.maximum(np.maximum(h[:, None], h[None]), 1.0)
    same = (iou >= p.same_iou) | ((n >= p.min_shared_keypoints)
                                  & (med <= p.same_kp_frac * h_pair))
    order = np.argsort(-scores, kind="stable")
    keep: list[int] = []
    gone = np.zeros(len(kp), bool)
    for i in order:
        if gone[i]:
            continue
        keep.append(int(i))
        gone |= same[i]
    return np.asarray(keep, np.int64)


# --- plausibility -------------------------------------------------------------------------

def _seg_len(kp: np.ndarray, i: int, j: int) -> np.ndarray:
    return np.linalg.norm(kp[:, i, :2] - kp[:, j, :2], axis=-1)


def body_plausible(kp: np.ndarray, scores: np.ndarray, p: PlausibilityParams) -> np.ndarray:
    """(N,) bool: score, seen keypoints, size, limb proportions and upright body (all but
    the foot-to-height check, which needs the other poses: ``foot_height_plausible``)."""
    kp = np.asarray(kp, np.float64).reshape(-1, BLAZEPOSE33.num_joints, 3)
    scores = np.asarray(scores, np.float64).reshape(-1)
    n_seen = ((kp[..., 2] >= p.min_conf) & np.isfinite(kp[..., :2]).all(-1)).sum(-1)
    boxes = keypoint_boxes(kp)
    height = np.nan_to_num(boxes[:, 3] - boxes[:, 1], nan=0.0)
    sh = 0.5 * (kp[:, _L_SH, :2] + kp[:, _R_SH, :2])
    hip = 0.5 * (kp[:, _L_HIP, :2] + kp[:, _R_HIP, :2])
    torso = np.linalg.norm(sh - hip, axis=-1)
    ok = (scores >= p.min_score) & (n_seen >= p.min_keypoints) & (height >= p.min_height_px)
    ok &= np.isfinite(torso) & (torso > 0.1 * np.maximum(height, 1.0))
    t = np.maximum(torso, 1e-9)
    side = np.zeros((len(kp), 2))
    for pairs in _SEGMENTS.values():
        for s, (i, j) in enumerate(pairs):
            length = _seg_len(kp, i, j)
            ok &= length <= p.max_segment_torso * t
            side[:, s] += length
    leg = np.maximum(_seg_len(kp, *_SEGMENTS["thigh"][0]) + _seg_len(kp, *_SEGMENTS["shin"][0]),
                     _seg_len(kp, *_SEGMENTS["thigh"][1]) + _seg_len(kp, *_SEGMENTS["shin"][1]))
    ok &= leg >= p.min_leg_torso * t
    ratio = np.maximum(side[:, 0], side[:, 1]) / np.maximum(np.minimum(side[:, 0], side[:, 1]),
                                                            1e-9)
    ok &= ratio <= p.max_side_ratio
    if p.require_upright:
        ankle_y = np.nanmean(kp[:, _ANKLES, 1], axis=-1)
        head_y = np.nanmean(kp[:, _HEAD, 1], axis=-1)
        ok &= (hip[:, 1] > sh[:, 1]) & (ankle_y > hip[:, 1]) & (head_y < sh[:, 1])
    return ok & np.isfinite(kp[..., :2]).all((-1, -2))


def foot_height_line(foot_y_px: np.ndarray, height_px: np.ndarray) -> tuple[float, float] | None:
    """Robust line ``height = a * foot_y + b`` (least median of squared log-ratios over the
    lines through every pair of points); None when no pair gives a > 0."""
    y = np.asarray(foot_y_px, np.float64)
    h = np.asarray(height_px, np.float64)
    n = len(y)
    i, j = np.triu_indices(n, 1)
    dy = y[j] - y[i]
    good = np.abs(dy) > 1e-6
    i, j, dy = i[good], j[good], dy[good]
    a = (h[j] - h[i]) / dy
    b = h[i] - a * y[i]
    pos = a > 0
    if not pos.any():
        return None
    a, b = a[pos], b[pos]
    pred = a[:, None] * y[None] + b[:, None]  # (L, n)
    with np.errstate(all="ignore"):
        r = np.where(pred > 0, np.log(h[None] / np.where(pred > 0, pred, 1.0)) ** 2, np.inf)
    best = int(np.argmin(np.median(r, axis=1)))
    return float(a[best]), float(b[best])


def foot_height_plausible(kp: np.ndarray, p: PlausibilityParams,
                          max_fit_poses: int = 400, seed: int = 0) -> np.ndarray:
    """(N,) bool: the foot-to-height check over poses of one camera (module docs); all True
    when fewer than ``p.min_fit_poses`` poses or no line with a rising height is found.
    At most ``max_fit_poses`` poses (a seeded sample) are used for the fit."""
    kp = np.asarray(kp, np.float64).reshape(-1, BLAZEPOSE33.num_joints, 3)
    n = len(kp)
    if n < p.min_fit_poses:
        return np.ones(n, bool)
    boxes = keypoint_boxes(kp)
    height = boxes[:, 3] - boxes[:, 1]
    foot = np.nanmax(kp[:, _ANKLES, 1], axis=-1)
    fin = np.isfinite(height) & np.isfinite(foot) & (height > 0)
    idx = np.flatnonzero(fin)
    if len(idx) < p.min_fit_poses:
        return np.ones(n, bool)
    if len(idx) > max_fit_poses:
        idx = np.random.default_rng(seed).choice(idx, max_fit_poses, replace=False)
    line = foot_height_line(foot[idx], height[idx])
    if line is None:
        return np.ones(n, bool)
    pred = line[0] * foot + line[1]
    with np.errstate(all="ignore"):
        ratio = height / pred
    lo, hi = 1.0 / p.max_height_ratio, p.max_height_ratio
    return ~fin | ((pred > 0) & (ratio >= lo) & (ratio <= hi))


# --- one frame ----------------------------------------------------------------------------

@dataclass(frozen=True)
class FramePoses:
    """The people found in one frame.

    Attributes:
        keypoints_px: (N, 33, 3) x_px, y_px, confidence (``blazepose33``).
        scores: (N,) pose scores (detector presence, times ``cut_penalty`` if cut).
        window: (N, 4) int64 the window each pose came from (x0, y0, x1, y1).
        num_raw: poses the detector returned before merging and the body checks.
    """

    keypoints_px: np.ndarray
    scores: np.ndarray
    window: np.ndarray
    num_raw: int


def _pose_score(raw: np.ndarray) -> float:
    """Score of one raw pose (33, 4) x, y, visibility, presence: the median presence of
    the body landmarks (shoulders down), else of all."""
    pres = raw[11:, 3] if raw.shape[1] > 3 else raw[11:, 2]
    return float(np.nanmedian(pres)) if np.isfinite(pres).any() else 0.0


def detect_frame_poses(image_rgb: np.ndarray, estimate_all, tiles: TileParams,
                       merge: MergeParams, plaus: PlausibilityParams,
                       extra_windows: tuple = (), include_tiles: bool = True) -> FramePoses:
    """Run a single-image multi-pose detector over the tiles (and the downscaled whole image,
    and ``extra_windows``), map the poses to image pixels, merge duplicates and keep the
    body-plausible ones.

    Args:
        image_rgb: (H, W, 3) uint8.
        estimate_all: ``f(image (h, w, 3) uint8) -> list of (33, 4)`` poses, x, y
            normalised to that image, visibility and presence in [0, 1].
        tiles, merge, plaus: settings.
        extra_windows: more (x0, y0, x1, y1) crops to look in (e.g. LiDAR-guided).
        include_tiles: False: only ``extra_windows`` (no tiles, no whole image).
    """
    H, W = image_rgb.shape[:2]
    K = BLAZEPOSE33.num_joints
    kps, scores, wins, cut_ok = [], [], [], []
    jobs = [(w, True) for w in tile_windows(W, H, tiles)] if include_tiles else []
    jobs += [(tuple(int(v) for v in w), False) for w in extra_windows]
    small = whole_image_size(W, H, tiles) if include_tiles else None
    if small is not None and (small != (W, H) or len(jobs) > 1):
        jobs.append(((0, 0, W, H), False))
    for (x0, y0, x1, y1), is_tile in jobs:
        crop = image_rgb[y0:y1, x0:x1]
        if (x0, y0, x1, y1) == (0, 0, W, H) and small is not None and small != (W, H):
            import cv2

            crop = cv2.resize(image_rgb, small, interpolation=cv2.INTER_AREA)
        for raw in estimate_all(np.ascontiguousarray(crop)):
            raw = np.asarray(raw, np.float64)
            pts = np.empty((K, 3))
            pts[:, 0] = x0 + raw[:, 0] * (x1 - x0)
            pts[:, 1] = y0 + raw[:, 1] * (y1 - y0)
            pts[:, 2] = np.clip(np.nan_to_num(raw[:, 2], nan=0.0), 0.0, 1.0)
            kps.append(pts)
            scores.append(_pose_score(raw))
            wins.append((x0, y0, x1, y1))
            cut_ok.append(is_tile)
    if not kps:
        return FramePoses(np.zeros((0, K, 3)), np.zeros(0), np.zeros((0, 4), np.int64), 0)
    kp = np.asarray(kps)
    sc = np.asarray(scores)
    win = np.asarray(wins, np.int64)
    cut = cut_by_tile(keypoint_boxes(kp), win, W, H, tiles.cut_margin_px) & np.asarray(cut_ok)
    sc = np.where(cut, sc * tiles.cut_penalty, sc)
    # Body checks first (on the detector's own score): a cut but whole-looking pose may stay.
    good = body_plausible(kp, np.where(cut, sc / tiles.cut_penalty, sc), plaus)
    kp, sc, win = kp[good], sc[good], win[good]
    keep = merge_duplicates(kp, sc, merge)
    return FramePoses(kp[keep], sc[keep], win[keep], len(kps))


def square_window(xyxy, width_px: int, height_px: int, margin: float = 0.25
                  ) -> tuple[int, int, int, int] | None:
    """Square crop around a box, side ``(1 + 2 margin) * max(w, h)``, clipped to the image;
    None when less than 2 px of it is inside."""
    x0, y0, x1, y1 = (float(v) for v in xyxy)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    half = 0.5 * (1.0 + 2.0 * margin) * max(x1 - x0, y1 - y0)
    a, b = max(0, math.floor(cx - half)), max(0, math.floor(cy - half))
    c, d = min(width_px, math.ceil(cx + half)), min(height_px, math.ceil(cy + half))
    return None if c - a < 2 or d - b < 2 else (a, b, c, d)


def add_guided_poses(image_rgb: np.ndarray, estimate_all, first: FramePoses,
                     guide_boxes: np.ndarray, merge: MergeParams, plaus: PlausibilityParams,
                     margin: float = 0.25, covered_iou: float = 0.3) -> FramePoses:
    """Second pass over people a first pass missed, in crops around guide boxes (e.g. the
    LiDAR people projected through a camera's coarse pose).

    Args:
        image_rgb: (H, W, 3) uint8.
        estimate_all: as in ``detect_frame_poses``.
        first: the first pass of this frame.
        guide_boxes: (G, 4) xyxy pixels where people are expected.
        margin: crop enlargement per side, fraction of the box's longer side.
        covered_iou: a guide box overlapping a first-pass pose's keypoint box by at least
            this IoU is already found and is not searched again.
    Returns:
        The first pass's poses plus the new ones, merged.
    """
    H, W = image_rgb.shape[:2]
    g = np.asarray(guide_boxes, np.float64).reshape(-1, 4)
    if len(first.scores):
        g = g[box_iou_pairs(g, keypoint_boxes(first.keypoints_px)).max(1) < covered_iou]
    wins = [w for w in (square_window(b, W, H, margin) for b in g) if w is not None]
    if not wins:
        return first
    no_tiles = TileParams(tile_px=max(W, H), stride_px=max(W, H), whole_image_px=0)
    new = detect_frame_poses(image_rgb, estimate_all, no_tiles, merge, plaus,
                             extra_windows=tuple(wins), include_tiles=False)
    kp = np.concatenate([first.keypoints_px, new.keypoints_px])
    sc = np.concatenate([first.scores, new.scores])
    win = np.concatenate([first.window, new.window])
    keep = merge_duplicates(kp, sc, merge)
    return FramePoses(kp[keep], sc[keep], win[keep], first.num_raw + new.num_raw)
