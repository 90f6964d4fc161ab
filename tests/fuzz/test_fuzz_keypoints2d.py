"""Fuzzing the 2D keypoint readers (OpenPose per-frame JSON folders, COCO results): any
mutated JSON value, byte or file name gives a ``Keypoints2DSequence`` or one
``InputError``, never another exception.

The ``@example`` rows are the crashes this fuzzer found before the readers were fixed.
"""

from __future__ import annotations

import json

from hypothesis import example, given
from hypothesis import strategies as st

from freecap_graph.io.keypoints2d import (
    Keypoints2DSequence,
    read_coco_results,
    read_openpose_folder,
)
from tests.fuzz.helpers import (
    DELETE,
    SPECIAL_NUMBERS,
    YAML_VALUES,
    edited,
    fuzz_settings,
    leaf_paths,
    mutate_bytes,
    result_or_input_error,
    scratch_dir,
)

OPENPOSE_DOC = {"version": 1.3, "people": [
    {"person_id": [-1], "pose_keypoints_2d": [float(i % 7) + 0.5 for i in range(75)]},
    {"person_id": 3, "pose_keypoints_2d": [0.0] * 75}]}
COCO_DOC = [
    {"image_id": 1, "category_id": 1, "keypoints": [float(i % 5) for i in range(51)],
     "score": 0.9, "bbox": [1.0, 2.0, 30.0, 40.0], "track_id": 4},
    {"image_id": 0, "category_id": 1, "keypoints": [1.0] * 51, "score": 0.5},
]
JSON_VALUES = st.one_of(st.just(DELETE), YAML_VALUES, SPECIAL_NUMBERS)


def _check(fn, path):
    out = result_or_input_error(fn, path)
    assert out is None or isinstance(out, Keypoints2DSequence)


@fuzz_settings(150)
@given(edits=st.lists(st.tuples(st.sampled_from(leaf_paths(COCO_DOC)), JSON_VALUES),
                      min_size=1, max_size=3))
@example(edits=[((0, "image_id"), 2**63 - 1), ((1, "image_id"), -(2**63))])  # np.diff wraps
@example(edits=[((0, "keypoints", 0), 10**400)])  # OverflowError in math.isfinite
@example(edits=[((0, "score"), 10**400)])
@example(edits=[((0, "bbox", 0), -(10**400))])
def test_coco_values(edits):
    with scratch_dir() as d:
        (d / "r.json").write_text(json.dumps(edited(COCO_DOC, edits)))
        _check(read_coco_results, d / "r.json")


@fuzz_settings(150)
@given(edits=st.lists(st.tuples(st.sampled_from(leaf_paths(OPENPOSE_DOC)), JSON_VALUES),
                      min_size=1, max_size=3),
       names=st.lists(st.from_regex(r"[a-z_]{0,3}[0-9]{0,25}", fullmatch=True), min_size=1,
                      max_size=3))
@example(edits=[], names=["99999999999999999999"])  # OverflowError: int64 frame number
@example(edits=[], names=["1", "0001"])
def test_openpose_values_and_names(edits, names):
    with scratch_dir() as d:
        for n in names:
            p = d / f"{n}_keypoints.json"
            p.write_text(json.dumps(edited(OPENPOSE_DOC, edits)))
        _check(read_openpose_folder, d)


@fuzz_settings(80)
@given(coco=st.booleans(), data=st.data())
def test_bytes(coco, data):
    with scratch_dir() as d:
        raw = json.dumps(COCO_DOC if coco else OPENPOSE_DOC).encode()
        p = d / ("r.json" if coco else "f_000001_keypoints.json")
        p.write_bytes(mutate_bytes(raw, data))
        _check(read_coco_results if coco else read_openpose_folder, p if coco else d)


@fuzz_settings(40)
@given(doc=YAML_VALUES)
def test_any_json_document(doc):
    with scratch_dir() as d:
        (d / "r.json").write_text(json.dumps(doc))
        (d / "x_1_keypoints.json").write_text(json.dumps(doc))
        _check(read_coco_results, d / "r.json")
        _check(read_openpose_folder, d)
