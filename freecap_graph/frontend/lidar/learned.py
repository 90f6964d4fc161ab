"""The learned LiDAR pose front-end (LiveHPS-like), reached through a lazy bridge.

``estimate_lidar_people(scans, labels=None)`` turns raw sweeps and per-point track labels
into ``LidarPeople`` (3D keypoints, confidences, body pose, point counts) with the network
of the plug-in component ``lidar_pose`` (``core.plugins``); ``with_learned_lidar_people(session)``
puts its output in place of a session's ``lidar_people`` (e.g. the simulator's stand-in). The
component (and so torch) is loaded only when called; ``freecap_graph`` never imports torch.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

import numpy as np

from freecap_graph.core.plugins import default_checkpoint, learned_component
from freecap_graph.core.types import LidarPeople, LidarScans, Session

logger = logging.getLogger(__name__)

_ESTIMATORS: dict[tuple[str, str], Any] = {}


def default_checkpoint_path(model_name: str = "anny24") -> Path | None:
    """Where the shipped checkpoint would be (None if no plug-in provides ``lidar_pose``)."""
    return default_checkpoint("lidar_pose", model_name)


def load_estimator(checkpoint: str | Path | None = None, model_name: str = "anny24") -> Any:
    """A loaded ``lidar_pose`` estimator (cached per file).

    Raises:
        CheckpointError: the file is missing, unreadable or does not fit.
        ImportError: ``learned`` or torch is not installed.
    """
    path = Path(checkpoint) if checkpoint is not None else default_checkpoint_path(model_name)
    if path is None:
        raise ImportError("the learned LiDAR pose network is not installed (it needs torch)")
    key = (str(path.resolve()), model_name)
    if key not in _ESTIMATORS:
        _ESTIMATORS[key] = learned_component("lidar_pose").load(path, model_name)
    return _ESTIMATORS[key]


def estimate_lidar_people(scans: LidarScans, labels: np.ndarray | None = None, *,
                          checkpoint: str | Path | None = None, threads: int | None = 1
                          ) -> LidarPeople:
    """Learned LiDAR front-end outputs of every labelled track.

    Args:
        scans: raw sweeps; points may hold NaN/inf (dropped, counted, logged).
        labels: optional (N,) per-point labels replacing ``scans.labels`` (the tracker's
            ``track_scans(...).scans.labels`` or true person ids).
        checkpoint: a checkpoint file; the shipped one if None.
        threads: torch intra-op threads (None leaves torch's setting).
    Returns:
        LidarPeople over the labels >= 0 that occur, sorted by id.
    """
    est = load_estimator(checkpoint)
    if threads is not None:
        learned_component("lidar_pose").set_num_threads(threads)
    return est.predict(scans, labels)


def align_to_tracks(people: LidarPeople, track_ids: np.ndarray) -> LidarPeople:
    """``people`` re-indexed onto ``track_ids`` (rows of missing tracks all absent).

    Raises:
        ValueError: ``people`` holds a track that is not in ``track_ids``.
    """
    track_ids = np.asarray(track_ids, np.int64)
    extra = np.setdiff1d(people.track_ids, track_ids)
    if len(extra):
        raise ValueError(f"tracks {extra.tolist()} are not among the target track ids")
    P, F = len(track_ids), len(people.timestamps_s)
    pos = {int(t): i for i, t in enumerate(people.track_ids)}
    kp = np.full((P, F, 24, 3), np.nan)
    conf = np.zeros((P, F, 24))
    bp = np.full((P, F, 23, 3), np.nan)
    npts = np.zeros((P, F), np.int64)
    for i, t in enumerate(track_ids):
        j = pos.get(int(t))
        if j is not None:
            kp[i], conf[i], bp[i], npts[i] = (people.keypoints_w[j], people.keypoint_conf[j],
                                              people.body_pose[j], people.num_points[j])
    return LidarPeople(people.timestamps_s, track_ids, kp, conf, bp, npts)


def with_learned_lidar_people(session: Session, *, checkpoint: str | Path | None = None,
                              threads: int | None = 1) -> Session:
    """``session`` with ``lidar_people`` from the learned front-end on its own scans.

    The scans' labels are the session's LiDAR track ids, so the result is re-indexed onto
    ``session.lidar_people.track_ids`` and ground truth that refers to tracks by index
    (``GroundTruth.lidar_track_person``) stays valid.

    Raises:
        ValueError: the session has no raw scans.
    """
    if session.scans is None:
        raise ValueError(f"session {session.name!r} has no raw LiDAR scans")
    people = estimate_lidar_people(session.scans, checkpoint=checkpoint, threads=threads)
    people = align_to_tracks(people, session.lidar_people.track_ids)
    return dataclasses.replace(session, lidar_people=people)
