"""A stream too short for the clock-offset window: the matcher says so, and, told where
the stream ends, estimates the offset on what it has instead of posing nothing."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from freecap_graph.matching.params import OptMatchParams, PcmParams, StreamingParams
from freecap_graph.matching.streaming import StreamingPCM
from tests.matching.synth import make_scene
from tests.matching.test_streaming import _camera_slice, _lidar_slice

# the default 10 s window against a 4 s stream
PARAMS = PcmParams(optmatch=OptMatchParams(lambda0=0.0),
                   streaming=StreamingParams(backlog_frames_per_call=1000,
                                             decision_delay_frames=15))
LOGGER = "freecap_graph.matching.streaming"


def _feed(scene, params, end_s=None):
    """LiDAR frame by LiDAR frame, each with the camera frames up to its time (as the
    online pipeline feeds it); returns the matcher and its updates."""
    cp, lp = scene.camera.people, scene.lidar
    s = StreamingPCM(scene.camera.camera_id, scene.camera.intrinsics, "coco17", params,
                     end_s=end_s)
    updates, nxt = [], 0
    for k in range(len(lp.timestamps_s)):
        j = int(np.searchsorted(cp.timestamps_s, lp.timestamps_s[k] + 0.35, side="right"))
        if j > nxt:
            updates += s.push_camera(_camera_slice(cp, nxt, j))
            nxt = j
        updates += s.push_lidar(_lidar_slice(lp, k, k + 1))
    return s, updates


def _same(a, b):
    assert [u.frame_index for u in a] == [u.frame_index for u in b]
    assert [u.valid for u in a] == [u.valid for u in b]
    assert [u.associations for u in a] == [u.associations for u in b]
    assert np.allclose([u.wTc for u in a], [u.wTc for u in b], equal_nan=True, atol=0)


@pytest.fixture(scope="module")
def scene():
    return make_scene(3, 4.0, 22, clock_offset_s=-0.1, max_speed_mps=1.5)


def test_a_live_stream_that_ends_before_the_window_says_so(scene, caplog):
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        s, updates = _feed(scene, PARAMS)
        assert not any(u.valid for u in updates) and s.offset is None
        s.summary()
    msgs = [r.getMessage() for r in caplog.records]
    assert any("before the clock-offset window" in m and "10 s" in m for m in msgs), msgs


def test_a_known_end_cuts_the_window_to_what_is_there(scene, caplog):
    t = scene.camera.people.timestamps_s
    end_s = float(t[-1])
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        s, updates = _feed(scene, PARAMS, end_s=end_s)
        s.summary()
    msgs = [r.getMessage() for r in caplog.records]
    assert any("too short for the clock-offset window" in m for m in msgs), msgs
    assert not any("before the clock-offset window" in m for m in msgs)
    assert s.offset is not None and s.offset.estimated
    assert sum(u.valid for u in updates) > 0          # none without the end (above)
    # exactly what the same stream gives with the window set to half the frames' span
    w = (end_s - float(t[0])) / 2
    ref_params = dataclasses.replace(PARAMS, timing=dataclasses.replace(
        PARAMS.timing, offset_window_s=w))
    ref, ref_updates = _feed(scene, ref_params)
    assert ref.offset == s.offset
    _same(updates, ref_updates)


def test_a_window_that_fits_is_left_alone(scene, caplog):
    fits = dataclasses.replace(PARAMS, timing=dataclasses.replace(PARAMS.timing,
                                                                  offset_window_s=1.0))
    end_s = float(scene.camera.people.timestamps_s[-1])
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        s, updates = _feed(scene, fits, end_s=end_s)
        s.summary()
    assert not caplog.records
    ref, ref_updates = _feed(scene, fits)
    assert ref.offset == s.offset and s.offset.estimated
    _same(updates, ref_updates)
