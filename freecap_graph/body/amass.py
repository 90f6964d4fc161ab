"""AMASS-style ``.npz`` motion files: read into and write from ``Motion``.

AMASS stores SMPL-H/SMPL-X parameters in a z-up world. This module converts to the
y-up SMPL canonical frame on load (and back on save): global orientation R0' = M R0 and
trans' = M (J0 + trans) - J0 with M = Z_UP_TO_Y_UP, which keeps every joint at
M x_world provided J0 (the rest pelvis for ``beta``) is the same on both sides. J0 is
taken from the project body model, so the conversion is exact for a motion saved by
``save_amass_npz`` and approximate (by the model's pelvis difference to SMPL-H's) for
real AMASS files.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.body.motion import NUM_BETAS, Z_UP_TO_Y_UP, Motion, default_body_model
from freecap_graph.core.skeleton import NUM_JOINTS
from freecap_graph.io.atomic import atomic_savez
from freecap_graph.io.errors import InputError

if TYPE_CHECKING:
    from freecap_graph.body.model import BodyModel

_POSE_WIDTHS = {72: 24, 156: 22, 162: 22, 165: 22}  # SMPL / SMPL-H / SMPL-X(-ish) body joints


def _pelvis_rest(model: BodyModel, beta: np.ndarray | None) -> np.ndarray:
    return model.rest_joints(np.zeros(NUM_BETAS) if beta is None else beta)[0]


def load_amass_npz(path: str | os.PathLike, *, model: BodyModel | None = None) -> Motion:
    """Read an AMASS-style ``.npz`` into a y-up ``Motion`` (conversion: see the module docs).

    Keys: ``poses`` (T, 72) SMPL or (T, 156) SMPL-H or (T, 165) SMPL-X axis-angle (only the
    root and 21 body joints of SMPL-H/X are used; SMPL's two hand joints are then zero),
    ``trans`` (T, 3) metres, ``mocap_framerate`` or ``mocap_frame_rate`` (Hz), optional
    ``betas`` (>= 10 used as the first 10; absent -> ``beta`` None).

    Raises:
        InputError: naming the file and the key for an unreadable file, a missing key, a
            wrong shape, NaN/inf or a non-positive frame rate.
    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise InputError(p, "path", "file not found") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise InputError(p, "file", f"not a readable .npz without pickles ({e})") from None

    def get(key: str) -> np.ndarray:
        if key not in data:
            raise InputError(p, key, f"missing (keys: {sorted(data)})")
        arr = np.asarray(data[key])
        if arr.dtype.kind not in "fiu" or not np.all(np.isfinite(arr)):
            raise InputError(p, key, "expected finite numbers")
        return arr.astype(np.float64)

    poses, trans = get("poses"), get("trans")
    if poses.ndim != 2 or poses.shape[1] not in _POSE_WIDTHS or poses.shape[0] < 1:
        raise InputError(p, "poses", f"expected shape (T>=1, 72|156|162|165), got "
                                     f"{poses.shape}")
    if trans.shape != (poses.shape[0], 3):
        raise InputError(p, "trans", f"expected shape ({poses.shape[0]}, 3), got {trans.shape}")
    rate_key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in data), None)
    if rate_key is None:
        raise InputError(p, "mocap_framerate", "missing (nor mocap_frame_rate)")
    fps = get(rate_key)
    if fps.size != 1 or not float(fps.reshape(-1)[0]) > 0:
        raise InputError(p, rate_key, f"expected one positive number, got {fps!r}")
    beta = None
    if "betas" in data:
        betas = get("betas").reshape(-1)
        if betas.size < NUM_BETAS:
            raise InputError(p, "betas", f"expected at least {NUM_BETAS} values, got "
                                         f"{betas.size}")
        beta = betas[:NUM_BETAS]

    n_body = _POSE_WIDTHS[poses.shape[1]]
    theta = np.zeros((poses.shape[0], NUM_JOINTS, 3))
    theta[:, :n_body] = poses[:, : 3 * n_body].reshape(-1, n_body, 3)
    m = Z_UP_TO_Y_UP
    theta[:, 0] = Rotation.from_matrix(m @ Rotation.from_rotvec(theta[:, 0]).as_matrix()
                                       ).as_rotvec()
    j0 = _pelvis_rest(default_body_model(model), beta)
    trans_y = (j0 + trans) @ m.T - j0
    return Motion(theta, trans_y, float(fps.reshape(-1)[0]), p.stem, beta)


def save_amass_npz(path: str | os.PathLike, motion: Motion, *,
                   model: BodyModel | None = None) -> None:
    """Write ``motion`` as an AMASS-style ``.npz`` (z-up world, SMPL 72-column ``poses``),
    atomically. Keys: ``poses`` (T, 72), ``trans`` (T, 3), ``mocap_framerate``,
    ``gender`` ("neutral") and ``betas`` (10,) when the clip has one."""
    m = Z_UP_TO_Y_UP
    theta = motion.theta.copy()
    theta[:, 0] = Rotation.from_matrix(m.T @ Rotation.from_rotvec(theta[:, 0]).as_matrix()
                                       ).as_rotvec()
    j0 = _pelvis_rest(default_body_model(model), motion.beta)
    trans = (j0 + motion.trans) @ m - j0
    arrays = {"poses": theta.reshape(-1, 3 * NUM_JOINTS), "trans": trans,
              "mocap_framerate": np.float64(motion.fps), "gender": np.str_("neutral")}
    if motion.beta is not None:
        arrays["betas"] = motion.beta
    atomic_savez(path, **arrays)
