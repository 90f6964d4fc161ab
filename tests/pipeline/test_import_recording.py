"""A recording the simulator writes (``simulate --recording``) imports back to its ground
truth session: the same sweeps and stamps (folder and bag), the videos' PTS as camera
stamps, the calibration at the video's size, the ground truth attached. The 2D keypoints
are the simulator's stand-in tracks at the video's resolution (no detector needed)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from freecap_graph.io.atomic import atomic_savez
from freecap_graph.io.recording_manifest import read_recording_manifest
from freecap_graph.io.session import read_session
from freecap_graph.pipeline.recording import import_recording
from freecap_graph.sim.params import RecordingParams, load_scene_params
from freecap_graph.sim.recording import write_recording
from freecap_graph.sim.simulate import run_simulation

WIDTH_PX = 320


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    params = dataclasses.replace(load_scene_params("tiny"),
                                 recording=RecordingParams(width_px=WIDTH_PX))
    result = run_simulation(params, 0)
    out = tmp_path_factory.mktemp("rec") / "r"
    rep = write_recording(result, params, 0, out, workers=1)
    truth = read_session(out / "ground_truth")
    m = yaml.safe_load((out / "recording.yaml").read_text())
    for cam, tc in zip(m["cameras"], truth.cameras):
        s = WIDTH_PX / tc.intrinsics.width_px            # the videos are smaller
        kp = tc.people.keypoints_px.copy()
        kp[..., :2] *= s
        atomic_savez(out / f"{cam['id']}_2d.npz", timestamps_s=tc.people.timestamps_s,
                     track_ids=tc.people.track_ids, keypoints_px=kp,
                     body_pose=tc.people.body_pose,
                     keypoint_convention=np.str_(tc.people.convention))
        cam["keypoints"] = f"{cam['id']}_2d.npz"
    (out / "recording.yaml").write_text(yaml.safe_dump(m, sort_keys=False))
    return out, rep, truth


@pytest.mark.parametrize("lidar", ["lidar", "lidar_bag"])
def test_a_simulator_recording_imports_to_its_ground_truth(recording, lidar):
    out, rep, truth = recording
    m = read_recording_manifest(out)
    m = dataclasses.replace(m, lidar=dataclasses.replace(m.lidar, source=lidar,
                                                         timestamps="auto"))
    session, irep = import_recording(m)
    assert irep.lidar_sweeps == rep.lidar_sweeps
    np.testing.assert_allclose(session.scans.timestamps_s, truth.scans.timestamps_s,
                               atol=1e-9, rtol=0)
    np.testing.assert_array_equal(session.scans.points_w, truth.scans.points_w)
    np.testing.assert_array_equal(session.scans.offsets, truth.scans.offsets)
    assert session.lidar_rate_hz == pytest.approx(truth.lidar_rate_hz, rel=1e-6)
    for c, tc in zip(session.cameras, truth.cameras):
        assert c.camera_id == tc.camera_id
        np.testing.assert_allclose(c.people.timestamps_s, tc.people.timestamps_s, atol=1e-4)
        s = WIDTH_PX / tc.intrinsics.width_px
        np.testing.assert_allclose(c.intrinsics.K[:2, :2], tc.intrinsics.K[:2, :2] * s,
                                   rtol=1e-9)
        assert c.intrinsics.width_px == WIDTH_PX
        assert c.rate_hz == pytest.approx(tc.rate_hz, rel=1e-3)
    assert session.ground_truth is not None
    np.testing.assert_array_equal(session.ground_truth.point_person_ids,
                                  truth.ground_truth.point_person_ids)
    assert session.recording.lidar_time_source.startswith(("filename", "bag"))
