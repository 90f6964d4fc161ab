"""Shared fixtures: a small random but well-formed session, built without the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from freecap_graph.core.types import (
    CameraIntrinsics,
    CameraPeople,
    CameraStream,
    GroundTruth,
    LidarPeople,
    LidarScans,
    Session,
    SmplParams,
)


def make_random_session(seed: int = 0, persons: int = 2, frames: int = 5, cams: int = 2,
                        with_gt: bool = True) -> Session:
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 10.0
    lp = LidarPeople(
        timestamps_s=t, track_ids=np.arange(persons, dtype=np.int64) + 10,
        keypoints_w=rng.normal(size=(persons, frames, 24, 3)),
        keypoint_conf=rng.uniform(size=(persons, frames, 24)),
        body_pose=rng.normal(scale=0.2, size=(persons, frames, 23, 3)),
        num_points=rng.integers(50, 500, size=(persons, frames)))
    counts = rng.integers(10, 30, size=frames)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    scans = LidarScans(t, rng.normal(size=(offsets[-1], 3)).astype(np.float32), offsets,
                       rng.integers(-1, persons, size=offsets[-1]).astype(np.int32))
    cameras = []
    for c in range(cams):
        tc = np.arange(frames * 3) / 30.0 + 0.01 * c
        kp = rng.uniform(0, 640, size=(persons, len(tc), 17, 3))
        kp[..., 2] = rng.uniform(size=kp.shape[:-1])
        people = CameraPeople(tc, np.arange(persons, dtype=np.int64), kp, "coco17",
                              rng.normal(size=(persons, len(tc), 23, 3)))
        cameras.append(CameraStream(f"cam{c}", CameraIntrinsics.from_fov(640, 480, 60.0), people,
                                    30.0))
    gt = None
    if with_gt:
        smpl = tuple(SmplParams(rng.normal(size=(frames, 24, 3)), rng.normal(size=10),
                                rng.normal(size=(frames, 3))) for _ in range(persons))
        wTc = {f"cam{c}": np.tile(np.eye(4), (frames * 3, 1, 1)) for c in range(cams)}
        times = {f"cam{c}": np.arange(frames * 3) / 30.0 for c in range(cams)}
        gt = GroundTruth(np.arange(persons, dtype=np.int64), rng.normal(size=(persons, frames, 24, 3)),
                         smpl, wTc, times, np.arange(persons, dtype=np.int64),
                         {f"cam{c}": np.arange(persons, dtype=np.int64) for c in range(cams)},
                         rng.integers(-1, persons, size=offsets[-1]).astype(np.int32))
    return Session("random", 10.0, lp, tuple(cameras), scans, gt)


@pytest.fixture
def random_session() -> Session:
    return make_random_session()
