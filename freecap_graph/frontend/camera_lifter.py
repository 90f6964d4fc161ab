"""The learned camera-side lifter (WHAM-like), reached through a lazy bridge.

``lift_camera_people(people)`` replaces a camera's ``body_pose`` (e.g. a detector's, or
the simulator's stand-in) with the output of the plug-in component ``lifter``
(``core.plugins``) on its 2D keypoint tracks. The component (and torch) loads when called.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from freecap_graph.core.plugins import default_checkpoint, learned_component
from freecap_graph.core.types import CameraPeople

_LIFTERS: dict[str, Any] = {}


def default_checkpoint_path() -> Path | None:
    """Where the shipped checkpoint would be (None if no plug-in provides ``lifter``)."""
    return default_checkpoint("lifter", "anny24")


def load_lifter(checkpoint: str | Path | None = None) -> Any:
    """A loaded ``lifter`` (cached per file).

    Raises:
        CheckpointError: the file is missing, unreadable or does not fit.
        ImportError: ``learned`` or torch is not installed.
    """
    path = Path(checkpoint) if checkpoint is not None else default_checkpoint_path()
    if path is None:
        raise ImportError("the learned lifter is not installed (it needs torch)")
    key = str(path.resolve())
    if key not in _LIFTERS:
        _LIFTERS[key] = learned_component("lifter").load(path)
    return _LIFTERS[key]


def lift_camera_people(people: CameraPeople, *, checkpoint: str | Path | None = None
                       ) -> CameraPeople:
    """``people`` with ``body_pose`` (M, F, 23, 3) from the lifter on its keypoints.

    Keypoints in another convention (BlazePose-33, BODY_25) are re-indexed to COCO-17 by
    joint name first (``core.skeleton.convert_keypoints``); the lifter was trained on
    COCO-17 positions, so those detectors' slightly different hips add some error."""
    from freecap_graph.core.skeleton import convert_keypoints

    kp = people.keypoints_px
    if people.convention != "coco17":
        kp = convert_keypoints(kp, people.convention, "coco17")
    bp = load_lifter(checkpoint).lift_keypoints(kp)
    return dataclasses.replace(people, body_pose=bp)
