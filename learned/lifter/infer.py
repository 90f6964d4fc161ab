"""Camera-side body pose from 2D keypoint tracks with a trained lifter.

    lifter = BodyPoseLifter.load(path)         # CheckpointError on a bad file
    body_pose = lifter.lift(people)            # (M, F, 23, 3) local axis-angle, NaN if absent

Each track is normalised per frame (``data.normalise_keypoints``) and cut into runs of
present frames (gaps of up to ``data.MAX_GAP_FRAMES`` bridged); each run goes through the
network whole. Frames with fewer than ``data.MIN_KEYPOINTS`` keypoints get NaN.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from freecap_graph.core.rotations import matrix_to_axis_angle
from freecap_graph.core.types import CameraPeople
from learned.lifter.checkpoint import load_checkpoint
from learned.lifter.data import MAX_GAP_FRAMES, normalise_keypoints, present_runs
from learned.lifter.net import NUM_BODY_JOINTS, LifterNet

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "lifter_anny24.safetensors"


class BodyPoseLifter:
    """A loaded lifter network (eval mode) and its metadata."""

    def __init__(self, net: LifterNet, meta: dict) -> None:
        self.net, self.meta = net, meta

    @classmethod
    def load(cls, path: str | Path = DEFAULT_CHECKPOINT) -> BodyPoseLifter:
        net, meta = load_checkpoint(path)
        return cls(net, meta)

    def lift_track(self, keypoints_px: np.ndarray) -> np.ndarray:
        """(F, 17, 3) pixel keypoints with confidence -> (F, 23, 3) body pose (NaN absent)."""
        feat, present = normalise_keypoints(keypoints_px)
        out = np.full((len(feat), NUM_BODY_JOINTS, 3), np.nan)
        with torch.no_grad():
            for a, b in present_runs(present, MAX_GAP_FRAMES):
                R = self.net(torch.from_numpy(feat[None, a:b]))[0].double().numpy()
                out[a:b] = matrix_to_axis_angle(R)
        out[~present] = np.nan
        return out

    def lift(self, people: CameraPeople) -> np.ndarray:
        """(M, F, 23, 3) body pose of every track of ``people`` (COCO-17 keypoints)."""
        if people.convention != "coco17":
            raise ValueError(f"the lifter reads COCO-17 keypoints, got {people.convention!r}")
        return self.lift_keypoints(people.keypoints_px)

    def lift_keypoints(self, kp: np.ndarray) -> np.ndarray:
        """(M, F, 17, 3) COCO-17 pixel keypoints -> (M, F, 23, 3) body pose."""
        if len(kp) == 0:
            return np.full((0, kp.shape[1], NUM_BODY_JOINTS, 3), np.nan)
        return np.stack([self.lift_track(kp[m]) for m in range(len(kp))])
