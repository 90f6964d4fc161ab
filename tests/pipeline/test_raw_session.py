"""A session with raw LiDAR scans and no LiDAR people (an imported recording) runs through
the learned front-end, and only through it; window sessions tracked each on its own get
their track ids linked across windows."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from freecap_graph.core.types import CameraTrajectory, JointEstimates, LidarPeople
from freecap_graph.io.errors import InputError
from freecap_graph.io.session import read_session, write_session
from freecap_graph.pipeline.frontends import apply_frontend
from freecap_graph.pipeline.stages import run_pipeline
from freecap_graph.pipeline.windows import WindowResult, link_window_tracks


@pytest.fixture(scope="module")
def raw_dir(tmp_path_factory):
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    s = simulate(load_scene_params("humanm3_like").with_overrides(persons=2, cameras=1,
                                                                  frames=20), 3)
    raw = dataclasses.replace(s, lidar_people=LidarPeople.empty(s.scans.timestamps_s),
                              lidar_people_pending=True)
    return write_session(raw, tmp_path_factory.mktemp("raw") / "s")


def test_a_raw_session_round_trips_without_people(raw_dir):
    assert not (raw_dir / "lidar" / "people.npz").exists()
    s = read_session(raw_dir, load_scans=False)
    assert s.lidar_people_pending and s.scans is not None       # scans read all the same
    assert len(s.lidar_people.track_ids) == 0
    np.testing.assert_array_equal(s.lidar_people.timestamps_s, s.scans.timestamps_s)


def test_the_stand_in_path_refuses_a_raw_session(raw_dir):
    s = read_session(raw_dir)
    with pytest.raises(InputError, match="--frontend learned"):
        apply_frontend(s, "standin")
    with pytest.raises(InputError, match="no LiDAR people"):
        run_pipeline(s, "offline")


def test_run_picks_the_learned_front_end_for_a_raw_session(raw_dir, tmp_path):
    cmd = [sys.executable, "-m", "freecap_graph.cli.main", "-q", "run", str(raw_dir)]
    r = subprocess.run(cmd + ["--out", str(tmp_path / "r")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    tracks = list((tmp_path / "r" / "people").glob("track_*/joints.npz"))
    assert tracks, "the learned front-end found no one"
    bad = subprocess.run(cmd + ["--frontend", "standin", "--out", str(tmp_path / "r2")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "--frontend learned" in bad.stderr


def _window(t0: float, n: int, ids: list[int], offsets: list[float]) -> WindowResult:
    """Window of ``n`` frames at 10 Hz from ``t0``; track ``ids[i]`` stands at x = offsets[i]."""
    t = t0 + np.arange(n) / 10.0
    J = np.zeros((len(ids), n, 24, 3))
    for i, x in enumerate(offsets):
        J[i, ..., 0] = x
    T = np.tile(np.eye(4), (n, 1, 1))
    return WindowResult("w", JointEstimates(t, np.array(ids), J),
                        {"cam0": CameraTrajectory(t, T, np.ones(n, bool))}, {}, {})


def test_window_tracks_are_linked_by_where_the_people_are():
    a = _window(0.0, 30, [0, 1], [0.0, 5.0])
    b = _window(2.0, 30, [0, 1, 2], [5.0, 0.05, 9.0])     # same two people, swapped ids
    c = _window(4.0, 30, [0], [9.0])                     # only the third person goes on
    la, lb, lc = link_window_tracks([a, b, c])
    assert list(la.joints.track_ids) == [0, 1]
    assert list(lb.joints.track_ids) == [1, 0, 2]        # b's 0 stood where a's 1 was
    assert list(lc.joints.track_ids) == [2]
    far = _window(2.0, 30, [0], [3.0])                   # 3 m from everyone: a new person
    assert list(link_window_tracks([a, far])[1].joints.track_ids) == [2]
