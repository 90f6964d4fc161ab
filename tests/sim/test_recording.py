"""``simulate --recording``: the files read back, through the recording readers, as the
simulator's sweeps, camera stamps, intrinsics and ground truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from freecap_graph.cli.main import main
from freecap_graph.io.errors import InputError
from freecap_graph.io.intrinsics import load_intrinsics
from freecap_graph.io.lidar_sweeps import open_lidar_sweeps
from freecap_graph.io.session import read_session
from freecap_graph.io.video import open_camera_frames
from freecap_graph.sim import raster
from freecap_graph.sim.params import PRESET_DIR, RecordingParams, load_scene_params
from freecap_graph.sim.recording import (
    check_recording_target,
    make_look,
    render_frames,
    video_intrinsics,
    write_recording,
)

_WIDTH = 320


@pytest.fixture(scope="module")
def params():
    p = load_scene_params("tiny")
    return dataclasses.replace(p, recording=RecordingParams(width_px=_WIDTH))


@pytest.fixture(scope="module")
def recording(tiny_result, params, body_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "r"
    rep = write_recording(tiny_result, params, 0, out, model=body_model)
    return out, rep


def test_sweeps_in_the_folder_and_the_bag_are_the_scans(tiny_result, recording):
    out, rep = recording
    scans = tiny_result.session.scans
    folder = open_lidar_sweeps(out / "lidar")
    with open_lidar_sweeps(out / "lidar_bag", topic="/lidar/points") as bag:
        assert folder.time_source == "filename (ns)"
        for sweeps in (folder, bag):
            assert len(sweeps) == scans.num_frames == rep.lidar_sweeps
            np.testing.assert_allclose(sweeps.timestamps_s, scans.timestamps_s
                                       + rep.time_origin_s, atol=1e-9, rtol=0)
            for f in range(scans.num_frames):
                np.testing.assert_array_equal(sweeps.read(f), scans.frame(f).points_w)


def test_videos_carry_each_camera_s_own_stamps(tiny_result, recording):
    out, rep = recording
    assert rep.time_origin_s >= 1.0 and rep.time_origin_s == int(rep.time_origin_s)
    for cam in tiny_result.cameras:
        frames = open_camera_frames(out / "videos" / f"{cam.camera_id}.mp4")
        assert (frames.width_px, frames.height_px) == (_WIDTH, 180) == rep.video_size_px
        assert frames.num_frames == len(cam.timestamps_s) == rep.camera_frames[cam.camera_id]
        np.testing.assert_allclose(frames.timestamps_s, cam.timestamps_s + rep.time_origin_s,
                                   atol=1e-4, rtol=0)
        assert np.all(frames.timestamps_s > 0)
        # the clock offset is in the stamps: file LiDAR time - file camera time = the truth
        lidar_t = cam.times_s + rep.time_origin_s
        np.testing.assert_allclose(lidar_t - frames.timestamps_s,
                                   cam.times_s - cam.timestamps_s, atol=1e-4, rtol=0)
        decoded = [img for _, img in frames.frames()]
        assert len(decoded) == frames.num_frames


def test_frames_are_the_rendered_scene_with_people(tiny_result, params, body_model, recording):
    out, _ = recording
    cam = tiny_result.cameras[0]                   # follows its target person
    intr = video_intrinsics(cam.intrinsics, _WIDTH)
    look = make_look(params, tiny_result.scene, body_model, 0)
    k = len(cam.times_s) // 2
    want = next(render_frames(look, tiny_result.scene, cam, intr, range(k, k + 1)))
    got = dict(open_camera_frames(out / "videos" / "cam0.mp4").frames(k, k + 1))[k]
    assert np.abs(got.astype(float) - want).mean() < 6.0     # the encoder's loss only
    empty = raster.render_view(cam.wTc[k], intr.K, intr.width_px, intr.height_px,
                               look.backdrop, [])
    people = np.abs(want.astype(int) - empty).sum(-1) > 30
    assert 0.005 < people.mean() < 0.6               # people drawn, not the whole frame
    # the target's pelvis projects onto a drawn person
    p = tiny_result.scene.people[cam.target_person].pelvis_at(cam.times_s[k:k + 1])[0]
    pc = np.linalg.inv(cam.wTc[k]) @ np.append(p, 1.0)
    u, v = (intr.K @ (pc[:3] / pc[2]))[:2].round().astype(int)
    assert people[v - 2:v + 3, u - 2:u + 3].any()


def test_intrinsics_read_back(tiny_result, recording):
    out, _ = recording
    for cam in tiny_result.cameras:
        path = out / "calib" / f"{cam.camera_id}.yaml"
        small = load_intrinsics(path, _WIDTH, 180)
        assert not small.approximate
        np.testing.assert_allclose(small.intrinsics.K,
                                   video_intrinsics(cam.intrinsics, _WIDTH).K, atol=1e-9)
        np.testing.assert_array_equal(small.intrinsics.dist, cam.intrinsics.dist)
        # scaled back to the simulated camera's size: the simulator's own K
        full = load_intrinsics(path, cam.intrinsics.width_px, cam.intrinsics.height_px)
        np.testing.assert_allclose(full.intrinsics.K, cam.intrinsics.K, atol=1e-9)


def test_manifest_names_the_files(tiny_result, recording):
    out, _ = recording
    m = yaml.safe_load((out / "recording.yaml").read_text())
    assert m["format"] == "freecap-recording" and m["version"] == 1
    assert set(m) <= {"format", "version", "name", "lidar", "cameras", "ground_truth"}
    assert m["lidar"]["timestamps"] == "filename" and m["lidar"]["level_ground"] is False
    assert (out / m["lidar"]["source"]).is_dir()
    assert [c["id"] for c in m["cameras"]] == [c.camera_id for c in tiny_result.cameras]
    for c in m["cameras"]:
        assert set(c) <= {"id", "source", "topic", "timestamps", "intrinsics", "keypoints"}
        assert (out / c["source"]).is_file() and (out / c["intrinsics"]).is_file()
    assert "offset" not in (out / "recording.yaml").read_text().split("format:")[1]


def test_ground_truth_is_the_session_on_the_files_clocks(tiny_result, recording):
    out, rep = recording
    gt_dir = out / "ground_truth"
    s, ref = read_session(gt_dir), tiny_result.session
    dt = rep.time_origin_s
    np.testing.assert_allclose(s.lidar_people.timestamps_s, ref.lidar_people.timestamps_s + dt)
    np.testing.assert_allclose(s.scans.timestamps_s, ref.scans.timestamps_s + dt)
    np.testing.assert_array_equal(s.scans.points_w, ref.scans.points_w)
    np.testing.assert_array_equal(s.ground_truth.joints_w, ref.ground_truth.joints_w)
    for cam in tiny_result.cameras:
        np.testing.assert_allclose(s.camera(cam.camera_id).people.timestamps_s,
                                   cam.timestamps_s + dt)
        np.testing.assert_allclose(s.ground_truth.camera_times_s[cam.camera_id],
                                   cam.times_s + dt)
    clocks = yaml.safe_load((gt_dir / "clocks.yaml").read_text())
    assert clocks["time_origin_s"] == dt
    for cam in tiny_result.cameras:
        c = clocks["cameras"][cam.camera_id]
        assert c["offset_s"] == cam.time_offset_s and c["drift_ppm"] == cam.clock_drift_ppm


def test_refusals(params, recording, tiny_result):
    out, _ = recording
    with pytest.raises(InputError, match="not an empty folder"):
        write_recording(tiny_result, params, 0, out)
    none = dataclasses.replace(params, lidar=dataclasses.replace(params.lidar,
                                                                 save_points="none"))
    with pytest.raises(InputError, match="raw sweeps"):
        check_recording_target(none, out.parent / "new")


def test_cli_writes_a_recording_and_refuses_windows(tmp_path, capsys):
    text = (PRESET_DIR / "tiny.yaml").read_text().replace(
        "frontends: frontends.yaml", f"frontends: {PRESET_DIR / 'frontends.yaml'}")
    scene = tmp_path / "scene.yaml"
    scene.write_text(text + "recording:\n  width_px: 160\n")
    rec = tmp_path / "rec"
    rc = main(["-q", "simulate", "--scene", str(scene), "--seed", "1", "--frames", "5",
               "--cameras", "1", "--out", str(tmp_path / "s"), "--recording", str(rec)])
    assert rc == 0
    assert "recording: 5 sweeps" in capsys.readouterr().out
    frames = open_camera_frames(rec / "videos" / "cam0.mp4")
    assert frames.width_px == 160 and frames.num_frames > 1
    assert len(open_lidar_sweeps(rec / "lidar")) == 5
    rc = main(["-q", "simulate", "--scene", "tiny", "--seed", "1", "--window-s", "1",
               "--out", str(tmp_path / "w"), "--recording", str(tmp_path / "rec2")])
    assert rc == 2 and "--recording" in capsys.readouterr().err
