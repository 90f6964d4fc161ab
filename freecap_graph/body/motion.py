"""Body motions in SMPL parameters: a container, procedural clips, BVH retargeting, AMASS I/O.

Frame and parameter conventions (the whole module):
- SMPL canonical frame: y up, the body at rest faces +z, its left side is +x; metres.
- ``theta[t, j]`` is the axis-angle (radians) of SMPL-24 joint ``j`` relative to its parent
  (joint 0: the global orientation), so the rest pose (all zeros) is the model's T-pose.
- ``trans`` has the AMASS/SMPL meaning: ``joints = FK(theta, beta) + trans``, where FK
  rotates about the rest pelvis ``J0(beta)``. The pelvis is therefore at ``J0 + trans``.
- The ground is the plane y = 0.

Procedural clips and retargeted clips are built with a body model
(``freecap_graph.body.model.load_body_model("anny24")`` unless one is passed) and keep the
``beta`` they were built with, so that ``FK(theta, beta) + trans`` reproduces them.
"""

from __future__ import annotations

import itertools
import logging
import math
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.core.skeleton import SMPL24
from freecap_graph.io.atomic import atomic_savez
from freecap_graph.io.bvh import BvhMotion, read_bvh
from freecap_graph.io.errors import InputError

if TYPE_CHECKING:
    from freecap_graph.body.model import BodyModel

logger = logging.getLogger(__name__)

NUM_JOINTS = SMPL24.num_joints
NUM_BETAS = 10
GRAVITY_MPS2 = 9.81
CMU_UNIT_M = (1.0 / 0.45) * 2.54 / 100.0
"""Metres per CMU BVH length unit (CMU mocap FAQ), about 0.056444."""

_J = {n: i for i, n in enumerate(SMPL24.joint_names)}
_PARENTS = np.asarray(SMPL24.parents, dtype=np.int64)


def _default_model(model: BodyModel | None) -> BodyModel:
    if model is not None:
        return model
    from freecap_graph.body.model import load_body_model

    return load_body_model("anny24")


# --- the container ----------------------------------------------------------------------

@dataclass(frozen=True)
class Motion:
    """One body's motion at a fixed frame rate, in the SMPL canonical frame (module docs).

    Attributes:
        theta: (T, 24, 3) float64 axis-angle per SMPL-24 joint, radians, local to the parent.
        trans: (T, 3) float64 root translation, metres (``joints = FK(theta, beta) + trans``).
        fps: frames per second; frame ``t`` is at ``t / fps`` seconds.
        name: clip name, for logs and reports.
        beta: (10,) float64 shape coefficients the clip was made for, or None (model default).
    """

    theta: np.ndarray
    trans: np.ndarray
    fps: float
    name: str = ""
    beta: np.ndarray | None = None

    def __post_init__(self) -> None:
        theta = np.asarray(self.theta, dtype=np.float64)
        trans = np.asarray(self.trans, dtype=np.float64)
        if theta.ndim != 3 or theta.shape[1:] != (NUM_JOINTS, 3) or theta.shape[0] < 1:
            raise ValueError(f"theta: expected shape (T>=1, 24, 3), got {theta.shape}")
        if trans.shape != (theta.shape[0], 3):
            raise ValueError(f"trans: expected shape ({theta.shape[0]}, 3), got {trans.shape}")
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(trans))):
            raise ValueError("theta/trans: NaN or inf")
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps: must be positive, got {self.fps}")
        object.__setattr__(self, "theta", theta)
        object.__setattr__(self, "trans", trans)
        object.__setattr__(self, "fps", float(self.fps))
        if self.beta is not None:
            beta = np.asarray(self.beta, dtype=np.float64)
            if beta.shape != (NUM_BETAS,):
                raise ValueError(f"beta: expected shape (10,), got {beta.shape}")
            object.__setattr__(self, "beta", beta)

    @property
    def num_frames(self) -> int:
        return int(self.theta.shape[0])

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame, ``(T - 1) / fps`` seconds."""
        return (self.num_frames - 1) / self.fps

    @property
    def times_s(self) -> np.ndarray:
        """(T,) frame times in seconds, starting at 0."""
        return np.arange(self.num_frames) / self.fps

    def beta_or_zeros(self) -> np.ndarray:
        """(10,) ``beta``, or zeros where the clip has none."""
        return np.zeros(NUM_BETAS) if self.beta is None else self.beta

    def slice(self, start: int, stop: int | None = None) -> Motion:
        """Frames ``[start, stop)`` (Python slice semantics, step 1) as a new clip."""
        idx = range(self.num_frames)[slice(start, stop)]
        if len(idx) == 0:
            raise ValueError(f"slice({start}, {stop}) of {self.num_frames} frames is empty")
        sl = slice(idx.start, idx.stop)
        return Motion(self.theta[sl].copy(), self.trans[sl].copy(), self.fps, self.name,
                      self.beta)

    def resample(self, fps: float) -> Motion:
        """The clip at another frame rate: slerp per joint rotation, linear ``trans``.

        New frames are at ``k / fps`` for ``k / fps <= duration_s`` (the last source frame is
        kept when ``duration_s * fps`` is an integer). Frames that fall on a source frame
        reproduce it exactly.
        """
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps: must be positive, got {fps}")
        n_new = math.floor(self.duration_s * fps + 1e-6) + 1
        if self.num_frames == 1:
            return Motion(self.theta.copy(), self.trans.copy(), fps, self.name, self.beta)
        u = np.arange(n_new) * (self.fps / fps)  # fractional source frame index
        i0 = np.clip(np.floor(u + 1e-9).astype(np.int64), 0, self.num_frames - 2)
        w = np.clip(u - i0, 0.0, 1.0)
        trans = (1 - w)[:, None] * self.trans[i0] + w[:, None] * self.trans[i0 + 1]
        q = Rotation.from_rotvec(self.theta.reshape(-1, 3)).as_quat().reshape(-1, NUM_JOINTS, 4)
        qi = _slerp(q[i0], q[i0 + 1], w[:, None])
        theta = Rotation.from_quat(qi.reshape(-1, 4)).as_rotvec().reshape(n_new, NUM_JOINTS, 3)
        # An exact hit on a source frame keeps the source axis-angle bit for bit.
        exact = (w == 0.0) | (w == 1.0)
        theta[exact] = self.theta[i0[exact] + w[exact].astype(np.int64)]
        return Motion(theta, trans, fps, self.name, self.beta)


def _slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Shortest-path slerp of unit quaternions ``(..., 4)`` with weights ``w`` broadcast."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where((dot < 0)[..., None], -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    omega = np.arccos(dot)
    so = np.sin(omega)
    small = so < 1e-9
    safe = np.where(small, 1.0, so)
    a = np.where(small, 1.0 - w, np.sin((1.0 - w) * omega) / safe)
    b = np.where(small, w, np.sin(w * omega) / safe)
    out = a[..., None] * q0 + b[..., None] * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


# --- small rotation helpers -------------------------------------------------------------

def _rot(axis: str, angle_rad: np.ndarray) -> np.ndarray:
    """(T, 3, 3) right-handed rotations about ``"x"``, ``"y"`` or ``"z"`` by ``angle_rad`` (T,)."""
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    i, k = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    out = np.zeros(a.shape + (3, 3))
    out[..., "xyz".index(axis), "xyz".index(axis)] = 1.0
    out[..., i, i], out[..., k, k] = c, c
    out[..., i, k], out[..., k, i] = -s, s
    return out


def _skew(v: np.ndarray) -> np.ndarray:
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) smallest rotations taking unit vectors ``a`` onto unit vectors ``b``."""
    a, b = np.broadcast_arrays(a, b)
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    k = _skew(v)
    denom = np.where(c > -1 + 1e-9, 1.0 + c, 1.0)
    out = np.eye(3) + k + (k @ k) / denom[..., None, None]
    flip = c <= -1 + 1e-9
    if np.any(flip):  # antiparallel: half turn about any axis perpendicular to a
        af = a[flip]
        e = np.eye(3)[np.argmin(np.abs(af), axis=-1)]
        ax = np.cross(af, e)
        ax /= np.linalg.norm(ax, axis=-1, keepdims=True)
        out[flip] = 2 * ax[..., :, None] * ax[..., None, :] - np.eye(3)
    return out


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations R minimising ``sum_k |R a_k - b_k|^2``; a, b: (..., K, 3)."""
    h = np.einsum("...ki,...kj->...ij", a, b)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    d = np.where(d == 0, 1.0, d)
    diag = np.ones(h.shape[:-2] + (3,))
    diag[..., 2] = d
    return np.swapaxes(vt, -1, -2) @ (diag[..., :, None] * np.swapaxes(u, -1, -2))


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation taking unit direction sets ``a`` onto ``b`` (..., K, 3): the smallest
    rotation for K = 1 (twist left unchanged), the least-squares rotation for K >= 2."""
    if a.shape[-2] == 1:
        return _min_rotation(a[..., 0, :], b[..., 0, :])
    return _kabsch(a, b)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _global_to_local(rot_w: np.ndarray) -> np.ndarray:
    """(T, 24, 3, 3) joint-to-world rotations -> (T, 24, 3) local axis-angle."""
    local = rot_w.copy()
    par = _PARENTS[1:]
    local[:, 1:] = np.swapaxes(rot_w[:, par], -1, -2) @ rot_w[:, 1:]
    return Rotation.from_matrix(local.reshape(-1, 3, 3)).as_rotvec().reshape(
        rot_w.shape[0], NUM_JOINTS, 3)


# --- procedural motion ------------------------------------------------------------------

PROCEDURAL_KINDS = ("idle", "walk", "run", "turn", "wave", "jump", "sit_stand", "crouch")

_DEG = math.pi / 180.0
_ARMS_DOWN_DEG = 72.0  # shoulder adduction from the T-pose for "arms hanging at the sides"


@dataclass(frozen=True)
class _Tracks:
    """Per-frame joint angles of a procedural clip, degrees, (T,) each.

    Signs are anatomical: flexion, dorsiflexion, forward lean and a forward arm swing are
    positive. ``*_l``/``*_r`` are the body's left/right. ``root_*`` act on the pelvis in the
    heading frame (yaw: +y, left turn positive; roll: about the facing axis, right side
    down positive; pitch: anterior tilt positive).
    """

    hip_l: np.ndarray
    hip_r: np.ndarray
    hip_abd_l: np.ndarray  # abduction (thigh away from the midline), degrees
    hip_abd_r: np.ndarray
    knee_l: np.ndarray
    knee_r: np.ndarray
    ankle_l: np.ndarray
    ankle_r: np.ndarray
    toe_l: np.ndarray  # toe (SMPL ``foot`` joint) dorsiflexion
    toe_r: np.ndarray
    trunk: np.ndarray  # spine flexion, split over spine1..3
    trunk_yaw: np.ndarray  # spine axial rotation relative to the pelvis, split over spine1..3
    trunk_roll: np.ndarray  # spine side bend, right side down positive, split over spine1..3
    neck: np.ndarray  # neck flexion
    neck_yaw: np.ndarray
    shoulder_l: np.ndarray  # forward flexion of the hanging arm
    shoulder_r: np.ndarray
    arm_down_l: np.ndarray  # adduction from the T-pose (72 = hanging, 0 = T, <0 raised)
    arm_down_r: np.ndarray
    elbow_l: np.ndarray  # flexion
    elbow_r: np.ndarray
    elbow_up_r: np.ndarray  # right forearm raised in the frontal plane (waving)
    root_yaw: np.ndarray
    root_roll: np.ndarray
    root_pitch: np.ndarray


def _zeros_tracks(n: int, **over: np.ndarray) -> _Tracks:
    base = {f: np.zeros(n) for f in _Tracks.__dataclass_fields__}
    base["arm_down_l"] = np.full(n, _ARMS_DOWN_DEG)
    base["arm_down_r"] = np.full(n, _ARMS_DOWN_DEG)
    base["elbow_l"] = np.full(n, 10.0)
    base["elbow_r"] = np.full(n, 10.0)
    base.update({k: np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)).copy()
                 for k, v in over.items()})
    return _Tracks(**base)


def _tracks_to_local(tr: _Tracks) -> np.ndarray:
    """(T, 24, 3, 3) local joint rotations (joint 0 without heading) from angle tracks.

    SMPL axes at rest: hip/knee/ankle flexion is about x (hip flexion and dorsiflexion are
    negative x, knee flexion positive x), spine flexion is +x, the left arm lies along +x
    (adduction = -z), the right arm along -x (adduction = +z), left elbow flexion is -y and
    right elbow flexion +y for the hanging arm.
    """
    n = len(tr.hip_l)
    rot = np.broadcast_to(np.eye(3), (n, NUM_JOINTS, 3, 3)).copy()
    d = _DEG
    rot[:, 0] = (_rot("z", tr.root_roll * d) @ _rot("x", tr.root_pitch * d)
                 @ _rot("y", tr.root_yaw * d))
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        hip, knee, ankle = (getattr(tr, f"{k}_{side}") for k in ("hip", "knee", "ankle"))
        abd = getattr(tr, f"hip_abd_{side}")
        s = "left" if side == "l" else "right"
        rot[:, _J[f"{s}_hip"]] = _rot("z", sgn * abd * d) @ _rot("x", -hip * d)
        rot[:, _J[f"{s}_knee"]] = _rot("x", knee * d)
        rot[:, _J[f"{s}_ankle"]] = _rot("x", -ankle * d)
        rot[:, _J[f"{s}_foot"]] = _rot("x", -getattr(tr, f"toe_{side}") * d)
        down = getattr(tr, f"arm_down_{side}")
        flex = getattr(tr, f"shoulder_{side}")
        rot[:, _J[f"{s}_shoulder"]] = _rot("x", -flex * d) @ _rot("z", -sgn * down * d)
        elbow = _rot("y", -sgn * getattr(tr, f"elbow_{side}") * d)
        if side == "r":
            elbow = _rot("z", -tr.elbow_up_r * d) @ elbow
        rot[:, _J[f"{s}_elbow"]] = elbow
    for j in ("spine1", "spine2", "spine3"):
        rot[:, _J[j]] = (_rot("z", tr.trunk_roll * d / 3) @ _rot("y", tr.trunk_yaw * d / 3)
                         @ _rot("x", tr.trunk * d / 3))
    rot[:, _J["neck"]] = _rot("y", tr.neck_yaw * d) @ _rot("x", tr.neck * d)
    return rot


def _bump(u: np.ndarray, centre: float, width: float) -> np.ndarray:
    """Periodic Gaussian bump on the gait phase ``u`` (cycles), peak 1 at ``centre``."""
    du = (u - centre + 0.5) % 1.0 - 0.5
    return np.exp(-0.5 * (du / width) ** 2)


def _bumps(u: np.ndarray, curve: tuple) -> np.ndarray:
    """``curve = (base, (amplitude, centre, width), ...)`` evaluated on the phase ``u``."""
    return curve[0] + sum(amp * _bump(u, c, w) for amp, c, w in curve[1:])


def _ease_keys(t: np.ndarray, key_t: np.ndarray, key_v: np.ndarray) -> np.ndarray:
    """Cosine-eased interpolation through keyframes (zero velocity at each key).

    Args:
        t: (T,) query times; clamped to the key range.
        key_t: (K,) increasing key times.
        key_v: (K, D) key values.
    Returns:
        (T, D) values.
    """
    idx = np.clip(np.searchsorted(key_t, t, side="right") - 1, 0, len(key_t) - 2)
    span = key_t[idx + 1] - key_t[idx]
    s = np.clip((t - key_t[idx]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
    w = 0.5 - 0.5 * np.cos(np.pi * s)
    return key_v[idx] + w[:, None] * (key_v[idx + 1] - key_v[idx])


@dataclass(frozen=True)
class _Jitter:
    """Per-seed variation: multiplicative factors near 1 and a phase in cycles."""

    amp: float
    freq: float
    speed: float
    phase: float
    side: float  # +1 or -1 (turn direction, waving hand timing)
    extra: float  # one more factor near 1 (turn radius, jump height)


def _jitter(kind: str, seed: int) -> _Jitter:
    rng = np.random.default_rng([int(seed), PROCEDURAL_KINDS.index(kind)])
    a, f, s, e = rng.uniform(-1.0, 1.0, size=4)
    return _Jitter(amp=1 + 0.10 * a, freq=1 + 0.06 * f, speed=1 + 0.06 * s,
                   phase=float(rng.uniform()), side=1.0 if rng.uniform() < 0.5 else -1.0,
                   extra=1 + 0.15 * e)


_RUN_DUTY = 0.38  # stance fraction of a running stride per foot (flight between stances)
_WALK_DUTY = 0.60  # walking: toe-off at ~60 % of the stride (double support twice)


@dataclass(frozen=True)
class _Gait:
    """A locomotion pattern: stride frequency (Hz), speed (m/s), heading rate (rad/s)."""

    freq_hz: float
    speed_mps: float
    yaw_rate_rps: float
    run: bool


def _gait_tracks(t: np.ndarray, g: _Gait, jit: _Jitter, leg_m: float, hip_gain: float
                 ) -> tuple[_Tracks, np.ndarray]:
    """Joint angles of walking/running plus the stance phases.

    Sagittal curves follow the textbook shape of normal gait (Perry; Winter): walking, the
    hip flexion peaks in late swing (~92 % of the stride) and the hip extends most in late
    stance; the knee has a small loading-response flexion (~15-20 deg walk, ~40 deg run)
    and a swing peak (~60 deg walk, ~100 deg run); the ankle plantarflexes at push-off and
    dorsiflexes a little in swing (toe clearance ~1-2 cm at mid-swing). The hip angles are
    relative to an upright pelvis, so they are centred near 0 deg (thighs symmetric about
    the vertical) rather than the anatomical ~+10 deg that assumes an anteriorly tilted
    pelvis. Arms swing opposite to the legs.
    The hip swing amplitude comes from the stride length (point-contact geometry) times
    ``hip_gain``, which ``procedural_motion`` calibrates for the foot roll-over.

    Returns:
        tracks, u_l (T,) left-leg phase in cycles (0 = left heel strike).
    """
    u_l = (g.freq_hz * t + jit.phase) % 1.0
    u_r = (u_l + 0.5) % 1.0
    stride_m = g.speed_mps / g.freq_hz
    a = jit.amp
    if g.run:
        # The stance foot sweeps back by L (sin(c + A) - sin(c + A cos(2 pi duty))) (leg
        # shortened ~10 % by the flexed knee) while the body covers speed * duty / freq.
        hip_c, hip_peak, duty = 15.0, 1.0, _RUN_DUTY
        amps = np.linspace(15.0, 50.0, 141)
        sweep = 0.9 * leg_m * (np.sin((hip_c + amps) * _DEG)
                               - np.sin((hip_c + amps * math.cos(2 * math.pi * duty)) * _DEG))
        hip_a = float(np.interp(g.speed_mps * duty / g.freq_hz, sweep, amps)) * a
        knee = (15.0, (25 * a, 0.15, 0.07), (85 * a, 0.68, 0.12))
        ankle = (0.0, (15.0, 0.15, 0.07), (-22 * a, 0.40, 0.06))
        arm_a, elbow_c, lean = 30.0 * a, 85.0, 8.0
    else:
        # Step length = 2 L sin(A) cos(c) for a hip swinging c +- A on a leg of length L:
        # pick A so that the legs cover the stride the speed and cadence ask for.
        hip_c, hip_peak = 3.0, 0.92
        ratio = stride_m / (4.0 * leg_m * math.cos(hip_c * _DEG))
        hip_a = float(np.clip(math.degrees(math.asin(min(ratio, 0.95))), 8.0, 40.0))
        knee = (4.0, (14 * a, 0.13, 0.07), (58 * a, 0.70, 0.13))
        ankle = (0.0, (-5.0, 0.06, 0.04), (10.0, 0.40, 0.10), (-17 * a, 0.60, 0.07),
                 (6.0, 0.85, 0.08))
        arm_a, elbow_c, lean = 16.0 * a, 18.0, 3.0
    hip_a = float(np.clip(hip_a * hip_gain, 5.0, 50.0))
    c_l, c_r = np.cos(2 * np.pi * u_l), np.cos(2 * np.pi * u_r)
    h_l, h_r = np.cos(2 * np.pi * (u_l - hip_peak)), np.cos(2 * np.pi * (u_r - hip_peak))
    turn_lean = math.degrees(math.atan2(g.speed_mps * g.yaw_rate_rps, GRAVITY_MPS2))
    tr = _zeros_tracks(
        len(t),
        hip_l=hip_c + hip_a * h_l, hip_r=hip_c + hip_a * h_r,
        knee_l=_bumps(u_l, knee), knee_r=_bumps(u_r, knee),
        ankle_l=_bumps(u_l, ankle), ankle_r=_bumps(u_r, ankle),
        trunk=np.full(len(t), lean), neck=np.full(len(t), -lean),
        trunk_yaw=1.6 * 4.0 * a * c_l,  # thorax counter-rotates against the pelvis
        shoulder_l=5 - arm_a * c_l, shoulder_r=5 - arm_a * c_r,
        elbow_l=elbow_c + 0.2 * arm_a * (1 - c_l), elbow_r=elbow_c + 0.2 * arm_a * (1 - c_r),
        root_yaw=-4.0 * a * c_l,  # the pelvis turns the forward leg's hip forward
        root_roll=3.0 * a * np.sin(2 * np.pi * u_l),
        trunk_roll=np.full(len(t), -turn_lean),  # lean into the turn above a level pelvis
        root_pitch=np.full(len(t), 4.0 if g.run else 0.0),
    )
    return tr, u_l


def _flat_ankle(hip: np.ndarray, knee: np.ndarray) -> np.ndarray:
    """Dorsiflexion (deg) that keeps the foot flat for a given hip and knee flexion."""
    return knee - hip


def _flat_toes(hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray) -> np.ndarray:
    """Toe dorsiflexion (deg) that keeps the toes flat when the heel is up (else 0)."""
    return np.maximum(0.0, knee - hip - ankle)


def _inplace_tracks(kind: str, t: np.ndarray, jit: _Jitter, speed_scale: float
                    ) -> tuple[_Tracks, np.ndarray]:
    """Keyframed in-place actions; returns tracks and the ballistic lift (T,) in metres."""
    n = len(t)
    lift = np.zeros(n)
    a, tempo = jit.amp, jit.freq * speed_scale
    if kind == "idle":
        w = 2 * np.pi * 0.22 * tempo
        sway = 2.0 * a * np.sin(w * t + 2 * np.pi * jit.phase)
        return _zeros_tracks(
            n, hip_abd_l=-sway, hip_abd_r=sway, trunk=1.5 * np.sin(2 * w * t),
            neck_yaw=12.0 * a * np.sin(0.3 * w * t + 2 * np.pi * jit.phase),
            shoulder_l=3 * np.sin(w * t), shoulder_r=-3 * np.sin(w * t)), lift
    if kind == "wave":
        ramp_s = 0.8
        dur = t[-1] if n > 1 else 0.0
        env = np.clip(t / ramp_s, 0, 1)
        if dur > 3 * ramp_s:
            env = np.minimum(env, np.clip((dur - t) / ramp_s, 0, 1))
        env = 0.5 - 0.5 * np.cos(np.pi * env)
        wave_hz = 2.0 * tempo
        osc = 25.0 * a * np.sin(2 * np.pi * (wave_hz * t + jit.phase))
        return _zeros_tracks(
            n, arm_down_r=_ARMS_DOWN_DEG + env * (-25.0 - _ARMS_DOWN_DEG),
            shoulder_r=10.0 * env, elbow_r=10.0 * (1 - env),
            elbow_up_r=env * (75.0 + osc), neck_yaw=-10.0 * env), lift
    if kind == "sit_stand":
        # stand, sit down (trunk leans forward to move the weight over the feet), sit, rise
        key_t = np.array([0.0, 1.0, 1.75, 2.5, 4.0, 4.75, 5.5, 6.0])
        deg = 90.0 * a
        hip = np.array([0, 0, 0.6 * deg, deg, deg, 0.65 * deg, 0, 0])
        knee = np.array([0, 0, 0.5 * deg, deg, deg, 0.55 * deg, 0, 0])
        trunk = np.array([0, 0, 35, 10, 10, 40, 0, 0]) * a
        arms = np.array([0, 0, 30, 10, 10, 35, 0, 0])
        keys = np.stack([hip, knee, trunk, arms], axis=1)
        period = key_t[-1] / tempo
        v = _ease_keys((t % period) * tempo, key_t, keys)
        return _zeros_tracks(
            n, hip_l=v[:, 0], hip_r=v[:, 0], knee_l=v[:, 1], knee_r=v[:, 1],
            ankle_l=_flat_ankle(v[:, 0], v[:, 1]), ankle_r=_flat_ankle(v[:, 0], v[:, 1]),
            trunk=v[:, 2], neck=-0.5 * v[:, 2], shoulder_l=v[:, 3], shoulder_r=v[:, 3]), lift
    if kind == "crouch":
        key_t = np.array([0.0, 0.6, 1.8, 2.6, 3.6, 4.0])
        hip = np.array([0, 0, 110, 110, 0, 0]) * a
        knee = np.array([0, 0, 130, 130, 0, 0]) * a
        trunk = np.array([0, 0, 35, 35, 0, 0]) * a
        arms = np.array([0, 0, 60, 60, 0, 0])
        elbow = np.array([10, 10, 30, 30, 10, 10])
        keys = np.stack([hip, knee, trunk, arms, elbow], axis=1)
        period = key_t[-1] / tempo
        v = _ease_keys((t % period) * tempo, key_t, keys)
        return _zeros_tracks(
            n, hip_l=v[:, 0], hip_r=v[:, 0], knee_l=v[:, 1], knee_r=v[:, 1],
            ankle_l=_flat_ankle(v[:, 0], v[:, 1]), ankle_r=_flat_ankle(v[:, 0], v[:, 1]),
            trunk=v[:, 2], neck=-0.6 * v[:, 2], shoulder_l=v[:, 3], shoulder_r=v[:, 3],
            elbow_l=v[:, 4], elbow_r=v[:, 4]), lift
    if kind == "jump":
        # Countermovement jump: stand, dip, push off onto the toes, ballistic flight with the
        # take-off pose held, land on the toes, absorb, stand up.
        height_m = 0.22 * jit.extra
        flight_s = 2.0 * math.sqrt(2.0 * height_m / GRAVITY_MPS2)
        t_dip, t_low, t_off = 0.3, 0.75, 0.95
        t_land = t_off + flight_s * tempo  # key times are in tempo-scaled seconds
        key_t = np.array([0.0, t_dip, t_low, t_off, t_land, t_land + 0.15, t_land + 0.55,
                          t_land + 0.8])
        hip = np.array([0, 0, 70, -5, -5, 50, 0, 0]) * a
        knee = np.array([0, 0, 90, 5, 5, 60, 0, 0]) * a
        ankle = np.array([0, 0, 20 * a, -30, -30, 10 * a, 0, 0])
        trunk = np.array([0, 0, 30, 0, 0, 20, 0, 0]) * a
        arms = np.array([0, 0, -45, 150, 150, 30, 0, 0])
        arm_down = np.array([_ARMS_DOWN_DEG] * 3 + [40, 40] + [_ARMS_DOWN_DEG] * 3)
        keys = np.stack([hip, knee, ankle, trunk, arms, arm_down], axis=1)
        period = key_t[-1] / tempo
        tc = (t % period) * tempo
        v = _ease_keys(tc, key_t, keys)
        tau = (tc - t_off) / tempo  # real seconds since take-off
        in_air = (tau > 0) & (tau < flight_s)
        lift = np.where(in_air, 0.5 * GRAVITY_MPS2 * tau * (flight_s - tau), 0.0)
        return _zeros_tracks(
            n, hip_l=v[:, 0], hip_r=v[:, 0], knee_l=v[:, 1], knee_r=v[:, 1],
            ankle_l=v[:, 2], ankle_r=v[:, 2], toe_l=_flat_toes(v[:, 0], v[:, 1], v[:, 2]),
            toe_r=_flat_toes(v[:, 0], v[:, 1], v[:, 2]), trunk=v[:, 3], neck=-0.5 * v[:, 3],
            shoulder_l=v[:, 4], shoulder_r=v[:, 4], arm_down_l=v[:, 5],
            arm_down_r=v[:, 5]), lift
    raise ValueError(f"unknown in-place kind {kind!r}")


@dataclass(frozen=True)
class _Soles:
    """Points on both soles, each carried rigidly by the ankle or toe (SMPL ``foot``) joint.

    Attributes:
        rest_m: (P, 3) rest positions (mesh vertices within 5 cm of the lowest vertex, below
            the ankles, every third), metres.
        joint: (P,) SMPL joint carrying each point (toe points: ahead of the foot joint).
        side: (P,) 0 for the left foot, 1 for the right.
        leg_m: rest height of the hip joints above the lowest vertex, metres.
    """

    rest_m: np.ndarray
    joint: np.ndarray
    side: np.ndarray
    leg_m: float


def _soles(model: BodyModel, beta: np.ndarray) -> _Soles:
    rest = model.rest_joints(beta)
    verts = model.forward(np.zeros((1, NUM_JOINTS, 3)), beta, np.zeros((1, 3)),
                          return_vertices=True).vertices[0]
    sole_y = float(verts[:, 1].min())
    pts, joint, sides = [], [], []
    for k, side in enumerate(("left", "right")):
        ankle, toe = rest[_J[f"{side}_ankle"]], rest[_J[f"{side}_foot"]]
        near = np.abs(verts[:, 0] - ankle[0]) < 0.12
        sel = np.flatnonzero(near & (verts[:, 1] < min(sole_y + 0.05, ankle[1])))[::3]
        pts.append(verts[sel])
        joint.append(np.where(verts[sel, 2] > toe[2], _J[f"{side}_foot"], _J[f"{side}_ankle"]))
        sides.append(np.full(len(sel), k))
    hip_y = 0.5 * (rest[_J["left_hip"], 1] + rest[_J["right_hip"], 1])
    return _Soles(np.concatenate(pts), np.concatenate(joint), np.concatenate(sides),
                  hip_y - sole_y)


def _posed_soles(soles: _Soles, model: BodyModel, beta: np.ndarray,
                 transforms: np.ndarray) -> np.ndarray:
    """(T, P, 3) sole points for (T, 24, 4, 4) joint transforms (``BodyOutput``)."""
    rest_j = model.rest_joints(beta)[soles.joint]
    carried = transforms[:, soles.joint]  # (T, P, 4, 4)
    return (np.einsum("tpab,pb->tpa", carried[..., :3, :3], soles.rest_m - rest_j)
            + carried[..., :3, 3])


def _planted_root_xz(points: np.ndarray, side: np.ndarray, stance: np.ndarray,
                     keep_velocity: bool) -> np.ndarray:
    """(T, 2) horizontal root offsets (x, z) that keep the planted sole point in place.

    From frame t to t + 1 the root moves opposite to the lowest sole point, at t, of the
    feet in stance (heel, then ball, then toes as the foot rolls over), so a planted foot
    does not slide. Where no foot is in stance the root keeps the mean velocity of the
    other steps (``keep_velocity``: running float phases) or stands still (jumping in place).

    Args:
        points: (T, P, 3) sole points of the body posed with ``trans = 0``.
        side: (P,) foot of each point, 0 left or 1 right.
        stance: (T, 2) bool, True where the left/right foot is in stance.
    """
    n = points.shape[0]
    if n == 1:
        return np.zeros((1, 2))
    # A step is planted if a foot is in stance at either end (take-off and touch-down steps
    # included); the lowest point among those feet at t is held.
    down = stance[:-1] | stance[1:]
    height = np.where(down[:, side], points[:-1, :, 1], np.inf)
    low = np.argmin(height, axis=1)
    rows = np.arange(n - 1)
    step = -(points[rows + 1, low][:, [0, 2]] - points[rows, low][:, [0, 2]])  # (T-1, 2)
    air = ~np.any(down, axis=1)
    if np.any(air):
        step[air] = step[~air].mean(axis=0) if keep_velocity and np.any(~air) else 0.0
    return np.concatenate([np.zeros((1, 2)), np.cumsum(step, axis=0)])


def _locomotion_tracks(t: np.ndarray, g: _Gait, jit: _Jitter, leg_m: float, hip_gain: float
                       ) -> tuple[_Tracks, np.ndarray, np.ndarray, np.ndarray]:
    """Gait tracks, heading (T,) rad, ballistic lift (T,) m (running float phases) and
    stance (T, 2) bool per foot (toe-off at ``_WALK_DUTY`` / ``_RUN_DUTY`` of the stride)."""
    tracks, u_l = _gait_tracks(t, g, jit, leg_m, hip_gain)
    duty = _RUN_DUTY if g.run else _WALK_DUTY
    phases = np.stack([u_l, (u_l + 0.5) % 1.0], axis=1)
    lift = np.zeros(len(t))
    if g.run:  # float phases: both feet off the ground between the stances
        float_s = (0.5 - duty) / g.freq_hz
        for u in phases.T:
            tau = ((u - duty) % 1.0) / g.freq_hz
            lift += np.where(tau < float_s, 0.5 * GRAVITY_MPS2 * tau * (float_s - tau), 0.0)
    return tracks, g.yaw_rate_rps * t, lift, phases < duty


def _place(tracks: _Tracks, heading: np.ndarray, lift: np.ndarray, stance: np.ndarray,
           model: BodyModel, beta: np.ndarray, soles: _Soles, locomotion: bool = True
           ) -> tuple[np.ndarray, np.ndarray]:
    """Pose the tracks and put the body on the ground (see ``procedural_motion``).

    ``stance`` (T, 2) bool marks the feet that may carry the body (``_planted_root_xz``);
    ``locomotion`` keeps the travel velocity through flight phases.

    Returns:
        theta (T, 24, 3) axis-angle, trans (T, 3) metres.
    """
    n = len(heading)
    rot = _tracks_to_local(tracks)
    rot[:, 0] = _rot("y", heading) @ rot[:, 0]
    theta = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec().reshape(n, NUM_JOINTS, 3)
    posed = model.forward(theta, beta, np.zeros((n, 3)), return_vertices=False)
    j0 = model.rest_joints(beta)[0]
    sole = _posed_soles(soles, model, beta, posed.joint_transforms)
    trans = np.zeros((n, 3))
    trans[:, 1] = lift - sole[..., 1].min(axis=1)
    trans[:, [0, 2]] = _planted_root_xz(sole, soles.side, stance, locomotion) - j0[[0, 2]]
    return theta, trans


def procedural_motion(kind: str, duration_s: float, fps: float = 30.0, seed: int = 0,
                      speed_scale: float = 1.0, *, model: BodyModel | None = None,
                      beta: np.ndarray | None = None) -> Motion:
    """A synthetic, deterministic clip of one kind of motion.

    Kinds: ``idle`` (weight shift, breathing, head turns), ``walk`` (~1.3 m/s), ``run``
    (~3 m/s), ``turn`` (walking on a circle of ~2.2 m radius, left or right by seed),
    ``wave`` (right hand waving), ``jump`` (countermovement jumps of ~0.22 m),
    ``sit_stand`` (sit down to ~90 deg hips/knees without a chair, then stand), ``crouch``
    (deep squat, knees ~130 deg). The body starts at the origin facing +z.

    Root placement: the body is posed with ``trans = 0``; then every frame is lifted so that
    its lowest sole point touches y = 0 (sole points: rest-mesh vertices under the feet,
    carried rigidly by the ankle or toe joint), plus a ballistic lift in flight phases (jump,
    the float phases of running). Horizontally the root moves so that the lowest sole point
    of the feet in stance does not slide (both feet for in-place kinds, so the pelvis moves
    back when sitting down and the toes stay put when rising onto them); the walking speed
    and path follow from stride length, cadence and heading rate, with the hip swing
    calibrated for the requested speed.

    Args:
        kind: one of ``PROCEDURAL_KINDS``.
        duration_s: clip length; the clip has ``round(duration_s * fps) + 1`` frames.
        fps: frame rate.
        seed: varies amplitudes (+-10 %), frequency/tempo and speed (+-6 %), phase, turn
            direction and jump height; the same seed gives the same clip.
        speed_scale: multiplies the locomotion speed (cadence grows with its square root)
            or the tempo of in-place actions.
        model: body model for forward kinematics; ``load_body_model("anny24")`` if None.
        beta: (10,) shape; zeros if None. Stored in the returned clip.
    """
    if kind not in PROCEDURAL_KINDS:
        raise ValueError(f"unknown motion kind {kind!r}; known: {PROCEDURAL_KINDS}")
    if not (duration_s >= 0 and fps > 0 and speed_scale > 0):
        raise ValueError("duration_s must be >= 0, fps and speed_scale > 0")
    model = _default_model(model)
    beta = np.zeros(NUM_BETAS) if beta is None else np.asarray(beta, dtype=np.float64)
    soles = _soles(model, beta)
    n = round(duration_s * fps) + 1
    t = np.arange(n) / fps
    jit = _jitter(kind, seed)

    if kind in ("walk", "run", "turn"):
        run = kind == "run"
        speed = (3.0 if run else 1.3) * speed_scale * jit.speed
        freq = (1.4 if run else 0.9) * math.sqrt(speed_scale) * jit.freq
        yaw_rate = jit.side * speed / (2.2 * jit.extra) if kind == "turn" else 0.0
        gait = _Gait(freq, speed, yaw_rate, run)
        # The heel-to-toe roll adds to the step: calibrate the hip swing on two strides so
        # that the planted-foot path has the requested speed.
        t_cal = np.arange(round(2.0 / freq * fps) + 1) / fps

        def realised_mps(gain: float) -> float:
            _, trans_cal = _place(*_locomotion_tracks(t_cal, gait, jit, soles.leg_m, gain),
                                  model, beta, soles)
            path_m = np.linalg.norm(np.diff(trans_cal[:, [0, 2]], axis=0), axis=1).sum()
            return float(path_m / t_cal[-1])

        g0, s0 = 1.0, realised_mps(1.0)
        g1 = g0 * float(np.clip(speed / max(s0, 1e-6), 0.5, 2.0))
        s1 = realised_mps(g1)  # speed is close to affine in the gain: one secant step
        gain = g1 + (speed - s1) * (g1 - g0) / (s1 - s0) if abs(s1 - s0) > 1e-6 else g1
        gain = float(np.clip(gain, 0.25, 3.0))
        theta, trans = _place(*_locomotion_tracks(t, gait, jit, soles.leg_m, gain), model,
                              beta, soles)
    else:
        tracks, lift = _inplace_tracks(kind, t, jit, speed_scale)
        grounded = np.repeat((lift <= 0)[:, None], 2, axis=1)  # both feet, except in flight
        theta, trans = _place(tracks, np.zeros(n), lift, grounded, model, beta, soles,
                              locomotion=False)
    logger.debug("procedural %s: %d frames at %.3g fps, seed %d", kind, n, fps, seed)
    return Motion(theta, trans, fps, f"{kind}_s{seed}", beta)


# --- BVH retargeting --------------------------------------------------------------------

@dataclass(frozen=True)
class RetargetResult:
    """A BVH clip retargeted onto the SMPL-24 body model.

    Attributes:
        motion: the retargeted clip (at the requested fps).
        joint_error_m: mean joint position error over the matched joints (pelvis excluded:
            skeletons place their root joint differently) and all source frames, metres,
            with the BVH scaled by ``body_scale`` and both aligned at the midpoint of their
            hip joints in every frame.
        per_joint_error_m: (24,) mean error per SMPL joint, metres; NaN for joints with no
            BVH counterpart.
        source_joints: (24,) the BVH joint each SMPL joint was compared with, or None.
        unit_m: metres per BVH length unit (given or detected).
        body_scale: SMPL size over BVH size (legs or height, see ``retarget_bvh``), applied
            to the root path.
        ground_offset_m: vertical shift applied to put the soles on the floor (0 if off).
        bone_angle_error_deg: mean angle between each SMPL bone and its BVH counterpart,
            degrees, over all source frames: how well directions are followed, whatever the
            proportions. Bones: segments from every matched joint to its nearest matched
            ancestor, except those from the pelvis (placed differently by each skeleton),
            plus the hip axis (right hip to left hip). 0 where one bone sets the rotation.
    """

    motion: Motion
    joint_error_m: float
    per_joint_error_m: np.ndarray
    source_joints: tuple[str | None, ...]
    unit_m: float
    body_scale: float
    ground_offset_m: float
    bone_angle_error_deg: float


def _norm_name(name: str) -> str:
    """``"mixamorig:Left_Arm"`` -> ``"leftarm"``: namespace dropped, case and separators."""
    name = name.replace("|", ":").split(":")[-1]
    return "".join(ch for ch in name.lower() if ch.isalnum())


# Candidate BVH names per SMPL joint, tried in order ("Left"/"L" forms; the right side is
# derived). CMU/MotionBuilder uses LeftUpLeg/LeftLeg/LeftFoot/LeftToeBase and
# LeftArm/LeftForeArm/LeftHand; the CMU "3dsMax" release uses LeftHip/LeftKnee/LeftAnkle/
# LeftToe and LeftShoulder/LeftElbow/LeftWrist (there LeftShoulder is the humerus and
# LeftCollar the clavicle). Spine, neck and collar joints are found from the tree instead.
_LEFT_CANDIDATES = {
    "hip": ("LeftUpLeg", "LeftHip", "LeftThigh", "LeftUpperLeg", "LThigh", "LHip"),
    "knee": ("LeftLeg", "LeftKnee", "LeftShin", "LeftLowerLeg", "LeftLowLeg", "LShin",
             "LKnee"),
    "ankle": ("LeftFoot", "LeftAnkle", "LFoot", "LAnkle"),
    "foot": ("LeftToeBase", "LeftToe", "LeftToes", "LToe", "LToeBase"),
    "shoulder": ("LeftArm", "LeftUpArm", "LeftUpperArm", "LeftShoulder", "LUpArm",
                 "LShoulder"),
    "elbow": ("LeftForeArm", "LeftElbow", "LeftLowArm", "LeftLowerArm", "LForeArm",
              "LElbow"),
    "wrist": ("LeftHand", "LeftWrist", "LHand", "LWrist"),
    "hand": ("LeftFingerBase", "LFingers", "LeftFingers", "LeftHandIndex1",
             "LeftHandMiddle1", "LeftHandEnd"),
}
_PELVIS_CANDIDATES = ("Hips", "Hip", "Pelvis", "Root")
_HEAD_CANDIDATES = ("Head",)
# Name-mapped SMPL joints, resolved in this order (a limb's root before its children); the
# ones without "?" are required.
_NAMED_ORDER = ("hip", "knee", "ankle", "foot?", "shoulder", "elbow", "wrist", "hand?")


def _right_name(name: str) -> str:
    if name.startswith("Left"):
        return "Right" + name[4:]
    return "R" + name[1:]


@dataclass(frozen=True)
class _BvhTree:
    """A BVH skeleton's structure and rest pose (all channels zero), file units."""

    names: tuple[str, ...]
    parents: np.ndarray
    rest: np.ndarray  # (J, 3)

    def ancestors(self, j: int) -> list[int]:
        """``j`` and its ancestors, nearest first."""
        out = [j]
        while self.parents[out[-1]] >= 0:
            out.append(int(self.parents[out[-1]]))
        return out

    def path(self, top: int, bottom: int) -> list[int]:
        """Joints strictly between ancestor ``top`` and ``bottom``, top to bottom."""
        chain = self.ancestors(bottom)
        return chain[1:chain.index(top)][::-1]


def _bvh_tree(bvh: BvhMotion) -> _BvhTree:
    rest = np.zeros((bvh.num_joints, 3))
    for j, p in enumerate(bvh.parents):
        rest[j] = bvh.offsets[j] + (rest[p] if p >= 0 else 0.0)
    return _BvhTree(bvh.joint_names, bvh.parents, rest)


def _map_joints(tree: _BvhTree, source: str | os.PathLike) -> np.ndarray:
    """(24,) BVH joint index per SMPL-24 joint, -1 where none corresponds.

    Limbs, pelvis and head are matched by name (case, separators and a ``namespace:``
    prefix ignored); each match must lie below the joint its SMPL parent matched and must
    not sit at that joint's rest position (zero-length helpers such as ``LHipJoint`` or the
    MotionBuilder ``LeftShoulder`` under ``Spine1`` are skipped). The SMPL ``spine3`` is the
    lowest common ancestor of the head and both shoulders; ``spine1``/``spine2``, ``neck``
    and the collars are the first joints with a length of their own on the tree path
    between the matched joints.

    Raises:
        InputError: naming the file and every required SMPL joint without a match.
    """
    index = {}
    for j, n in enumerate(tree.names):
        index.setdefault(_norm_name(n), j)
    extent = float(np.ptp(tree.rest, axis=0).max()) or 1.0
    tol = 1e-4 * extent
    src = np.full(NUM_JOINTS, -1, dtype=np.int64)
    missing: list[str] = []
    used: set[int] = set()

    def distinct(a: int, b: int) -> bool:
        return float(np.linalg.norm(tree.rest[a] - tree.rest[b])) > tol

    def pick(smpl: str, names: tuple[str, ...], below: int, required: bool) -> None:
        for cand in names:
            j = index.get(_norm_name(cand))
            if j is None or j in used:
                continue
            if below not in tree.ancestors(j)[1:] or not distinct(j, below):
                continue
            src[_J[smpl]] = j
            used.add(j)
            return
        if required:
            missing.append(f"{smpl} (tried {', '.join(names)})")

    pelvis = next((index[_norm_name(c)] for c in _PELVIS_CANDIDATES if _norm_name(c) in index),
                  int(np.flatnonzero(tree.parents < 0)[0]))
    src[_J["pelvis"]] = pelvis
    used.add(pelvis)
    for side, smpl_side in (("Left", "left"), ("Right", "right")):
        parent = pelvis
        for part in _NAMED_ORDER:
            required = not part.endswith("?")
            part = part.rstrip("?")
            names = _LEFT_CANDIDATES[part]
            if side == "Right":
                names = tuple(_right_name(c) for c in names)
            if part == "shoulder":
                parent = pelvis
            smpl = f"{smpl_side}_{part}"
            pick(smpl, names, parent, required)
            if src[_J[smpl]] >= 0:
                parent = int(src[_J[smpl]])
    pick("head", _HEAD_CANDIDATES, pelvis, True)
    if missing:
        raise InputError(source, "HIERARCHY", "cannot map BVH joints to SMPL-24: "
                         + "; ".join(missing))

    head, lsh, rsh = (int(src[_J[n]]) for n in ("head", "left_shoulder", "right_shoulder"))
    common = [j for j in tree.ancestors(head) if j in tree.ancestors(lsh)
              and j in tree.ancestors(rsh)]
    thorax = common[0]
    if thorax == pelvis or pelvis not in tree.ancestors(thorax):
        return src  # arms hang off the pelvis: no spine to map
    src[_J["spine3"]] = thorax

    def own_length(chain: list[int], start: int, end: int) -> list[int]:
        kept, last = [], start
        for j in chain:
            if distinct(j, last) and distinct(j, end):
                kept.append(j)
                last = j
        return kept

    spine = own_length(tree.path(pelvis, thorax), pelvis, thorax)
    if spine:
        src[_J["spine1"]] = spine[0]
    if len(spine) >= 2:
        src[_J["spine2"]] = spine[-1]
    neck = own_length(tree.path(thorax, head), thorax, head)
    if neck:
        src[_J["neck"]] = neck[0]
    for s, sh in (("left", lsh), ("right", rsh)):
        collar = own_length(tree.path(thorax, sh), thorax, sh)
        if collar:
            src[_J[f"{s}_collar"]] = collar[0]
    return src


_SMPL_CHILDREN = [[c for c in range(NUM_JOINTS) if _PARENTS[c] == j] for j in range(NUM_JOINTS)]


def _mapped_descendant(src: np.ndarray, c: int) -> int:
    """``c`` if mapped, else its first mapped descendant along a single-child chain; -1."""
    while src[c] < 0:
        kids = _SMPL_CHILDREN[c]
        if len(kids) != 1:
            return -1
        c = kids[0]
    return c


def _mapped_ancestor(src: np.ndarray, j: int) -> int:
    while src[j] < 0:
        j = int(_PARENTS[j])
    return j


def _chain_length(points: np.ndarray, src: np.ndarray) -> float:
    """Body height proxy: summed distances between consecutive *mapped* joints on
    ankle-knee-hip-pelvis (mean of both legs) and pelvis-spine-neck-head.

    Args:
        points: (24, 3) positions of the SMPL joints (or of their BVH matches).
    """
    def run(names: tuple[str, ...]) -> float:
        idx = [_J[n] for n in names if src[_J[n]] >= 0]
        return float(sum(np.linalg.norm(points[a] - points[b])
                         for a, b in itertools.pairwise(idx)))

    legs = [run((f"{s}_ankle", f"{s}_knee", f"{s}_hip", "pelvis")) for s in ("left", "right")]
    return 0.5 * sum(legs) + run(("pelvis", "spine1", "spine2", "spine3", "neck", "head"))


def _leg_length(points: np.ndarray) -> float:
    """Mean hip-knee-ankle length of both legs; points: (24, 3) SMPL-indexed positions."""
    return 0.5 * sum(float(np.linalg.norm(points[_J[f"{s}_hip"]] - points[_J[f"{s}_knee"]])
                           + np.linalg.norm(points[_J[f"{s}_knee"]] - points[_J[f"{s}_ankle"]]))
                     for s in ("left", "right"))


def _hip_mid(points: np.ndarray) -> np.ndarray:
    """(..., 3) midpoint of the hip joints of (..., 24, 3) SMPL-indexed positions."""
    return 0.5 * (points[..., _J["left_hip"], :] + points[..., _J["right_hip"], :])


_SCALE_BY = ("legs", "height")
_GROUND_PERCENTILE = 20.0  # of the per-frame lowest sole point, set to y = 0


_UNIT_CANDIDATES_M = (1.0, 0.01, 0.001, 0.0254, CMU_UNIT_M)


def _detect_unit_m(bvh_height_units: float, smpl_height_m: float) -> float:
    """The length unit (m, cm, mm, inch, CMU) that makes the BVH body closest in size to
    the SMPL body (ratio compared in log space)."""
    return min(_UNIT_CANDIDATES_M,
               key=lambda u: abs(math.log(bvh_height_units * u / smpl_height_m)))


def _retarget_rotations(src: np.ndarray, smpl_rest: np.ndarray, bvh_rest: np.ndarray,
                        bvh_pos: np.ndarray, bvh_rot: np.ndarray) -> np.ndarray:
    """Joint-to-world SMPL rotations whose bones point along the BVH bones.

    For a matched SMPL joint j (BVH joint s) and its sub-chains k to the next matched
    joints d_k (SMPL rest vector u_k = J_d - J_j; BVH rest vector w0_k and posed vector
    w_k(t) from s to d_k's match):
        A_j = align(A_parent u -> w0) A_parent   (rest-pose difference, fixed)
        C_j(t) = align(G_s(t) w0 -> w(t))  (rotations of BVH joints between s and d_k)
        R_j(t) = C_j(t) G_s(t) A_j
    ``align`` is the smallest rotation for one vector (so the twist about the bone is the
    BVH joint's) and Kabsch for several (pelvis, spine3). At the pelvis the vectors are
    centred first, so that the fit is to the triangle of hips and spine and does not depend
    on where each skeleton puts its root joint (CMU's root sits ~9 cm above its hip joints,
    SMPL's between them). Not at spine3: a CMU neck joint is nearly level with the
    shoulders, and that triangle would leave the thorax pitch ill-determined. Unmatched SMPL joints (e.g.
    spine2 or the collars of a CMU skeleton) keep their parent's rotation, so the sub-chain
    keeps its SMPL rest shape and its end lands on the BVH direction. A matched joint
    without matched descendants (feet, head, hands) takes ``G_s A_parent``.

    Args:
        src: (24,) BVH index per SMPL joint or -1.
        smpl_rest: (24, 3) SMPL rest joints.
        bvh_rest: (J, 3) BVH rest positions.
        bvh_pos: (F, J, 3) BVH posed positions.
        bvh_rot: (F, J, 3, 3) BVH joint-to-world rotations (relative to the rest pose).
    Returns:
        (F, 24, 3, 3) SMPL joint-to-world rotations.
    """
    n = bvh_pos.shape[0]
    out = np.empty((n, NUM_JOINTS, 3, 3))
    rest_align = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)).copy()
    tol = 1e-9 + 1e-6 * float(np.ptp(bvh_rest, axis=0).max())
    for j in range(NUM_JOINTS):
        p = int(_PARENTS[j])
        s = int(src[j])
        if s < 0:
            out[:, j] = out[:, p]
            rest_align[j] = rest_align[p]
            continue
        u, w0, w = [], [], []
        for c in _SMPL_CHILDREN[j]:
            d = _mapped_descendant(src, c)
            if d < 0 or np.linalg.norm(bvh_rest[src[d]] - bvh_rest[s]) < tol:
                continue
            u.append(smpl_rest[d] - smpl_rest[j])
            w0.append(bvh_rest[src[d]] - bvh_rest[s])
            w.append(bvh_pos[:, src[d]] - bvh_pos[:, s])
        g = bvh_rot[:, s]
        if j == 0 and len(u) >= 3:  # hips + spine triangle: independent of the root's place
            u_k = np.stack(u) - np.mean(u, axis=0)
            w0_k = np.stack(w0) - np.mean(w0, axis=0)
            w_k = np.stack(w, axis=1) - np.mean(w, axis=0)[:, None]
        elif u:
            u_k, w0_k = _unit(np.stack(u)), _unit(np.stack(w0))
            w_k = _unit(np.stack(w, axis=1))
        if len(u) == 1:  # continue the parent's rest alignment: twist stays consistent
            parent_align = rest_align[p] if p >= 0 else np.eye(3)
            rest_align[j] = _min_rotation(parent_align @ u_k[0], w0_k[0]) @ parent_align
        elif u:
            rest_align[j] = _kabsch(u_k, w0_k)
        if u:
            correction = _align(np.einsum("fab,kb->fka", g, w0_k), w_k)
            out[:, j] = correction @ g @ rest_align[j]
        else:
            rest_align[j] = rest_align[p]
            out[:, j] = g @ rest_align[p]
    return out


_BONE_SIGMA_M = 0.01  # bone-length misfit that weighs as much as one prior sigma of beta


def _fit_beta(model: BodyModel, src: np.ndarray, bvh_rest_m: np.ndarray,
              iterations: int = 10) -> np.ndarray:
    """Shape whose matched bone lengths best fit the BVH's, with a N(0, I) prior on beta.

    Bones are the segments between each matched SMPL joint and its nearest matched
    ancestor. Minimises ``sum(((l_e(beta) - L_e) / _BONE_SIGMA_M)^2) + |beta|^2`` by
    Gauss-Newton; ``rest_joints`` is affine in beta for an SMPL-format model, so its
    derivative is taken once by differences of unit betas.

    Args:
        bvh_rest_m: (J, 3) BVH rest positions in metres.
    Returns:
        (10,) beta.
    """
    base = model.rest_joints(np.zeros(NUM_BETAS))
    basis = np.stack([model.rest_joints(np.eye(NUM_BETAS)[k]) - base
                      for k in range(NUM_BETAS)], axis=-1)  # (24, 3, 10)
    edges = [(int(_mapped_ancestor(src, int(_PARENTS[j]))), j)
             for j in range(1, NUM_JOINTS) if src[j] >= 0]
    a_idx, b_idx = np.array([e[0] for e in edges]), np.array([e[1] for e in edges])
    target = np.linalg.norm(bvh_rest_m[src[b_idx]] - bvh_rest_m[src[a_idx]], axis=1)
    d_basis = basis[b_idx] - basis[a_idx]  # (E, 3, 10)
    beta = np.zeros(NUM_BETAS)
    for _ in range(iterations):
        vec = (base[b_idx] - base[a_idx]) + d_basis @ beta
        length = np.linalg.norm(vec, axis=1)
        jac = np.einsum("ea,eak->ek", vec / length[:, None], d_basis) / _BONE_SIGMA_M
        res = (length - target) / _BONE_SIGMA_M
        lhs = jac.T @ jac + np.eye(NUM_BETAS)
        beta = beta - np.linalg.solve(lhs, jac.T @ res + beta)
    return beta


_Z_UP_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
"""Rotation taking z-up coordinates to y-up ones: (x, y, z) -> (x, z, -y)."""


def retarget_bvh(path: str | os.PathLike, *, model: BodyModel | None = None,
                 fps: float | None = None, unit_m: float | None = None,
                 beta: np.ndarray | None = None, fit_beta: bool = False,
                 scale_by: str = "legs", ground: bool = True,
                 up_axis: str = "y") -> RetargetResult:
    """Retarget a BVH clip (CMU/MotionBuilder-style names) onto the SMPL-24 body model.

    Rotations: the SMPL bones are rotated to point along the matched BVH bones, frame by
    frame, with the twist about each bone taken from the BVH joint rotation
    (``_retarget_rotations``); the BVH rest pose may differ from the T-pose (e.g. arms
    down). Root: the midpoint of the SMPL hip joints follows the BVH hip midpoint times
    ``body_scale`` (hip joints, not the root joints, because skeletons put their root in
    different places: CMU's ``Hips`` is ~9 cm above its hip joints). ``body_scale`` is the
    SMPL over BVH leg length (hip-knee-ankle) by default, so that the scaled path matches
    the legs that walk it; ``scale_by="height"`` uses the ratio of summed lengths
    ankle-knee-hip-pelvis-spine-head instead (on CMU skeletons, whose torso is short, that
    stretches the path and lifts the body). Ground: with ``ground``, one vertical shift
    per clip puts the 20th percentile of the per-frame lowest sole point on y = 0 (for
    clips whose feet are down at least a fifth of the time).

    Args:
        path: the ``.bvh`` file. Its world must be y-up (or pass ``up_axis="z"``); facing
            direction and handedness follow from the skeleton.
        model: target body model; ``load_body_model("anny24")`` if None.
        fps: resample the result to this rate; the source rate if None. The reported
            error is computed at the source rate.
        unit_m: metres per BVH length unit; detected from the skeleton size if None
            (metre, cm, mm, inch or the CMU unit ``CMU_UNIT_M``).
        beta: (10,) body shape; zeros if None.
        fit_beta: fit the shape to the BVH bone lengths in metres instead (``_fit_beta``);
            exclusive with ``beta``. The error then measures what the shape space cannot
            absorb of the BVH skeleton's proportions.
        scale_by: ``"legs"`` or ``"height"``, see above.
        ground: put the soles on the floor (else the root height is the scaled BVH one).
        up_axis: ``"y"`` or ``"z"``, the BVH world's up axis.

    Raises:
        InputError: unreadable BVH, or required joints (pelvis, hips, knees, ankles,
            shoulders, elbows, wrists, head) without a match, naming them.
    """
    if up_axis not in ("y", "z"):
        raise ValueError(f"up_axis: expected 'y' or 'z', got {up_axis!r}")
    if scale_by not in _SCALE_BY:
        raise ValueError(f"scale_by: expected one of {_SCALE_BY}, got {scale_by!r}")
    if fit_beta and beta is not None:
        raise ValueError("pass either beta or fit_beta=True, not both")
    model = _default_model(model)
    beta = np.zeros(NUM_BETAS) if beta is None else np.asarray(beta, dtype=np.float64)
    bvh = read_bvh(path)
    if bvh.num_frames == 0:
        raise InputError(path, "MOTION", "no frames")
    tree = _bvh_tree(bvh)
    src = _map_joints(tree, path)
    mapped = src >= 0
    bvh_rest_mapped = np.zeros((NUM_JOINTS, 3))
    bvh_rest_mapped[mapped] = tree.rest[src[mapped]]
    if unit_m is None:
        unit_m = _detect_unit_m(_chain_length(bvh_rest_mapped, src),
                                _chain_length(model.rest_joints(beta), src))
        logger.info("%s: BVH unit detected as %.6g m", path, unit_m)
    if fit_beta:
        beta = _fit_beta(model, src, tree.rest * unit_m)
        logger.info("%s: fitted beta %s", path, np.array2string(beta, precision=2))
    smpl_rest = model.rest_joints(beta)
    if scale_by == "legs":
        body_scale = _leg_length(smpl_rest) / (_leg_length(bvh_rest_mapped) * unit_m)
    else:
        body_scale = (_chain_length(smpl_rest, src)
                      / (_chain_length(bvh_rest_mapped, src) * unit_m))

    pos, rot = bvh.forward_kinematics(scale=unit_m)
    rest = tree.rest * unit_m
    if up_axis == "z":
        m = _Z_UP_TO_Y_UP
        pos, rest = pos @ m.T, rest @ m.T
        rot = m @ rot @ m.T
    theta = _global_to_local(_retarget_rotations(src, smpl_rest, rest, pos, rot))
    posed = model.forward(theta, beta, np.zeros((len(theta), 3)), return_vertices=False)
    bvh_smpl = pos[:, np.where(mapped, src, 0)] * body_scale  # (F, 24, 3), garbage if unmapped
    trans = _hip_mid(bvh_smpl) - _hip_mid(posed.joints)
    ground_offset_m = 0.0
    if ground:
        soles = _soles(model, beta)
        lowest = (_posed_soles(soles, model, beta, posed.joint_transforms)[..., 1].min(axis=1)
                  + trans[:, 1])
        ground_offset_m = -float(np.percentile(lowest, _GROUND_PERCENTILE))
        trans[:, 1] += ground_offset_m
    native = Motion(theta, trans, 1.0 / bvh.frame_time_s, Path(path).stem, beta)

    rel_smpl = posed.joints - _hip_mid(posed.joints)[:, None]
    rel_bvh = bvh_smpl - _hip_mid(bvh_smpl)[:, None]
    per_joint = np.full(NUM_JOINTS, np.nan)
    per_joint[mapped] = np.linalg.norm(rel_smpl[:, mapped] - rel_bvh[:, mapped],
                                       axis=-1).mean(axis=0)
    scored = mapped.copy()
    scored[_J["pelvis"]] = False
    error_m = float(np.mean(per_joint[scored]))
    child = [j for j in np.flatnonzero(scored) if _mapped_ancestor(src, int(_PARENTS[j])) != 0]
    anc = [_mapped_ancestor(src, int(_PARENTS[j])) for j in child]
    child, anc = child + [_J["left_hip"]], anc + [_J["right_hip"]]
    bone_deg = float(np.degrees(np.mean(_angle_rad(
        posed.joints[:, child] - posed.joints[:, anc], bvh_smpl[:, child] - bvh_smpl[:, anc]))))
    names = tuple(tree.names[s] if s >= 0 else None for s in src)
    logger.info("%s: %d frames, %d/24 joints matched, scale %.3f (%s), mean joint error "
                "%.1f mm, bone angle error %.2f deg", path, bvh.num_frames, int(mapped.sum()),
                body_scale, scale_by, 1000 * error_m, bone_deg)
    motion = native if fps is None else native.resample(fps)
    return RetargetResult(motion, error_m, per_joint, names, float(unit_m), float(body_scale),
                          ground_offset_m, bone_deg)


def _angle_rad(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles between vectors (..., 3), radians (atan2 form: accurate near 0 and pi)."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


# --- AMASS ------------------------------------------------------------------------------

# AMASS stores SMPL-H/SMPL-X parameters in a z-up world. This module converts to the
# y-up SMPL canonical frame on load (and back on save): global orientation R0' = M R0 and
# trans' = M (J0 + trans) - J0 with M = _Z_UP_TO_Y_UP, which keeps every joint at
# M x_world provided J0 (the rest pelvis for ``beta``) is the same on both sides. J0 is
# taken from the project body model, so the conversion is exact for a motion saved by
# ``save_amass_npz`` and approximate (by the model's pelvis difference to SMPL-H's) for
# real AMASS files.
_POSE_WIDTHS = {72: 24, 156: 22, 162: 22, 165: 22}  # SMPL / SMPL-H / SMPL-X(-ish) body joints


def _pelvis_rest(model: BodyModel, beta: np.ndarray | None) -> np.ndarray:
    return model.rest_joints(np.zeros(NUM_BETAS) if beta is None else beta)[0]


def load_amass_npz(path: str | os.PathLike, *, model: BodyModel | None = None) -> Motion:
    """Read an AMASS-style ``.npz`` into a y-up ``Motion`` (conversion: see module code).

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
    m = _Z_UP_TO_Y_UP
    theta[:, 0] = Rotation.from_matrix(m @ Rotation.from_rotvec(theta[:, 0]).as_matrix()
                                       ).as_rotvec()
    j0 = _pelvis_rest(_default_model(model), beta)
    trans_y = (j0 + trans) @ m.T - j0
    return Motion(theta, trans_y, float(fps.reshape(-1)[0]), p.stem, beta)


def save_amass_npz(path: str | os.PathLike, motion: Motion, *,
                   model: BodyModel | None = None) -> None:
    """Write ``motion`` as an AMASS-style ``.npz`` (z-up world, SMPL 72-column ``poses``),
    atomically. Keys: ``poses`` (T, 72), ``trans`` (T, 3), ``mocap_framerate``,
    ``gender`` ("neutral") and ``betas`` (10,) when the clip has one."""
    m = _Z_UP_TO_Y_UP
    theta = motion.theta.copy()
    theta[:, 0] = Rotation.from_matrix(m.T @ Rotation.from_rotvec(theta[:, 0]).as_matrix()
                                       ).as_rotvec()
    j0 = _pelvis_rest(_default_model(model), motion.beta)
    trans = (j0 + motion.trans) @ m - j0
    arrays = {"poses": theta.reshape(-1, 3 * NUM_JOINTS), "trans": trans,
              "mocap_framerate": np.float64(motion.fps), "gender": np.str_("neutral")}
    if motion.beta is not None:
        arrays["betas"] = motion.beta
    atomic_savez(path, **arrays)


def retarget_bvh_folder(folder, model: BodyModel | None = None, fps: float = 30.0) -> list:
    """Every ``*.bvh`` in ``folder`` (sorted by name), retargeted to ``model`` at ``fps``."""
    from pathlib import Path

    return [retarget_bvh(p, model=model, fps=fps).motion
            for p in sorted(Path(folder).glob("*.bvh"))]
