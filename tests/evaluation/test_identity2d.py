"""2D identity switches: a track that moves from one true person to another counts."""

from __future__ import annotations

import numpy as np

from freecap_graph.core.skeleton import NUM_BODY_POSE_JOINTS
from freecap_graph.core.types import CameraPeople
from freecap_graph.evaluation.identity2d import identity_2d


def _people(centres: np.ndarray) -> CameraPeople:
    """One track, its 17 keypoints all at ``centres[f]`` (F, 2), confidence 1."""
    F = len(centres)
    kp = np.zeros((1, F, 17, 3))
    kp[0, :, :, :2] = centres[:, None]
    kp[0, :, :, 2] = 1.0
    return CameraPeople(np.arange(F) / 30.0, np.array([0]), kp, "coco17",
                        np.full((1, F, NUM_BODY_POSE_JOINTS, 3), np.nan))


def test_a_track_that_jumps_to_another_person_switches_once():
    truth = np.array([[[100.0, 100.0]] * 4, [[400.0, 100.0]] * 4])   # (2 people, 4 frames, 2)
    height = np.full((2, 4), 200.0)
    clean = identity_2d(_people(np.array([[105.0, 100.0]] * 4)), truth, height)
    assert (clean.id_switches, clean.tracks, clean.min_purity) == (0, 1, 1.0)
    jump = identity_2d(_people(np.array([[105, 100], [105, 100], [395, 100], [395, 100.0]])),
                       truth, height)
    assert jump.id_switches == 1 and jump.min_purity == 0.5
    far = identity_2d(_people(np.array([[250.0, 600.0]] * 4)), truth, height)
    assert far.tracks == 0 and far.assigned_frac == 0.0      # nobody within half a height
