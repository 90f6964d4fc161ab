"""``freecap detect2d`` without mediapipe: the clear error path, and the whole pipeline
(inputs, boxes, crops, pixel mapping, session output) with a stand-in estimator that finds a
bright dot, so that every coordinate is known."""

from __future__ import annotations

import json
import shutil
import sys

import cv2
import numpy as np
import pytest
import yaml

from freecap_graph.cli.main import main
from freecap_graph.core.skeleton import BLAZEPOSE33
from freecap_graph.frontend import detect2d
from freecap_graph.frontend.detect2d import (
    PoseEstimator2D,
    crop_window,
    detect_keypoints,
    iter_frames,
    landmarks_to_pixels,
    open_frames,
    read_boxes,
    write_detections,
)
from freecap_graph.io.errors import InputError
from freecap_graph.io.session import read_session, write_session
from tests.conftest import make_random_session

W, H = 200, 160


class BrightestPixel(PoseEstimator2D):
    """Every landmark at the crop's brightest pixel (column / width, row / height); none
    when the crop is dark. Confidence 0.8."""

    def __init__(self, *args, **kwargs) -> None:
        self.crops: list[tuple[int, int]] = []
        self.closed = False

    def estimate(self, image_rgb):
        self.crops.append(image_rgb.shape[:2])
        g = image_rgb[..., 0].astype(float)
        if g.max() < 128:
            return None
        r, c = np.unravel_index(np.argmax(g), g.shape)
        return np.tile([c / g.shape[1], r / g.shape[0], 0.8], (33, 1))

    def close(self):
        self.closed = True


DOTS = {  # frame -> track -> (x, y) pixel of its dot
    0: {1: (50, 40), 2: (150, 120)},
    1: {1: (55, 42), 2: (148, 118)},
    2: {1: (60, 44)},
}


@pytest.fixture
def images(tmp_path):
    d = tmp_path / "frames"
    d.mkdir()
    for f, dots in DOTS.items():
        img = np.zeros((H, W, 3), np.uint8)
        for x, y in dots.values():
            img[y, x] = 255
        cv2.imwrite(str(d / f"{f:06d}.png"), img)
    return d


@pytest.fixture
def boxes_file(tmp_path):
    entries = []
    for f, dots in DOTS.items():
        for tid, (x, y) in dots.items():
            key = {"frame": f} if f != 1 else {"image": f"{f:06d}.png"}
            entries.append({**key, "track_id": tid, "xyxy": [x - 10, y - 20, x + 10, y + 20]})
    p = tmp_path / "boxes.json"
    p.write_text(json.dumps({"boxes": entries}))
    return p


def test_without_mediapipe_exits_2_with_install_hint(images, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mediapipe", None)  # import mediapipe -> ImportError
    rc = main(["-q", "detect2d", str(images), "--out", str(tmp_path / "kp.npz")])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "mediapipe" in err and "make detect-setup" in err
    assert not (tmp_path / "kp.npz").exists()


def test_boxes_are_cropped_and_mapped_back_to_image_pixels(images, boxes_file):
    est = BrightestPixel()
    src = open_frames([images], fps=10.0)
    det = detect_keypoints(iter_frames(src), est, src.fps, read_boxes(boxes_file))
    p = det.people
    assert p.convention == "blazepose33" and p.keypoints_px.shape == (2, 3, 33, 3)
    np.testing.assert_array_equal(p.track_ids, [1, 2])
    np.testing.assert_allclose(p.timestamps_s, [0.0, 0.1, 0.2])
    for f, dots in DOTS.items():
        for m, tid in enumerate(p.track_ids):
            kp = p.keypoints_px[m, f]
            if tid in dots:
                np.testing.assert_allclose(kp[:, :2], np.tile(dots[tid], (33, 1)), atol=1e-9)
                np.testing.assert_allclose(kp[:, 2], 0.8)
            else:
                assert np.isnan(kp[:, :2]).all() and (kp[:, 2] == 0).all()
    # one square crop per box: 40 px box side * (1 + 2 * 0.25) = 60 px
    assert len(est.crops) == 5 and all(c == (60, 60) for c in est.crops)
    assert (det.width_px, det.height_px) == (W, H)


def test_cli_writes_a_session_camera_file(images, boxes_file, tmp_path, monkeypatch):
    monkeypatch.setattr(detect2d, "MediaPipePose", BrightestPixel)
    out = tmp_path / "out"
    rc = main(["-q", "detect2d", str(images), "--boxes", str(boxes_file), "--out", str(out),
               "--camera-id", "camX", "--fps", "25"])
    assert rc == 0
    npz = out / "camX.npz"
    with np.load(npz, allow_pickle=False) as z:
        assert str(z["keypoint_convention"]) == "blazepose33"
        assert (int(z["width_px"]), int(z["height_px"])) == (W, H)
        assert z["frame_names"].tolist() == ["000000.png", "000001.png", "000002.png"]
    # the file is a valid camera of a session
    s = write_session(make_random_session(cams=1), tmp_path / "sess")
    m = yaml.safe_load((s / "session.yaml").read_text())
    shutil.copy(npz, s / "cameras" / "camX.npz")      # a session's files live inside it
    m["cameras"][0].update(keypoint_convention="blazepose33", observations="cameras/camX.npz")
    (s / "session.yaml").write_text(yaml.safe_dump(m))
    cam = read_session(s).cameras[0]
    assert cam.people.convention == "blazepose33"
    assert cam.people.keypoints_px.shape == (2, 3, BLAZEPOSE33.num_joints, 3)
    np.testing.assert_allclose(cam.people.timestamps_s, [0.0, 0.04, 0.08])
    np.testing.assert_allclose(cam.people.keypoints_px[0, 2, 0, :2], DOTS[2][1])


def test_whole_image_is_one_track_without_boxes(images, tmp_path):
    det = detect_keypoints(iter_frames(open_frames([images])), BrightestPixel(), 30.0)
    assert det.people.track_ids.tolist() == [0]
    assert (det.people.keypoints_px[0, :, :, 2] == 0.8).all()
    path = write_detections(tmp_path / "a.npz", det)
    assert path.stat().st_size > 0


def test_video_input(tmp_path):
    path = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 12.0, (W, H))
    if not vw.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG")
    for x in (40, 80, 120, 160):
        img = np.zeros((H, W, 3), np.uint8)
        cv2.circle(img, (x, 80), 3, (255, 255, 255), -1)
        vw.write(img)
    vw.release()
    src = open_frames([path])
    assert src.video == path and src.fps == pytest.approx(12.0) and src.name == "clip"
    det = detect_keypoints(iter_frames(src), BrightestPixel(), src.fps)
    np.testing.assert_allclose(det.people.timestamps_s, np.arange(4) / 12.0)
    np.testing.assert_allclose(det.people.keypoints_px[0, :, 0, 0], [40, 80, 120, 160], atol=3)


def test_crop_window_is_square_with_margin_and_clipped():
    assert crop_window([40, 20, 60, 60], 200, 160, margin=0.25) == (20, 10, 80, 70)
    assert crop_window([0, 0, 20, 40], 200, 160, margin=0.25) == (0, 0, 40, 50)
    assert crop_window([300, 300, 320, 340], 200, 160) is None
    px = landmarks_to_pixels(np.array([[0.5, 0.25, 1.7], [np.nan, 0.1, 0.9]]), (20, 10, 80, 70))
    np.testing.assert_allclose(px[0], [50.0, 25.0, 1.0])
    assert np.isnan(px[1, :2]).all() and px[1, 2] == 0.0


def test_bad_inputs_are_input_errors(tmp_path):
    bad = tmp_path / "b.json"
    bad.write_text(json.dumps({"boxes": [{"frame": 0, "track_id": 1, "xyxy": [5, 5, 1, 9]}]}))
    with pytest.raises(InputError, match=r"boxes\[0\]\.xyxy"):
        read_boxes(bad)
    bad.write_text(json.dumps({"boxes": [{"track_id": 1, "xyxy": [0, 0, 1, 1]}]}))
    with pytest.raises(InputError, match="needs 'frame'"):
        read_boxes(bad)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no image files"):
        open_frames([empty])
    d = tmp_path / "mixed"
    d.mkdir()
    cv2.imwrite(str(d / "a.png"), np.zeros((10, 10, 3), np.uint8))
    cv2.imwrite(str(d / "b.png"), np.zeros((12, 10, 3), np.uint8))
    with pytest.raises(InputError, match="differs from the first frame"):
        list(iter_frames(open_frames([d])))
