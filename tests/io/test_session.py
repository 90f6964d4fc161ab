"""Session format: write/read round trip and every malformed-input case."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml

from freecap_graph.io.errors import InputError
from freecap_graph.io.session import SCHEMA_VERSION, read_session, summarize, write_session
from tests.conftest import make_random_session


def _write(tmp_path, **kw):
    s = make_random_session(**kw)
    write_session(s, tmp_path / "s")
    return s, tmp_path / "s"


def test_round_trip_is_exact(tmp_path):
    s, d = _write(tmp_path)
    r = read_session(d)
    assert r.name == s.name and r.lidar_rate_hz == s.lidar_rate_hz
    for f in ("timestamps_s", "track_ids", "keypoints_w", "keypoint_conf", "body_pose",
              "num_points"):
        np.testing.assert_array_equal(getattr(r.lidar_people, f), getattr(s.lidar_people, f))
    np.testing.assert_array_equal(r.scans.points_w, s.scans.points_w)
    np.testing.assert_array_equal(r.scans.offsets, s.scans.offsets)
    assert [c.camera_id for c in r.cameras] == ["cam0", "cam1"]
    for a, b in zip(r.cameras, s.cameras):
        np.testing.assert_array_equal(a.intrinsics.K, b.intrinsics.K)
        np.testing.assert_array_equal(a.people.keypoints_px, b.people.keypoints_px)
        assert a.people.convention == "coco17"
    g, h = r.ground_truth, s.ground_truth
    np.testing.assert_array_equal(g.joints_w, h.joints_w)
    np.testing.assert_array_equal(g.smpl[1].theta, h.smpl[1].theta)
    np.testing.assert_array_equal(g.camera_wTc["cam1"], h.camera_wTc["cam1"])
    np.testing.assert_array_equal(g.point_person_ids, h.point_person_ids)


def test_session_without_gt_and_cameras(tmp_path):
    _, d = _write(tmp_path, cams=0, with_gt=False)
    r = read_session(d)
    assert r.cameras == () and r.ground_truth is None
    assert "ground truth: no" in summarize(r).format()


def _edit_manifest(d, fn):
    m = yaml.safe_load((d / "session.yaml").read_text())
    fn(m)
    (d / "session.yaml").write_text(yaml.safe_dump(m))


def _rewrite_npz(path, **changes):
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v
    np.savez(path, **data)


def _expect(d, field_substr, reason_substr):
    with pytest.raises(InputError) as ei:
        read_session(d)
    assert field_substr in ei.value.field, ei.value
    assert reason_substr in ei.value.reason, ei.value
    return ei.value


def test_missing_manifest(tmp_path):
    _, d = _write(tmp_path)
    (d / "session.yaml").unlink()
    e = _expect(d, "session.yaml", "not found")
    assert e.path.endswith("session.yaml")


def test_missing_npz_file(tmp_path):
    _, d = _write(tmp_path)
    (d / "cameras/cam1.npz").unlink()
    e = _expect(d, "cameras[1].observations", "not found")
    assert e.path.endswith("cam1.npz")


def test_missing_key(tmp_path):
    _, d = _write(tmp_path)
    _rewrite_npz(d / "lidar/people.npz", keypoint_conf=None)
    e = _expect(d, "keypoint_conf", "missing")
    assert e.path.endswith("people.npz")


def test_missing_manifest_field(tmp_path):
    _, d = _write(tmp_path)
    _edit_manifest(d, lambda m: m["cameras"][0].pop("intrinsics"))
    _expect(d, "cameras[0].intrinsics", "missing")


def test_wrong_shape(tmp_path):
    _, d = _write(tmp_path)
    _rewrite_npz(d / "lidar/people.npz", keypoints_w=np.zeros((2, 5, 17, 3)))
    _expect(d, "keypoints_w", "expected shape")


def test_wrong_dtype(tmp_path):
    _, d = _write(tmp_path)
    _rewrite_npz(d / "lidar/scans.npz", points_w=np.zeros((0, 3), np.float64),
                 labels=np.zeros(0, np.int32), offsets=np.zeros(6, np.int64))
    _expect(d, "points_w", "float32")


@pytest.mark.parametrize("bad", [float("nan"), 0.0, -5.0])
def test_bad_focal_length(tmp_path, bad):
    _, d = _write(tmp_path)

    def f(m):
        m["cameras"][0]["intrinsics"]["K"][0][0] = bad
    _edit_manifest(d, f)
    _expect(d, "cameras[0].intrinsics.K", "NaN" if bad != bad else "positive")


def test_non_monotonic_timestamps(tmp_path):
    _, d = _write(tmp_path)
    _rewrite_npz(d / "cameras/cam0.npz", timestamps_s=np.array(
        [0.0, 0.1, 0.05] + [0.2 + 0.03 * i for i in range(12)]))
    e = _expect(d, "timestamps_s", "strictly increasing")
    assert e.path.endswith("cam0.npz")


def test_unknown_convention(tmp_path):
    _, d = _write(tmp_path)
    _edit_manifest(d, lambda m: m["cameras"][1].__setitem__("keypoint_convention", "h36m"))
    _expect(d, "cameras[1].keypoint_convention", "unknown convention 'h36m'")


def test_future_schema_version(tmp_path):
    _, d = _write(tmp_path)
    _edit_manifest(d, lambda m: m.__setitem__("schema_version", SCHEMA_VERSION + 1))
    _expect(d, "schema_version", "newer than this freecap-graph supports")


def test_corrupt_npz(tmp_path):
    _, d = _write(tmp_path)
    (d / "lidar/people.npz").write_bytes(b"PK\x03\x04garbage")
    _expect(d, "lidar.people", "not a readable .npz")


def test_pickled_npz_is_refused(tmp_path):
    _, d = _write(tmp_path)
    _rewrite_npz(d / "lidar/people.npz", track_ids=np.array([{"a": 1}, 2], dtype=object))
    _expect(d, "lidar.people", "not a readable .npz")


def test_invalid_yaml(tmp_path):
    _, d = _write(tmp_path)
    (d / "session.yaml").write_text("format: [unclosed\n")
    _expect(d, "yaml", "not valid YAML")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "freecap_graph.cli.main", *args],
                          capture_output=True, text=True)


def test_cli_validate_ok(tmp_path):
    _, d = _write(tmp_path)
    r = _cli("validate", str(d))
    assert r.returncode == 0, r.stderr
    assert "lidar     5 frames @ 10 Hz, 2 person tracks" in r.stdout
    assert "camera    cam1: 15 frames @ 30 Hz, 2 person tracks" in r.stdout


def test_cli_validate_bad_input_exit_2_one_line(tmp_path):
    _, d = _write(tmp_path)
    _edit_manifest(d, lambda m: m.__setitem__("schema_version", 99))
    r = _cli("validate", str(d))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert "session.yaml: schema_version:" in r.stderr
