"""Intrinsics from OpenCV / ROS / plain calibration files, fx fy cx cy, or a field of view."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from freecap_graph.io.errors import InputError
from freecap_graph.io.intrinsics import load_intrinsics

K = np.array([[1000.0, 0.0, 639.5], [0.0, 1002.0, 359.5], [0.0, 0.0, 1.0]])
DIST5 = np.array([0.1, -0.2, 0.001, 0.002, 0.05])


def _opencv_file(path, K=K, dist=DIST5, size=None):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if size is not None:
        fs.write("image_width", size[0])
        fs.write("image_height", size[1])
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", dist.reshape(1, -1))
    fs.release()
    return path


@pytest.mark.parametrize("name", ["calib.yaml", "calib.json"])
def test_opencv_filestorage_file(tmp_path, name):
    _opencv_file(tmp_path / name)
    got = load_intrinsics(name, 1280, 720, base=tmp_path)
    np.testing.assert_allclose(got.intrinsics.K, K)
    np.testing.assert_allclose(got.intrinsics.dist, DIST5)
    assert (got.intrinsics.width_px, got.intrinsics.height_px) == (1280, 720)
    assert not got.approximate and got.source == str(tmp_path / name)


def test_old_opencv_yaml_directive_and_rational_model(tmp_path, caplog):
    data = ", ".join(str(v) for v in K.ravel())
    (tmp_path / "old.yml").write_text(
        "%YAML:1.0\n---\nK: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
        f"   data: [ {data} ]\n"
        "dist: !!opencv-matrix\n   rows: 1\n   cols: 8\n   dt: d\n"
        "   data: [ 0.1, -0.2, 0.001, 0.002, 0.05, 0.3, 0.0, 0.0 ]\n")
    got = load_intrinsics(tmp_path / "old.yml", 1280, 720)
    np.testing.assert_allclose(got.intrinsics.K, K)
    np.testing.assert_allclose(got.intrinsics.dist, DIST5)  # first 5 kept
    assert "dropped" in caplog.text


def test_plain_yaml_and_json_with_nested_K(tmp_path):
    (tmp_path / "k.yaml").write_text(f"K: {K.tolist()}\nD: [0.1, -0.2, 0.001, 0.002]\n")
    got = load_intrinsics(tmp_path / "k.yaml", 1280, 720)
    np.testing.assert_allclose(got.intrinsics.K, K)
    np.testing.assert_allclose(got.intrinsics.dist, [0.1, -0.2, 0.001, 0.002, 0.0])  # padded
    (tmp_path / "k.json").write_text(json.dumps({"camera_matrix": K.ravel().tolist()}))
    got = load_intrinsics(tmp_path / "k.json", 1280, 720)
    np.testing.assert_allclose(got.intrinsics.K, K)
    np.testing.assert_array_equal(got.intrinsics.dist, np.zeros(5))


def test_ros_camera_info_yaml_scaled_to_the_video(tmp_path):
    (tmp_path / "ros.yaml").write_text(
        "image_width: 1280\nimage_height: 720\ncamera_name: cam\n"
        f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: {K.ravel().tolist()}\n"
        "distortion_model: plumb_bob\n"
        f"distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: {DIST5.tolist()}\n")
    got = load_intrinsics(tmp_path / "ros.yaml", 1920, 1080)
    s = 1.5
    np.testing.assert_allclose(got.intrinsics.K[[0, 1], [0, 1]], [1000 * s, 1002 * s])
    # pixel centres kept: the image centre (639.5, 359.5) maps to (959.5, 539.5)
    np.testing.assert_allclose(got.intrinsics.K[:2, 2], [959.5, 539.5])
    np.testing.assert_allclose(got.intrinsics.dist, DIST5)  # normalised: not scaled
    assert "scaled from 1280x720" in got.source
    # the same size: unchanged
    np.testing.assert_allclose(load_intrinsics(tmp_path / "ros.yaml", 1280, 720).intrinsics.K,
                               K)


def test_mapping_specs(tmp_path):
    got = load_intrinsics({"fx": 1400, "fy": 1401, "cx": 960, "cy": 540,
                           "dist": [0.01, 0, 0, 0, 0]}, 1920, 1080)
    np.testing.assert_allclose(got.intrinsics.K, [[1400, 0, 960], [0, 1401, 540], [0, 0, 1]])
    assert got.intrinsics.dist[0] == 0.01 and not got.approximate
    fov = load_intrinsics({"hfov_deg": 90}, 1920, 1080)
    assert fov.approximate and "approximate" in fov.source
    np.testing.assert_allclose(fov.intrinsics.fx, 960.0)  # f = (w / 2) / tan(45 deg)


def test_bad_intrinsics_are_input_errors(tmp_path):
    (tmp_path / "nok.yaml").write_text("dist: [0, 0, 0, 0, 0]\n")
    with pytest.raises(InputError, match=r"nok\.yaml: K: no camera matrix"):
        load_intrinsics(tmp_path / "nok.yaml", 1280, 720)
    _opencv_file(tmp_path / "c.yaml", size=(1280, 720))
    with pytest.raises(InputError, match=r"c\.yaml: image_width: calibrated at 1280x720"):
        load_intrinsics(tmp_path / "c.yaml", 1080, 1920)  # a portrait video
    with pytest.raises(InputError, match=r"c\.yaml: image_width: .*1920x1088"):
        load_intrinsics(tmp_path / "c.yaml", 1920, 1088)  # 0.7 % off: a crop, not a scale
    _opencv_file(tmp_path / "nosize.yaml")
    with pytest.raises(InputError, match=r"nosize\.yaml: K: principal point .* outside"):
        load_intrinsics(tmp_path / "nosize.yaml", 320, 180)
    with pytest.raises(InputError, match=r"missing\.yaml: intrinsics: file not found"):
        load_intrinsics("missing.yaml", 1280, 720, base=tmp_path)
    (tmp_path / "k6.yaml").write_text(f"K: {K.tolist()}\ndist: [1, 2, 3, 4, 5, 6]\n")
    with pytest.raises(InputError, match=r"k6\.yaml: dist: 6 coefficients"):
        load_intrinsics(tmp_path / "k6.yaml", 1280, 720)
    (tmp_path / "k8.yaml").write_text("K: [1, 2, 3]\n")
    with pytest.raises(InputError, match=r"k8\.yaml: K: expected 9 numbers, got 3"):
        load_intrinsics(tmp_path / "k8.yaml", 1280, 720)
    (tmp_path / "fish.yaml").write_text(f"K: {K.tolist()}\ndistortion_model: equidistant\n")
    with pytest.raises(InputError, match=r"fish\.yaml: distortion_model: 'equidistant'"):
        load_intrinsics(tmp_path / "fish.yaml", 1280, 720)
    (tmp_path / "bad.yaml").write_text("K: [1, 2\n")
    with pytest.raises(InputError, match=r"bad\.yaml: intrinsics: not YAML"):
        load_intrinsics(tmp_path / "bad.yaml", 1280, 720)
    with pytest.raises(InputError, match=r"rec: intrinsics: missing cy"):
        load_intrinsics({"fx": 1, "fy": 1, "cx": 1}, 1280, 720, base=tmp_path / "rec")
    with pytest.raises(InputError, match=r"intrinsics\.fx: not a number: 'big'"):
        load_intrinsics({"fx": "big", "fy": 1, "cx": 1, "cy": 1}, 1280, 720)
    with pytest.raises(InputError, match=r"intrinsics\.hfov_deg: 200.0 is not in"):
        load_intrinsics({"hfov_deg": 200}, 1280, 720)
    with pytest.raises(InputError, match=r"intrinsics\.fx: focal length -5 px is not > 0"):
        load_intrinsics({"fx": -5, "fy": 1, "cx": 1, "cy": 1}, 1280, 720)
    (tmp_path / "neg.yaml").write_text("K: [[-9, 0, 600], [0, 9, 300], [0, 0, 1]]\n")
    with pytest.raises(InputError, match=r"neg\.yaml: K: .*focal lengths must be positive"):
        load_intrinsics(tmp_path / "neg.yaml", 1280, 720)
