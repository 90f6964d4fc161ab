"""Front-end modes of the pipeline: which LiDAR observations the backend gets.

- ``standin``: the session's own ``lidar_people`` (a simulator's stand-in, or a user's
  LiDAR network outputs written into the session).
- ``learned``: raw mode. The session's raw scans go through the LiDAR people front-end
  (ground removal, clustering, Kalman tracking: ``frontend.lidar``), then the learned LiDAR
  pose network (``learned/lidar_pose``) on every track; the session's ``lidar_people`` are
  discarded. On the camera side the session's 2D keypoint tracks (imported detections or
  ``freecap detect2d``) are kept and their body pose is replaced by the learned lifter's
  (``learned/lifter``), so no stand-in or imported body pose is used.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Literal

import numpy as np

from freecap_graph.core.types import Session
from freecap_graph.io.errors import InputError

log = logging.getLogger(__name__)

Frontend = Literal["standin", "learned"]
FRONTENDS = ("standin", "learned")


def track_person_by_points(labels: np.ndarray, point_person_ids: np.ndarray,
                           track_ids: np.ndarray) -> np.ndarray:
    """(P,) true person of each track: the most common true id among its points, -1 if
    most of its points belong to nobody (a false track)."""
    out = np.full(len(track_ids), -1, np.int64)
    for i, t in enumerate(track_ids):
        pid = point_person_ids[labels == t]
        if len(pid):
            vals, counts = np.unique(pid, return_counts=True)
            out[i] = int(vals[np.argmax(counts)])
    return out


def apply_frontend(session: Session, frontend: Frontend = "standin", *,
                   checkpoint: str | None = None, lifter_checkpoint: str | None = None,
                   lift_cameras: bool = True) -> Session:
    """``session`` with the LiDAR observations of ``frontend`` (module docs).

    ``lift_cameras`` False keeps the session's camera body poses in ``learned`` mode.
    Ground truth that refers to LiDAR tracks (``lidar_track_person``) is re-derived from
    the true per-point person ids, so evaluation stays valid; without them every new track
    counts as unmatched to the truth (logged).

    Raises:
        InputError: ``learned`` on a session without raw scans.
    """
    if frontend == "standin":
        if session.lidar_people_pending:
            raise InputError(session.name, "lidar.people",
                             "this session has raw LiDAR scans but no LiDAR people (a raw "
                             "recording): run it with --frontend learned")
        return session
    if frontend != "learned":
        raise ValueError(f"unknown front-end {frontend!r}; known: {FRONTENDS}")
    if session.scans is None:
        raise InputError(session.name, "lidar.scans", "--frontend learned needs raw LiDAR scans")
    from freecap_graph.frontend.lidar import load_lidar_frontend_params, track_scans
    from freecap_graph.frontend.lidar.learned import estimate_lidar_people

    tracked = track_scans(session.scans, load_lidar_frontend_params())
    people = estimate_lidar_people(tracked.scans, checkpoint=checkpoint)
    log.info("learned LiDAR front-end: %d tracks over %d sweeps", len(people.track_ids),
             session.scans.num_frames)
    gt = session.ground_truth
    if gt is not None:
        if gt.point_person_ids is not None and len(gt.point_person_ids) == len(tracked.scans.labels):
            ltp = track_person_by_points(tracked.scans.labels, gt.point_person_ids,
                                         people.track_ids)
        else:
            log.warning("no per-point ground truth: learned tracks cannot be scored")
            ltp = np.full(len(people.track_ids), -1, np.int64)
        gt = dataclasses.replace(gt, lidar_track_person=ltp)
    if not lift_cameras:  # keep the session's camera body poses (for comparisons)
        return dataclasses.replace(session, lidar_people=people, scans=tracked.scans,
                                   ground_truth=gt, lidar_people_pending=False)
    from freecap_graph.frontend.camera_lifter import lift_camera_people

    cams = tuple(dataclasses.replace(c, people=lift_camera_people(c.people,
                                                                  checkpoint=lifter_checkpoint))
                 for c in session.cameras)
    log.info("learned camera lifter: body pose of %d tracks in %d cameras",
             sum(len(c.people.track_ids) for c in cams), len(cams))
    return dataclasses.replace(session, lidar_people=people, scans=tracked.scans,
                               ground_truth=gt, cameras=cams, lidar_people_pending=False)
