"""``freecap import``: a hand-made recording of a simulated session (tilted LiDAR PCD
folder named by nanosecond stamps, one video per camera, detections files, intrinsics as
a mapping and as a field of view) becomes that session again: levelled sweeps, the same
frame times and 2D tracks, the recording's provenance kept; then ``freecap run`` takes it
through the learned front-end."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from freecap_graph.cli.main import main
from freecap_graph.io.atomic import atomic_savez
from freecap_graph.io.pointcloud import write_point_cloud
from freecap_graph.io.recording_manifest import read_recording_manifest
from freecap_graph.io.session import read_session, write_session
from freecap_graph.io.video import write_video
from freecap_graph.pipeline.recording import import_recording

SHIFT_S = 100.0            # stamps in the files start here (video PTS must not be negative)
TILT = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(0.2), -np.sin(0.2)],
                 [0.0, np.sin(0.2), np.cos(0.2)]])       # the sensor leans 11.5 deg
MOUNT_M = 1.6


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    root = tmp_path_factory.mktemp("rec")
    s = simulate(load_scene_params("tiny"), 0)
    write_session(s, root / "truth")
    sc = s.scans
    (root / "lidar").mkdir()
    for f in range(sc.num_frames):
        w = sc.frame(f).points_w.astype(np.float64)
        sensor = (w - [0.0, 0.0, MOUNT_M]) @ TILT          # world = TILT @ sensor + mount
        ns = int(round((sc.timestamps_s[f] + SHIFT_S) * 1e9))
        write_point_cloud(root / "lidar" / f"{ns}.pcd", sensor)
    cams = []
    for i, c in enumerate(s.cameras):
        t = c.people.timestamps_s + SHIFT_S
        k = c.intrinsics
        frame = np.full((k.height_px, k.width_px, 3), 90, np.uint8)
        write_video(root / f"{c.camera_id}.mp4", (frame for _ in t), t)
        p = c.people
        atomic_savez(root / f"{c.camera_id}_det.npz", timestamps_s=np.arange(len(t)) / 30.0,
                     track_ids=p.track_ids, keypoints_px=p.keypoints_px, body_pose=p.body_pose,
                     keypoint_convention=np.str_(p.convention))
        intr = ({"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy} if i == 0 else
                {"hfov_deg": 65.0})
        cams.append({"id": c.camera_id, "source": f"{c.camera_id}.mp4", "intrinsics": intr,
                     "keypoints": f"{c.camera_id}_det.npz"})
    manifest = {"format": "freecap-recording", "version": 1, "name": "hand-made",
                "lidar": {"source": "lidar"}, "cameras": cams, "ground_truth": "truth"}
    (root / "recording.yaml").write_text(yaml.safe_dump(manifest, sort_keys=False))
    return root, s


def test_import_gives_back_the_session(recording):
    root, truth = recording
    session, rep = import_recording(read_recording_manifest(root))
    assert session.lidar_people_pending and rep.lidar_time_source == "filename (ns)"
    np.testing.assert_allclose(session.scans.timestamps_s, truth.scans.timestamps_s + SHIFT_S,
                               atol=1e-6)
    # levelled: the sweeps are the true world points again, to the plane fit's accuracy
    assert abs(rep.level_tilt_deg - np.degrees(0.2)) < 0.5
    assert abs(rep.level_height_m - MOUNT_M) < 0.05
    d = np.linalg.norm(session.scans.points_w - truth.scans.points_w, axis=-1)
    assert np.median(d) < 0.05, np.median(d)
    for c, tc in zip(session.cameras, truth.cameras):
        np.testing.assert_allclose(c.people.timestamps_s, tc.people.timestamps_s + SHIFT_S,
                                   atol=1e-4)     # the video's PTS, not the file's own times
        np.testing.assert_array_equal(c.people.keypoints_px, tc.people.keypoints_px)
    np.testing.assert_allclose(session.cameras[0].intrinsics.K, truth.cameras[0].intrinsics.K)
    src = session.recording.cameras
    assert [x.intrinsics_approximate for x in src] == [False, True]
    assert session.ground_truth is not None and session.ground_truth.point_person_ids is not None
    # the video stays reachable from the session: `freecap view` draws on its frames
    from freecap_graph.viz.view import video_frame

    img = video_frame(session, session.cameras[0].camera_id, 3)
    k = session.cameras[0].intrinsics
    assert img.shape == (k.height_px, k.width_px, 3) and abs(float(img.mean()) - 90) < 3
    assert video_frame(truth, truth.cameras[0].camera_id, 3) is None   # no recording


def test_the_imported_session_round_trips_and_runs(recording, tmp_path):
    root, _ = recording
    assert main(["-q", "import", str(root), "--out", str(tmp_path / "s")]) == 0
    s = read_session(tmp_path / "s", load_scans=False)
    assert s.lidar_people_pending and s.scans is not None
    assert s.recording.lidar_time_source == "filename (ns)"
    assert s.recording.level_T.shape == (4, 4) and s.recording.cameras[1].intrinsics_approximate
    r = subprocess.run([sys.executable, "-m", "freecap_graph.cli.main", "-q", "run",
                        str(tmp_path / "s"), "--out", str(tmp_path / "r")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "r" / "report.json").read_text())
    assert np.isfinite(rep["metrics"]["joints"]["mpjpe_ps_mm"])


def _bad(root: Path, tmp_path: Path, edit) -> str:
    m = yaml.safe_load((root / "recording.yaml").read_text())
    edit(m)
    bad = tmp_path / "bad"
    bad.mkdir(exist_ok=True)
    for p in root.iterdir():
        if not (bad / p.name).exists():
            (bad / p.name).symlink_to(p)
    (bad / "recording.yaml").unlink(missing_ok=True)
    (bad / "recording.yaml").write_text(yaml.safe_dump(m))
    r = subprocess.run([sys.executable, "-m", "freecap_graph.cli.main", "-q", "import",
                        str(bad), "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    return r.stderr


@pytest.mark.parametrize("edit,expect", [
    (lambda m: m.update(version=9), "version"),
    (lambda m: m["lidar"].update(sauce="x"), "lidar.sauce: unknown key"),
    pytest.param(lambda m: m["cameras"][0].pop("keypoints"), "make detect-setup",
                 marks=pytest.mark.skipif(importlib.util.find_spec("mediapipe") is not None,
                                          reason="with the detector installed it detects")),
    (lambda m: m["cameras"][1].update(id=m["cameras"][0]["id"]), "duplicate camera id"),
    (lambda m: m["lidar"].update(source="nowhere"), "nowhere: source: not found"),
])
def test_bad_manifests_get_one_line(recording, tmp_path, edit, expect):
    root, _ = recording
    assert expect in _bad(root, tmp_path, edit)
