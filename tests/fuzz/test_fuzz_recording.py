"""Fuzzing the recording manifest (``recording.yaml``) and the intrinsics files: any
mutated YAML value, snippet or byte gives a result or one ``InputError``, never another
exception.

The ``@example`` rows are the crashes this fuzzer found before the readers were fixed.
"""

from __future__ import annotations

import json

import yaml
from hypothesis import example, given
from hypothesis import strategies as st

from freecap_graph.io.intrinsics import LoadedIntrinsics, load_intrinsics
from freecap_graph.io.recording_manifest import RecordingManifest, read_recording_manifest
from tests.fuzz.helpers import (
    DELETE,
    SPECIAL_NUMBERS,
    YAML_SNIPPETS,
    YAML_VALUES,
    edited,
    fuzz_settings,
    leaf_paths,
    mutate_bytes,
    result_or_input_error,
    scratch_dir,
)

MANIFEST = {
    "format": "freecap-recording", "version": 1, "name": "court",
    "lidar": {"source": "lidar/", "timestamps": "auto", "rate_hz": 10.0,
              "level_ground": True, "topic": "/points"},
    "cameras": [
        {"id": "phone1", "source": "v/phone1.mp4", "intrinsics": "calib/phone1.yaml",
         "timestamps": "csv:t.csv", "keypoints": "op/", "topic": "/img"},
        {"id": 2, "source": "v/phone2.mov", "intrinsics": {"hfov_deg": 69}}],
    "ground_truth": "gt_session",
}
VALUES = st.one_of(st.just(DELETE), YAML_VALUES, SPECIAL_NUMBERS)


def _manifest(text: str | bytes):
    with scratch_dir() as d:
        p = d / "recording.yaml"
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
        out = result_or_input_error(read_recording_manifest, d)
        assert out is None or isinstance(out, RecordingManifest)


@fuzz_settings(150)
@given(edits=st.lists(st.tuples(st.sampled_from(leaf_paths(MANIFEST)), VALUES), min_size=1,
                      max_size=3),
       extra=st.dictionaries(st.one_of(st.integers(), st.text(max_size=4)), YAML_VALUES,
                             max_size=1))
@example(edits=[(("lidar", "rate_hz"), 10**400)], extra={})  # OverflowError (float())
@example(edits=[(("format",), "freecap-recording")], extra={1: 2})  # sorted() int and str
def test_manifest_values(edits, extra):
    doc = edited(MANIFEST, edits)
    doc.update(extra)
    _manifest(yaml.safe_dump(doc, allow_unicode=True))


@fuzz_settings(60)
@given(line=st.integers(0, 100), snippet=YAML_SNIPPETS)
def test_manifest_snippets(line, snippet):
    lines = yaml.safe_dump(MANIFEST, sort_keys=False).splitlines()
    i = line % len(lines)
    key, sep, _ = lines[i].partition(": ")
    lines[i] = f"{key}: {snippet}" if sep else snippet
    _manifest("\n".join(lines))


@fuzz_settings(60)
@given(data=st.data())
def test_manifest_bytes(data):
    _manifest(mutate_bytes(yaml.safe_dump(MANIFEST).encode(), data))


# --- intrinsics -------------------------------------------------------------------------

OPENCV = ("%YAML:1.0\n---\nimage_width: 1280\nimage_height: 720\ncamera_matrix: "
          "!!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1000., 0., 639.5, 0., "
          "1002., 359.5, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n"
          "   cols: 5\n   dt: d\n   data: [ 0.1, -0.2, 0.001, 0.002, 0.05 ]\n")
ROS = {"image_width": 1280, "image_height": 720, "camera_name": "cam",
       "camera_matrix": {"rows": 3, "cols": 3,
                         "data": [1000.0, 0, 639.5, 0, 1002.0, 359.5, 0, 0, 1]},
       "distortion_model": "plumb_bob",
       "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.1, -0.2, 0, 0, 0.05]}}
PLAIN = {"K": [[1000.0, 0, 639.5], [0, 1002.0, 359.5], [0, 0, 1]], "dist": [0, 0, 0, 0],
         "resolution": [1280, 720]}
MAPPING = {"fx": 1000.0, "fy": 1002.0, "cx": 639.5, "cy": 359.5, "dist": [0.1, 0, 0, 0, 0],
           "width": 1280, "height": 720}
SIZES = st.sampled_from([(1280, 720), (1920, 1080), (640, 480), (1, 1), (720, 1280)])


def _intrinsics(spec, size, base=None):
    out = result_or_input_error(load_intrinsics, spec, size[0], size[1], base)
    assert out is None or isinstance(out, LoadedIntrinsics)


@fuzz_settings(150)
@given(which=st.sampled_from(["ros", "plain", "mapping", "hfov"]), data=st.data(),
       size=SIZES, as_json=st.booleans())
@example(which="mapping", data=None, size=(1280, 720), as_json=False)  # see _EXAMPLES
def test_intrinsics_values(which, data, size, as_json):
    doc = {"ros": ROS, "plain": PLAIN, "mapping": MAPPING, "hfov": {"hfov_deg": 60}}[which]
    if data is None:  # the explicit example: each edit that crashed, one at a time
        for edit in _EXAMPLES:
            _run_intrinsics(which, edited(MAPPING if edit[0][0] in MAPPING else ROS,
                                           [edit]), size, as_json)
        return
    edits = data.draw(st.lists(st.tuples(st.sampled_from(leaf_paths(doc)), VALUES),
                               min_size=1, max_size=3), label="edits")
    _run_intrinsics(which, edited(doc, edits), size, as_json)


#: edits that crashed load_intrinsics before its fix
_EXAMPLES = [
    (("fx",), 10**400),  # OverflowError in float()
    (("width",), 10**400),
    (("camera_matrix", "rows"), "three"),  # ValueError in int()
    (("camera_matrix", "rows"), [3]),  # TypeError in int()
    (("camera_matrix", "cols"), 1e300),
    (("camera_matrix", "cols"), 10**400),
    (("camera_matrix", "data", 0), 10**400),  # OverflowError in np.asarray
]


def _run_intrinsics(which, doc, size, as_json):
    if which in ("mapping", "hfov"):
        _intrinsics(doc, size)
        return
    with scratch_dir() as d:
        p = d / ("c.json" if as_json else "c.yaml")
        p.write_text(json.dumps(doc) if as_json else yaml.safe_dump(doc))
        _intrinsics(p.name, size, base=d)


@fuzz_settings(80)
@given(data=st.data(), size=SIZES, opencv=st.booleans())
def test_intrinsics_bytes(data, size, opencv):
    raw = OPENCV.encode() if opencv else yaml.safe_dump(ROS).encode()
    with scratch_dir() as d:
        (d / "c.yaml").write_bytes(mutate_bytes(raw, data))
        _intrinsics(d / "c.yaml", size)


@fuzz_settings(60)
@given(line=st.integers(0, 40), snippet=YAML_SNIPPETS, size=SIZES)
@example(line=1, snippet="2001-02-30", size=(1280, 720))  # ValueError from PyYAML
def test_intrinsics_snippets(line, snippet, size):
    lines = OPENCV.splitlines()
    i = line % len(lines)
    key, sep, _ = lines[i].partition(": ")
    lines[i] = f"{key}: {snippet}" if sep else snippet
    with scratch_dir() as d:
        (d / "c.yaml").write_text("\n".join(lines) + "\n")
        _intrinsics(d / "c.yaml", size)
