"""OpenPose and COCO-results importers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from freecap_graph.core.skeleton import COCO17
from freecap_graph.io.errors import InputError
from freecap_graph.io.keypoints2d import read_coco_results, read_openpose_folder

# OpenPose's COCO-18 keypoint order, written out independently of the importer's table.
_COCO18_NAMES = (
    "nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder",
    "left_elbow", "left_wrist", "right_hip", "right_knee", "right_ankle", "left_hip",
    "left_knee", "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear",
)


def _kp(k: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    kp = np.column_stack([rng.uniform(0, 640, k), rng.uniform(0, 480, k),
                          rng.uniform(0.1, 1.0, k)])
    return kp


def _openpose_doc(people: list[dict]) -> dict:
    return {"version": 1.3, "people": people}


def _person(kp: np.ndarray, person_id=None) -> dict:
    d = {"person_id": [-1] if person_id is None else person_id,
         "pose_keypoints_2d": kp.reshape(-1).tolist(),
         "face_keypoints_2d": [], "hand_left_keypoints_2d": []}
    return d


def _write(path, doc) -> None:
    path.write_text(json.dumps(doc))


@pytest.fixture
def body25_folder(tmp_path):
    a, b, c = _kp(25, 0), _kp(25, 1), _kp(25, 2)
    a[3] = (0.0, 0.0, 0.0)  # an undetected keypoint, as OpenPose writes it
    _write(tmp_path / "clip_000000000010_keypoints.json", _openpose_doc([_person(c, [5])]))
    _write(tmp_path / "clip_000000000000_keypoints.json",
           _openpose_doc([_person(a), _person(b)]))
    _write(tmp_path / "clip_000000000002_keypoints.json", _openpose_doc([]))
    (tmp_path / "clip_000000000002_rendered.png").write_bytes(b"not json")  # ignored
    return tmp_path, (a, b, c)


def test_openpose_body25(body25_folder):
    folder, (a, b, _) = body25_folder
    seq = read_openpose_folder(folder)
    assert seq.convention == "openpose_body25"
    np.testing.assert_array_equal(seq.frame_ids, [0, 2, 10])  # numeric, not lexical
    assert [len(f) for f in seq.detections] == [2, 0, 1]
    d0, d1 = seq.detections[0]
    np.testing.assert_array_equal(d0.keypoints_px, a)
    np.testing.assert_array_equal(d1.keypoints_px, b)
    assert d0.track_id == -1 and seq.detections[2][0].track_id == 5
    vis = np.arange(25) != 3
    assert d0.score == pytest.approx(a[vis, 2].mean())
    # the bbox ignores the (0, 0) undetected keypoint
    np.testing.assert_allclose(d0.bbox_xyxy, [a[vis, 0].min(), a[vis, 1].min(),
                                              a[vis, 0].max(), a[vis, 1].max()])
    assert seq.num_detections == 3
    assert not d0.keypoints_px.flags.writeable


def test_openpose_coco18_becomes_coco17(tmp_path):
    kp = _kp(18, 3)
    kp[:, 0] = np.arange(18)  # x encodes the COCO-18 index
    _write(tmp_path / "f_7_keypoints.json", _openpose_doc([_person(kp, 3)]))
    seq = read_openpose_folder(tmp_path)
    assert seq.convention == "coco17"
    got = seq.detections[0][0].keypoints_px
    assert got.shape == (17, 3)
    expected = [_COCO18_NAMES.index(n) for n in COCO17.joint_names]
    np.testing.assert_array_equal(got[:, 0], expected)
    assert seq.detections[0][0].track_id == 3


def test_openpose_nobody_anywhere_defaults_to_body25(tmp_path, caplog):
    _write(tmp_path / "a_0_keypoints.json", _openpose_doc([]))
    seq = read_openpose_folder(tmp_path)
    assert seq.convention == "openpose_body25" and seq.num_detections == 0
    assert "no person detected" in caplog.text


def _expect(call, path_end: str, field: str, reason: str) -> InputError:
    with pytest.raises(InputError) as ei:
        call()
    e = ei.value
    assert e.path.endswith(path_end), str(e)
    assert e.field == field, str(e)
    assert reason in e.reason, str(e)
    assert str(e) == f"{e.path}: {e.field}: {e.reason}"
    return e


def test_openpose_truncated_json(body25_folder):
    folder, _ = body25_folder
    p = folder / "clip_000000000010_keypoints.json"
    p.write_text(p.read_text()[:-40])
    _expect(lambda: read_openpose_folder(folder), p.name, "json", "truncated JSON at line 1")


def test_openpose_corrupt_json(body25_folder):
    folder, _ = body25_folder
    p = folder / "clip_000000000000_keypoints.json"
    p.write_text('{"people": [}, 1]}\n')
    _expect(lambda: read_openpose_folder(folder), p.name, "json",
            "corrupt JSON at line 1 column 13")


def test_openpose_wrong_length(tmp_path):
    _write(tmp_path / "x_1_keypoints.json",
           _openpose_doc([_person(_kp(25, 0)), _person(_kp(20, 1))]))
    _expect(lambda: read_openpose_folder(tmp_path), "x_1_keypoints.json",
            "people[1].pose_keypoints_2d", "expected 75 (BODY_25) or 54 (COCO-18) values, got 60")


def test_openpose_nan(tmp_path):
    p = tmp_path / "x_1_keypoints.json"
    kp = _kp(25, 0)
    kp[4, 1] = np.nan
    _write(p, _openpose_doc([_person(kp)]))  # json.dumps writes NaN
    assert "NaN" in p.read_text()
    _expect(lambda: read_openpose_folder(tmp_path), p.name,
            "people[0].pose_keypoints_2d[13]", "NaN/inf not allowed")


def test_openpose_non_number_and_negative_conf(tmp_path):
    p = tmp_path / "x_1_keypoints.json"
    vals = _kp(25, 0).reshape(-1).tolist()
    vals[5] = "0.5"
    _write(p, _openpose_doc([{"pose_keypoints_2d": vals}]))
    _expect(lambda: read_openpose_folder(tmp_path), p.name, "people[0].pose_keypoints_2d[5]",
            "expected a number, got '0.5'")
    vals[5] = -0.5
    _write(p, _openpose_doc([{"pose_keypoints_2d": vals}]))
    _expect(lambda: read_openpose_folder(tmp_path), p.name, "people[0].pose_keypoints_2d[5]",
            "confidence must be >= 0")


def test_openpose_mixed_layouts(tmp_path):
    _write(tmp_path / "x_1_keypoints.json", _openpose_doc([_person(_kp(25, 0))]))
    _write(tmp_path / "x_2_keypoints.json", _openpose_doc([_person(_kp(18, 0))]))
    _expect(lambda: read_openpose_folder(tmp_path), "x_2_keypoints.json",
            "people[0].pose_keypoints_2d", "COCO-18 layout, but x_1_keypoints.json is BODY_25")


def test_openpose_folder_problems(tmp_path):
    _expect(lambda: read_openpose_folder(tmp_path / "nope"), "nope", "path", "not a directory")
    _expect(lambda: read_openpose_folder(tmp_path), tmp_path.name, "path",
            "no *_keypoints.json files")
    _write(tmp_path / "a_01_keypoints.json", _openpose_doc([]))
    _write(tmp_path / "b_1_keypoints.json", _openpose_doc([]))
    e = _expect(lambda: read_openpose_folder(tmp_path), "_keypoints.json", "file name",
                "frame number 1 also used by")
    assert "a_01" in str(e) and "b_1" in str(e)


def test_openpose_no_frame_number(tmp_path):
    _write(tmp_path / "clip_keypoints.json", _openpose_doc([]))
    _expect(lambda: read_openpose_folder(tmp_path), "clip_keypoints.json", "file name",
            "no frame number")


def test_openpose_not_openpose(tmp_path):
    _write(tmp_path / "x_3_keypoints.json", {"persons": []})
    _expect(lambda: read_openpose_folder(tmp_path), "x_3_keypoints.json", "people", "missing")
    _write(tmp_path / "x_3_keypoints.json", {"people": [{"pose": []}]})
    _expect(lambda: read_openpose_folder(tmp_path), "x_3_keypoints.json",
            "people[0].pose_keypoints_2d", "missing")


# --- COCO results -----------------------------------------------------------------------

def _result(image_id, kp, score=0.9, **extra) -> dict:
    return {"image_id": image_id, "category_id": 1, "keypoints": kp.reshape(-1).tolist(),
            "score": score, **extra}


@pytest.fixture
def coco_file(tmp_path):
    a, b, c = _kp(17, 10), _kp(17, 11), _kp(17, 12)
    doc = [_result(42, a, 0.8, track_id=2), _result(7, b, 0.5),
           _result(42, c, 0.95, bbox=[10.0, 20.0, 30.0, 40.0])]
    p = tmp_path / "results.json"
    _write(p, doc)
    return p, (a, b, c)


def test_coco_results(coco_file):
    p, (a, b, _) = coco_file
    seq = read_coco_results(p)
    assert seq.convention == "coco17"
    np.testing.assert_array_equal(seq.frame_ids, [7, 42])
    assert [len(f) for f in seq.detections] == [1, 2]
    d_b = seq.detections[0][0]
    d_a, d_c = seq.detections[1]
    np.testing.assert_array_equal(d_a.keypoints_px, a)
    np.testing.assert_array_equal(d_b.keypoints_px, b)
    assert (d_a.score, d_a.track_id) == (0.8, 2)
    assert (d_b.score, d_b.track_id) == (0.5, -1)
    np.testing.assert_array_equal(d_c.bbox_xyxy, [10, 20, 40, 60])  # xywh -> xyxy
    np.testing.assert_allclose(d_b.bbox_xyxy, [b[:, 0].min(), b[:, 1].min(),
                                               b[:, 0].max(), b[:, 1].max()])


def _coco_bad(tmp_path, mutate) -> str:
    doc = [_result(1, _kp(17, 0)), _result(2, _kp(17, 1))]
    mutate(doc)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    return p


@pytest.mark.parametrize("mutate, field, reason", [
    (lambda d: d[1].pop("score"), "[1].score", "missing"),
    (lambda d: d[0].pop("image_id"), "[0].image_id", "missing"),
    (lambda d: d[1].__setitem__("keypoints", d[1]["keypoints"][:50]), "[1].keypoints",
     "expected 51 (COCO-17) values, got 50"),
    (lambda d: d[0].__setitem__("category_id", 2), "[0].category_id",
     "expected 1 (person), got 2"),
    (lambda d: d[1].__setitem__("score", float("nan")), "[1].score",
     "expected a finite number, got nan"),
    (lambda d: d[0]["keypoints"].__setitem__(7, float("inf")), "[0].keypoints[7]",
     "NaN/inf not allowed"),
    (lambda d: d[0].__setitem__("image_id", "0001.jpg"), "[0].image_id",
     "expected an integer, got '0001.jpg'"),
    (lambda d: d[0].__setitem__("image_id", True), "[0].image_id",
     "expected an integer, got True"),
    (lambda d: d[1].__setitem__("track_id", 1.5), "[1].track_id",
     "expected an integer, got 1.5"),
    (lambda d: d[1].__setitem__("bbox", [1, 2, 3]), "[1].bbox", "expected [x, y, w, h]"),
    (lambda d: d.append(3), "[2]", "expected an object, got int"),
])
def test_coco_bad_fields(tmp_path, mutate, field, reason):
    p = _coco_bad(tmp_path, mutate)
    _expect(lambda: read_coco_results(p), "bad.json", field, reason)


def test_coco_truncated(coco_file):
    p, _ = coco_file
    p.write_text(p.read_text()[:-100])
    _expect(lambda: read_coco_results(p), "results.json", "json", "truncated JSON")


def test_coco_not_a_list_and_missing(tmp_path):
    p = tmp_path / "r.json"
    _write(p, {"annotations": []})
    _expect(lambda: read_coco_results(p), "r.json", "top level", "expected a list of results")
    _expect(lambda: read_coco_results(tmp_path / "none.json"), "none.json", "path",
            "file not found")


def test_coco_binary_garbage(tmp_path):
    p = tmp_path / "r.json"
    p.write_bytes(b"\xff\xfe\x00garbage")
    _expect(lambda: read_coco_results(p), "r.json", "json", "not UTF-8")
