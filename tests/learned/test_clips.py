"""CMU clips in the simulated training data (learned.clips)."""

from __future__ import annotations

import numpy as np

from freecap_graph.body.motion import Motion
from freecap_graph.sim.params import load_scene_params
from learned.clips import CmuClips, load_cmu_clips, without_sync_groups


def test_every_nth_scene_gets_the_clips_and_none_without_a_folder():
    clip = Motion(np.zeros((2, 24, 3)), np.zeros((2, 3)), 30.0, "still")
    clips = CmuClips((clip,), every=3)
    assert [clips.used_in(i) for i in range(6)] == [False, False, True, False, False, True]
    assert clips.motions_for(2) == (clip,) and clips.motions_for(3) == ()
    for folder in (None, ""):
        none = load_cmu_clips(folder, model=None, every=3)
        assert none.motions == () and not any(none.used_in(i) for i in range(6))


def test_without_sync_groups_changes_only_the_sync_groups():
    params = load_scene_params("tiny")
    out = without_sync_groups(params)
    assert out.people.sync_groups == ()
    assert out.people.count == params.people.count and out.lidar == params.lidar
