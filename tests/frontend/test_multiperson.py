"""frontend.multiperson and detect2d.detect_people on hand-made BlazePose-33 poses."""

from __future__ import annotations

import numpy as np
import pytest

from freecap_graph.core.skeleton import BLAZEPOSE33
from freecap_graph.frontend import detect2d
from freecap_graph.frontend.detect2d import Frame, detect_people
from freecap_graph.frontend.multiperson import (
    MergeParams,
    PlausibilityParams,
    TileParams,
    body_plausible,
    cut_by_tile,
    detect_frame_poses,
    foot_height_line,
    foot_height_plausible,
    keypoint_boxes,
    merge_duplicates,
    tile_windows,
)

J = {n: i for i, n in enumerate(BLAZEPOSE33.joint_names)}

# A standing person 1.0 unit tall (y down): head at 0, ankles at 1.
_UNIT = {
    "nose": (0.0, 0.05), "left_eye_inner": (0.01, 0.04), "left_eye": (0.02, 0.04),
    "left_eye_outer": (0.03, 0.04), "right_eye_inner": (-0.01, 0.04), "right_eye": (-0.02, 0.04),
    "right_eye_outer": (-0.03, 0.04), "left_ear": (0.05, 0.05), "right_ear": (-0.05, 0.05),
    "mouth_left": (0.015, 0.08), "mouth_right": (-0.015, 0.08),
    "left_shoulder": (0.12, 0.2), "right_shoulder": (-0.12, 0.2),
    "left_elbow": (0.15, 0.35), "right_elbow": (-0.15, 0.35),
    "left_wrist": (0.16, 0.48), "right_wrist": (-0.16, 0.48),
    "left_pinky": (0.16, 0.52), "right_pinky": (-0.16, 0.52),
    "left_index": (0.17, 0.52), "right_index": (-0.17, 0.52),
    "left_thumb": (0.15, 0.51), "right_thumb": (-0.15, 0.51),
    "left_hip": (0.08, 0.52), "right_hip": (-0.08, 0.52),
    "left_knee": (0.09, 0.75), "right_knee": (-0.09, 0.75),
    "left_ankle": (0.09, 0.96), "right_ankle": (-0.09, 0.96),
    "left_heel": (0.08, 0.98), "right_heel": (-0.08, 0.98),
    "left_foot_index": (0.12, 1.0), "right_foot_index": (-0.12, 1.0),
}


def person(cx: float, foot_y: float, height: float, conf: float = 0.9) -> np.ndarray:
    """(33, 3) pose: feet at ``foot_y``, ``height`` px tall, centred on ``cx``."""
    kp = np.zeros((33, 3))
    for name, (x, y) in _UNIT.items():
        kp[J[name]] = (cx + x * height, foot_y - (1.0 - y) * height, conf)
    return kp


def test_tiles_cover_the_image_with_overlap():
    wins = tile_windows(960, 540, TileParams(tile_px=512, stride_px=384))
    assert wins == [(0, 0, 512, 512), (384, 0, 896, 512), (448, 0, 960, 512),
                    (0, 28, 512, 540), (384, 28, 896, 540), (448, 28, 960, 540)]
    cover = np.zeros((540, 960), bool)
    for x0, y0, x1, y1 in wins:
        cover[y0:y1, x0:x1] = True
    assert cover.all()
    assert tile_windows(300, 200, TileParams()) == [(0, 0, 300, 200)]


def test_keypoint_boxes_and_cut_by_inner_tile_edge():
    kp = np.stack([person(100, 300, 200), person(500, 300, 200)])
    kp[1, :, 2] = 0.0
    b = keypoint_boxes(kp, min_conf=0.5)
    np.testing.assert_allclose(b[0], [100 - 0.17 * 200, 108, 100 + 0.17 * 200, 300])
    assert np.isnan(b[1]).all()
    boxes = np.array([[10, 10, 98, 200], [10, 10, 98, 200], [300, 10, 958, 200]], float)
    wins = np.array([[0, 0, 100, 512], [0, 0, 300, 512], [300, 0, 960, 512]])
    # 0: reaches x=100, an edge inside the 960 px image; 1: well inside its window;
    # 2: reaches the image's own right edge and its left tile edge (x=300): cut on the left
    np.testing.assert_array_equal(cut_by_tile(boxes, wins, 960, 540, 4.0), [True, False, True])
    boxes[2, 0] = 320.0
    assert not cut_by_tile(boxes[2:], wins[2:], 960, 540, 4.0)[0]


def test_merge_keeps_one_per_person_but_separates_overlapping_people():
    a = person(200, 400, 200)
    a_dup = a.copy()
    a_dup[:, :2] += 3.0  # the same person from another tile
    behind = person(225, 395, 190)  # one behind the other: boxes overlap, keypoints do not
    far = person(700, 300, 80)
    kp = np.stack([a_dup, a, behind, far])
    keep = merge_duplicates(kp, np.array([0.8, 0.9, 0.85, 0.7]), MergeParams())
    assert keep.tolist() == [1, 2, 3]


def test_body_plausibility_rejects_broken_poses():
    p = PlausibilityParams()
    good = person(200, 400, 200)
    long_arm = good.copy()
    long_arm[J["left_wrist"], :2] = good[J["left_elbow"], :2] + (0, 300)
    upside = good.copy()
    upside[:, 1] = 2 * 400 - upside[:, 1]
    tiny = person(200, 400, 10)
    dim = good.copy()
    dim[:, 2] = 0.1
    kp = np.stack([good, long_arm, upside, tiny, dim])
    ok = body_plausible(kp, np.array([0.9, 0.9, 0.9, 0.9, 0.9]), p)
    assert ok.tolist() == [True, False, False, False, False]
    assert not body_plausible(good[None], np.array([0.2]), p)[0]  # low presence


def test_foot_to_height_line_rejects_a_person_in_a_tree():
    # level camera: height = 0.5 * (foot_y - 200) for people on the ground
    feet = np.array([260, 300, 340, 380, 420, 460, 500, 520, 280, 440], float)
    people = [person(50 + 80 * i, y, 0.5 * (y - 200)) for i, y in enumerate(feet)]
    line = foot_height_line(feet, 0.5 * (feet - 200))
    assert line == pytest.approx((0.5, -100.0))
    tree = person(900, 250, 120)  # feet high in the image, far too tall for it
    ok = foot_height_plausible(np.stack(people + [tree]), PlausibilityParams())
    assert ok[:-1].all() and not ok[-1]
    # too few poses to fit: nothing is rejected
    assert foot_height_plausible(np.stack(people[:3] + [tree]), PlausibilityParams()).all()


class TwoPeopleDetector:
    """Finds the two people it knows in any image that shows them whole (stands in for the
    PoseLandmarker: poses normalised to the image, 4 columns)."""

    def __init__(self, people_px: list[np.ndarray], full_size: tuple[int, int]):
        self.people = people_px
        self.full = full_size
        self.calls: list[tuple[int, int]] = []
        self.offset = (0, 0)

    def estimate_all(self, image_rgb):
        h, w = image_rgb.shape[:2]
        self.calls.append((w, h))
        # the image carries its window in its first pixel (see frames below)
        x0, y0 = int(image_rgb[0, 0, 0]) * 8, int(image_rgb[0, 0, 1])
        scale = 1.0
        if (w, h) != self.full and image_rgb[0, 0, 2] == 255:  # the downscaled whole image
            x0 = y0 = 0
            scale = self.full[0] / w
        out = []
        for kp in self.people:
            xs, ys = (kp[:, 0] - x0) / scale, (kp[:, 1] - y0) / scale
            if xs.min() >= 0 and ys.min() >= 0 and xs.max() < w and ys.max() < h:
                out.append(np.c_[xs / w, ys / h, np.full(33, 0.9), np.full(33, 0.95)])
        return out


def test_detect_frame_poses_maps_tiles_back_and_merges(monkeypatch):
    W, H = 960, 540
    people = [person(200, 300, 120), person(700, 500, 200)]
    est = TwoPeopleDetector(people, (W, H))

    import cv2

    real_resize = cv2.resize

    def resize(img, size, interpolation=None):
        out = real_resize(img, size, interpolation=interpolation)
        out[0, 0] = (0, 0, 255)
        return out

    monkeypatch.setattr(cv2, "resize", resize)
    img = np.zeros((H, W, 3), np.uint8)
    tiles = TileParams(tile_px=512, stride_px=384, whole_image_px=480)
    # tag each tile's origin in its top-left pixel so the stand-in knows where it looks
    for x0, y0, _, _ in tile_windows(W, H, tiles):
        img[y0, x0] = (x0 // 8, y0, 0)
    fp = detect_frame_poses(img, est.estimate_all, tiles, MergeParams(), PlausibilityParams())
    assert (480, 270) in est.calls and est.calls.count((512, 512)) == 6
    assert fp.num_raw > 2 and len(fp.scores) == 2
    got = sorted(fp.keypoints_px, key=lambda k: k[0, 0])
    for g, want in zip(got, people):
        np.testing.assert_allclose(g[:, :2], want[:, :2], atol=1.5)


class Walkers:
    """Two people walking right, one per 'image'; ``estimate_all`` gets the whole frame."""

    def __init__(self):
        self.f = 0

    def estimate_all(self, image_rgb):
        h, w = image_rgb.shape[:2]
        f = int(image_rgb[0, 0, 0])
        out = []
        for kp in (person(100 + 5 * f, 300, 150), person(400 + 5 * f, 400, 220)):
            out.append(np.c_[kp[:, 0] / w, kp[:, 1] / h, np.full(33, 0.9), np.full(33, 0.95)])
        return out


def test_detect_people_links_tracks():
    frames = []
    for f in range(6):
        img = np.zeros((500, 500, 3), np.uint8)
        img[0, 0] = (0, 0, f)  # BGR: the stand-in reads the frame index from red
        frames.append(Frame(f, f"frame_{f:06d}", f / 10.0, img))
    res = detect_people(iter(frames), Walkers(), 10.0, TileParams(tile_px=512, stride_px=384,
                                                                    whole_image_px=0))
    p = res.detections.people
    assert len(p.track_ids) == 2 and p.keypoints_px.shape == (2, 6, 33, 3)
    assert all(len(d) == 2 for d in res.per_frame)
    # each track keeps its person: x of the nose moves 5 px per frame
    nose = p.keypoints_px[:, :, J["nose"], 0]
    np.testing.assert_allclose(np.diff(nose, axis=1), 5.0, atol=1e-9)
    assert sorted(nose[:, 0].round()) == [100, 400]
    assert res.num_foot_rejected == 0 and detect2d.BLAZEPOSE33.name == p.convention


class NearOnly:
    """Finds a person only when it fills at least 40% of the image height (BlazePose's
    detector likes near, large people); the window origin comes from ``origins``."""

    def __init__(self, people_px, origins):
        self.people, self.origins = people_px, origins

    def estimate_all(self, image_rgb):
        h, w = image_rgb.shape[:2]
        x0, y0 = self.origins.pop(0)
        out = []
        for kp in self.people:
            xs, ys = kp[:, 0] - x0, kp[:, 1] - y0
            inside = xs.min() >= 0 and ys.min() >= 0 and xs.max() < w and ys.max() < h
            if inside and ys.max() - ys.min() >= 0.4 * h:
                out.append(np.c_[xs / w, ys / h, np.full(33, 0.9), np.full(33, 0.95)])
        return out


def test_guided_second_pass_finds_the_missed_far_person():
    from freecap_graph.frontend.multiperson import FramePoses, add_guided_poses, square_window

    W, H = 960, 540
    near, far = person(200, 500, 300), person(700, 300, 60)
    first = FramePoses(near[None], np.array([0.95]), np.array([[0, 0, W, H]]), 1)
    guide = keypoint_boxes(np.stack([near, far]))  # the near one is found already
    win = square_window(guide[1], W, H, 0.25)
    est = NearOnly([near, far], [win[:2]])
    out = add_guided_poses(np.zeros((H, W, 3), np.uint8), est.estimate_all, first, guide,
                           MergeParams(), PlausibilityParams())
    assert est.origins == []  # exactly one crop: the far person's
    assert len(out.scores) == 2
    np.testing.assert_allclose(sorted(out.keypoints_px, key=lambda k: k[0, 0])[1][:, :2],
                               far[:, :2], atol=1e-6)
