"""Joints and camera trajectories as CSV text (pure; one row per joint or per pose).

Joints CSV (``track_<id>_joints.csv``), long format, one row per estimated joint::

    frame,time_s,joint,x_m,y_m,z_m

``frame`` indexes the track's ``joints.npz`` rows, ``time_s`` is the LiDAR clock, ``joint``
the SMPL-24 name, positions are in the world (LiDAR) frame, z up, metres. Joints that were
not estimated (NaN) have no row.

Camera CSV (``camera_<id>.csv``), one row per frame with a valid pose::

    frame,camera_time_s,time_s,tx_m,ty_m,tz_m,qx,qy,qz,qw

``frame`` indexes the camera's frames, ``camera_time_s`` is its own clock and ``time_s`` the
LiDAR clock (``camera_time_s + time_offset_s``). The pose is ``wTc`` (camera to world,
OpenCV camera axes: x right, y down, z forward), quaternion Hamilton x, y, z, w.
"""

from __future__ import annotations

import csv
import io

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.core.skeleton import SMPL24

JOINTS_HEADER = ("frame", "time_s", "joint", "x_m", "y_m", "z_m")
CAMERA_HEADER = ("frame", "camera_time_s", "time_s", "tx_m", "ty_m", "tz_m",
                 "qx", "qy", "qz", "qw")


def joints_csv(timestamps_s: np.ndarray, joints_w: np.ndarray,
               joint_names: tuple[str, ...] = SMPL24.joint_names) -> str:
    """CSV text of one person's joints.

    Args:
        timestamps_s: (K,) LiDAR-clock times.
        joints_w: (K, J, 3) world positions, metres; NaN rows are skipped.
        joint_names: (J,) names.
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(JOINTS_HEADER)
    ok = np.isfinite(joints_w).all(-1)
    for k, j in zip(*np.nonzero(ok)):
        x, y, z = joints_w[k, j]
        w.writerow((int(k), f"{timestamps_s[k]:.6f}", joint_names[j], f"{x:.6f}", f"{y:.6f}",
                    f"{z:.6f}"))
    return buf.getvalue()


def camera_csv(camera_times_s: np.ndarray, time_offset_s: float, wTc: np.ndarray,
               valid: np.ndarray) -> str:
    """CSV text of one camera's valid poses.

    Args:
        camera_times_s: (F,) frame times on the camera's clock.
        time_offset_s: LiDAR time = camera time + offset.
        wTc: (F, 4, 4) camera-to-world poses.
        valid: (F,) bool.
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CAMERA_HEADER)
    idx = np.flatnonzero(np.asarray(valid, dtype=bool) & np.isfinite(wTc).all((-1, -2)))
    if idx.size:
        q = Rotation.from_matrix(wTc[idx, :3, :3]).as_quat()
        for i, qi in zip(idx, q):
            t = wTc[i, :3, 3]
            w.writerow((int(i), f"{camera_times_s[i]:.6f}", f"{camera_times_s[i] + time_offset_s:.6f}",
                        f"{t[0]:.6f}", f"{t[1]:.6f}", f"{t[2]:.6f}",
                        *(f"{v:.9f}" for v in qi)))
    return buf.getvalue()
