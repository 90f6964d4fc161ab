"""A session is confined to its folder, and physically impossible content is refused
(or, for a contradicting rate, replaced with a warning) when it is read."""

from __future__ import annotations

import logging
import os
import shutil

import numpy as np
import pytest
import yaml

from freecap_graph.cli.main import main
from freecap_graph.core.types import CameraIntrinsics, ShapeError
from freecap_graph.io.errors import InputError
from freecap_graph.io.session import MAX_COORD_M, check_camera_id, read_session, write_session
from freecap_graph.pipeline.outputs import camera_file
from tests.conftest import make_random_session


@pytest.fixture
def session_dir(tmp_path):
    d = tmp_path / "s"
    write_session(make_random_session(), d)
    return d


def _edit_manifest(d, fn):
    m = yaml.safe_load((d / "session.yaml").read_text())
    fn(m)
    (d / "session.yaml").write_text(yaml.safe_dump(m))


def _rewrite_npz(path, **changes):
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data.update(changes)
    np.savez(path, **data)


def _expect(d, field, reason, **kw):
    with pytest.raises(InputError) as e:
        read_session(d, **kw)
    assert e.value.field == field, e.value
    assert reason in e.value.reason, e.value
    return e.value


# --- ids and paths ----------------------------------------------------------------------

@pytest.mark.parametrize("cid", ["../../x/cam0", "a/b", "..", ".", "", "a\\b", "cam 0",
                                 "/abs"])
def test_unsafe_camera_ids_are_refused(session_dir, cid):
    _edit_manifest(session_dir, lambda m: m["cameras"][1].update(id=cid))
    _expect(session_dir, "cameras[1].id", "no path separators")


def test_safe_camera_ids_pass():
    for cid in ("cam0", "phone-1.left_A", "..a", "a.."):
        assert check_camera_id(cid, "p", "id") == cid


def test_write_session_refuses_an_unsafe_id(tmp_path):
    import dataclasses
    s = make_random_session()
    bad = dataclasses.replace(s.cameras[0], camera_id="../../escape")
    with pytest.raises(InputError, match="no path separators"):
        write_session(dataclasses.replace(s, cameras=(bad,)), tmp_path / "s")
    assert not (tmp_path / "escape.npz").exists()


def test_result_camera_files_stay_in_the_folder():
    assert camera_file("cam0", ".tum") == "cameras/cam0.tum"
    with pytest.raises(InputError):
        camera_file("../../x/cam0", "_all.npz")


def test_observation_path_outside_is_refused_unless_allowed(session_dir):
    other = session_dir.parent / "other"
    other.mkdir()
    shutil.copy(session_dir / "cameras/cam1.npz", other / "cam1.npz")
    _edit_manifest(session_dir,
                   lambda m: m["cameras"][1].update(observations="../other/cam1.npz"))
    e = _expect(session_dir, "cameras[1].observations", "outside the session folder")
    assert "it resolves" in e.reason and "--allow-outside-paths" in e.reason
    r = read_session(session_dir, allow_outside=True)
    assert r.cameras[1].people.keypoints_px.shape[0] == 2


def test_absolute_paths_are_refused(session_dir):
    path = str((session_dir / "lidar/people.npz").resolve())
    shutil.copy(path, session_dir.parent / "people.npz")
    _edit_manifest(session_dir, lambda m: m["lidar"].update(
        people=str(session_dir.parent / "people.npz")))
    _expect(session_dir, "lidar.people", "outside the session folder")
    _edit_manifest(session_dir, lambda m: m["lidar"].update(people="lidar/people.npz",
                                                            scans="../s/../scans.npz"))
    _expect(session_dir, "lidar.scans", "outside the session folder")


def test_ground_truth_path_is_confined(session_dir):
    shutil.move(session_dir / "ground_truth.npz", session_dir.parent / "gt.npz")
    _edit_manifest(session_dir, lambda m: m.update(ground_truth="../gt.npz"))
    _expect(session_dir, "ground_truth", "outside the session folder")
    assert read_session(session_dir, allow_outside=True).ground_truth is not None


def test_symlinked_folder_leaving_the_session_is_refused(session_dir):
    outside = session_dir.parent / "elsewhere"
    shutil.move(session_dir / "cameras", outside)
    os.symlink(outside, session_dir / "cameras")
    e = _expect(session_dir, "cameras[0].observations", "outside the session folder")
    assert "symlink" in e.reason
    assert len(read_session(session_dir, allow_outside=True).cameras) == 2


def test_symlink_inside_the_session_is_fine(session_dir):
    shutil.move(session_dir / "cameras", session_dir / "real_cameras")
    os.symlink("real_cameras", session_dir / "cameras")
    assert len(read_session(session_dir).cameras) == 2


def test_cli_validate_refuses_outside_paths_in_one_line(session_dir, capsys):
    (session_dir.parent / "o").mkdir()
    shutil.move(session_dir / "cameras/cam0.npz", session_dir.parent / "o/cam0.npz")
    _edit_manifest(session_dir, lambda m: m["cameras"][0].update(observations="../o/cam0.npz"))
    assert main(["validate", str(session_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "outside the session folder" in err
    assert main(["validate", str(session_dir), "--allow-outside-paths"]) == 0
    assert "OK" in capsys.readouterr().out


# --- impossible content ------------------------------------------------------------------

def _K(f=500.0, w=640):
    return np.array([[f, 0, w / 2], [0, f, 240.0], [0, 0, 1]])


@pytest.mark.parametrize("K, dist, reason", [
    (_K(1e-9), np.zeros(5), "outside 0.1-10 x the image width"),
    (_K(1e5), np.zeros(5), "outside 0.1-10 x the image width"),
    (np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 0]]), np.zeros(5), "not invertible"),
    (_K(), np.array([np.nan, 0, 0, 0, 0]), "NaN or inf"),
])
def test_impossible_intrinsics(K, dist, reason):
    with pytest.raises(ShapeError, match=reason):
        CameraIntrinsics(K, dist, 640, 480)


def test_focal_bounds_are_inclusive_of_real_cameras():
    for hfov in (10.0, 60.0, 120.0, 150.0):
        CameraIntrinsics.from_fov(1920, 1080, hfov)


@pytest.mark.parametrize("edit, field, reason", [
    (lambda k: k.__setitem__(2, [0.0, 0.0, 0.0]), "cameras[0].intrinsics.K", "not invertible"),
    (lambda k: k[0].__setitem__(0, 1e-9), "cameras[0].intrinsics.K", "focal length fx"),
])
def test_impossible_intrinsics_in_a_session(session_dir, edit, field, reason):
    _edit_manifest(session_dir, lambda m: edit(m["cameras"][0]["intrinsics"]["K"]))
    _expect(session_dir, field, reason)


def test_nan_distortion_in_a_session(session_dir):
    _edit_manifest(session_dir, lambda m: m["cameras"][0]["intrinsics"].update(
        dist=[float("nan"), 0, 0, 0, 0]))
    _expect(session_dir, "cameras[0].intrinsics.dist", "NaN")


def test_lidar_confidence_above_one(session_dir):
    p = session_dir / "lidar/people.npz"
    with np.load(p) as z:
        conf = z["keypoint_conf"].copy()
    conf[0, 0, 0] = 5.0
    _rewrite_npz(p, keypoint_conf=conf)
    _expect(session_dir, "keypoint_conf", "must be in [0, 1]")


def test_negative_point_count(session_dir):
    p = session_dir / "lidar/people.npz"
    with np.load(p) as z:
        n = z["num_points"].copy()
    n[1, 2] = -10
    _rewrite_npz(p, num_points=n)
    _expect(session_dir, "num_points", ">= 0, got -10")


def test_camera_confidence_outside_unit_interval(session_dir):
    p = session_dir / "cameras/cam1.npz"
    with np.load(p) as z:
        kp = z["keypoints_px"].copy()
    kp[0, 3, 5, 2] = -0.5
    _rewrite_npz(p, keypoints_px=kp)
    _expect(session_dir, "keypoints_px", "must be in [0, 1]")


def test_missing_confidence_as_nan_is_accepted(session_dir):
    p = session_dir / "cameras/cam1.npz"
    with np.load(p) as z:
        kp = z["keypoints_px"].copy()
    kp[0, 3, :, :] = np.nan
    _rewrite_npz(p, keypoints_px=kp)
    read_session(session_dir)


@pytest.mark.parametrize("offset_m, ok", [(0.9 * MAX_COORD_M, True), (1e9, False)])
def test_far_coordinates_are_refused(session_dir, offset_m, ok):
    p = session_dir / "lidar/people.npz"
    with np.load(p) as z:
        kp = z["keypoints_w"] + offset_m
    _rewrite_npz(p, keypoints_w=kp)
    if ok:
        read_session(session_dir)
    else:
        _expect(session_dir, "keypoints_w", "recentre the world frame")


def test_far_scan_points_are_refused(session_dir):
    p = session_dir / "lidar/scans.npz"
    with np.load(p) as z:
        pts = z["points_w"].copy()
    pts[3, 0] = 2e5
    _rewrite_npz(p, points_w=pts)
    _expect(session_dir, "points_w", "from the origin")


def test_rate_that_contradicts_the_timestamps_is_replaced(session_dir, caplog):
    def edit(m):
        m["lidar"]["rate_hz"] = 20.0   # timestamps step 0.1 s
        m["cameras"][1]["rate_hz"] = 31.0  # 1/30 s steps: within 10 %, kept
    _edit_manifest(session_dir, edit)
    with caplog.at_level(logging.WARNING, logger="freecap_graph.io.session"):
        r = read_session(session_dir)
    assert r.lidar_rate_hz == pytest.approx(10.0)
    assert r.cameras[1].rate_hz == 31.0 and r.cameras[0].rate_hz == 30.0
    msgs = [rec.getMessage() for rec in caplog.records]
    assert len(msgs) == 1 and "lidar.rate_hz is 20 Hz" in msgs[0]


def test_consistent_rates_are_kept_exactly(session_dir):
    r = read_session(session_dir)
    assert r.lidar_rate_hz == 10.0 and [c.rate_hz for c in r.cameras] == [30.0, 30.0]


def test_unknown_manifest_keys_are_said_and_a_camera_world_frame_refused(tmp_path, caplog):
    import yaml

    from freecap_graph.io.session import read_session, write_session
    from tests.conftest import make_random_session

    s = write_session(make_random_session(cams=1), tmp_path / "s")
    m = yaml.safe_load((s / "session.yaml").read_text())
    m["extra_key"] = 1
    m["cameras"][0]["fps"] = 30
    (s / "session.yaml").write_text(yaml.safe_dump(m))
    with caplog.at_level("WARNING", logger="freecap_graph.io.session"):
        read_session(s)
    assert "extra_key" in caplog.text and "cameras[0]" in caplog.text and "fps" in caplog.text
    m["world_frame"] = "camera"
    (s / "session.yaml").write_text(yaml.safe_dump(m))
    with pytest.raises(InputError, match="world_frame"):
        read_session(s)


def test_a_closed_pipe_ends_validate_quietly(tmp_path):
    import subprocess
    import sys

    from freecap_graph.io.session import write_session
    from tests.conftest import make_random_session

    s = write_session(make_random_session(cams=2), tmp_path / "s")
    r = subprocess.run(f"{sys.executable} -m freecap_graph.cli.main validate {s} | true",
                       shell=True, capture_output=True, text=True, executable="/bin/bash")
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr
