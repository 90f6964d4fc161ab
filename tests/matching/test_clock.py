"""Camera clock offset estimation from the lag of body-pose similarity."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from freecap_graph.matching.clock import estimate_time_offset
from freecap_graph.matching.params import OptMatchParams, PcmParams
from freecap_graph.matching.pcm import run_pcm
from tests.matching.synth import make_scene

PARAMS = PcmParams(optmatch=OptMatchParams(lambda0=0.0))


@pytest.mark.parametrize("clock_offset_s", [-0.2, 0.0, 0.15])
def test_offset_is_recovered(clock_offset_s):
    sc = make_scene(5, 6.0, 30, noise_px=1.0, lidar_noise_m=0.01,
                    clock_offset_s=clock_offset_s, max_speed_mps=1.5)
    est = estimate_time_offset(sc.lidar, sc.camera.people, PARAMS)
    assert est.estimated and est.num_pairs == 5
    assert est.offset_s == pytest.approx(-clock_offset_s, abs=0.015)
    r = run_pcm(sc.lidar, sc.camera, PARAMS)
    assert r.time_offset_s == est.offset_s and r.pairs() == sc.gt_pairs
    # the trajectory stays on the camera's clock
    assert np.array_equal(r.trajectory.timestamps_s, sc.camera.people.timestamps_s)


def test_without_estimation_a_large_offset_costs_matches():
    sc = make_scene(5, 6.0, 31, noise_px=1.0, clock_offset_s=0.3, max_speed_mps=1.5)
    off = dataclasses.replace(PARAMS, timing=dataclasses.replace(PARAMS.timing,
                                                                 estimate_offset=False))
    r_off = run_pcm(sc.lidar, sc.camera, off)
    r_on = run_pcm(sc.lidar, sc.camera, PARAMS)
    assert r_off.time_offset_s == 0.0 and not r_off.offset.estimated
    assert r_on.pairs() == sc.gt_pairs
    cost_on = np.mean([a.cost for a in r_on.associations])
    cost_off = np.mean([a.cost for a in r_off.associations]) if r_off.associations else np.inf
    assert cost_off > 2 * cost_on


def test_synchronised_people_still_give_the_lag():
    """Same body-pose sequence for everyone: the pose-similarity pairs are a guess, but
    every pair peaks at the true lag."""
    sc = make_scene(5, 6.0, 32, sync_body_pose=True, noise_px=1.0, clock_offset_s=0.1)
    est = estimate_time_offset(sc.lidar, sc.camera.people, PARAMS)
    assert est.offset_s == pytest.approx(-0.1, abs=0.015)


def test_only_the_window_is_used():
    sc = make_scene(3, 6.0, 34, clock_offset_s=0.1, max_speed_mps=1.0)
    cp = sc.camera.people
    short = dataclasses.replace(PARAMS, timing=dataclasses.replace(PARAMS.timing,
                                                                   offset_window_s=2.0))
    bp = cp.body_pose.copy()
    bp[:, 70:] = np.random.default_rng(0).normal(size=bp[:, 70:].shape)   # garbage after 2.3 s
    garbled = dataclasses.replace(cp, body_pose=bp)
    a = estimate_time_offset(sc.lidar, cp, short)
    b = estimate_time_offset(sc.lidar, garbled, short)
    assert a == b and a.offset_s == pytest.approx(-0.1, abs=0.02)


def test_no_usable_data():
    sc = make_scene(3, 2.0, 33)
    cp = sc.camera.people
    nobp = dataclasses.replace(cp, body_pose=np.full_like(cp.body_pose, np.nan))
    est = estimate_time_offset(sc.lidar, nobp, PARAMS)
    assert not est.estimated and est.offset_s == 0.0


def test_an_offset_beyond_the_search_window_is_reported(caplog):
    sc = make_scene(5, 6.0, 30, noise_px=1.0, lidar_noise_m=0.01, clock_offset_s=0.6,
                    max_speed_mps=1.5)
    with caplog.at_level("WARNING", logger="freecap_graph.matching.clock"):
        est = estimate_time_offset(sc.lidar, sc.camera.people, PARAMS)
    bound = PARAMS.timing.max_offset_s
    assert abs(est.offset_s) == pytest.approx(bound, abs=1e-9)   # stuck at the edge
    assert "search bound" in caplog.text
    caplog.clear()
    ok = make_scene(5, 6.0, 30, noise_px=1.0, lidar_noise_m=0.01, clock_offset_s=0.15,
                    max_speed_mps=1.5)
    with caplog.at_level("WARNING", logger="freecap_graph.matching.clock"):
        estimate_time_offset(ok.lidar, ok.camera.people, PARAMS)
    assert "search bound" not in caplog.text
