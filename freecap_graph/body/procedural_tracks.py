"""Joint-angle tracks of the procedural motions: gait curves and keyframed in-place actions.

Angles are in degrees and anatomical (see ``Tracks``); ``tracks_to_local`` turns them into
SMPL-24 local rotations in the canonical frame of ``freecap_graph.body.motion``. Placing
the posed body on the ground is ``freecap_graph.body.procedural``'s job.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from freecap_graph.body.motion import SMPL_INDEX
from freecap_graph.core.skeleton import NUM_JOINTS

GRAVITY_MPS2 = 9.81

_DEG = math.pi / 180.0
_ARMS_DOWN_DEG = 72.0  # shoulder adduction from the T-pose for "arms hanging at the sides"


def axis_rotation(axis: str, angle_rad: np.ndarray) -> np.ndarray:
    """(T, 3, 3) right-handed rotations about ``"x"``, ``"y"`` or ``"z"`` by ``angle_rad`` (T,)."""
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    i, k = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    out = np.zeros(a.shape + (3, 3))
    out[..., "xyz".index(axis), "xyz".index(axis)] = 1.0
    out[..., i, i], out[..., k, k] = c, c
    out[..., i, k], out[..., k, i] = -s, s
    return out


@dataclass(frozen=True)
class Tracks:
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


def _zeros_tracks(n: int, **over: np.ndarray) -> Tracks:
    base = {f: np.zeros(n) for f in Tracks.__dataclass_fields__}
    base["arm_down_l"] = np.full(n, _ARMS_DOWN_DEG)
    base["arm_down_r"] = np.full(n, _ARMS_DOWN_DEG)
    base["elbow_l"] = np.full(n, 10.0)
    base["elbow_r"] = np.full(n, 10.0)
    base.update({k: np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)).copy()
                 for k, v in over.items()})
    return Tracks(**base)


def tracks_to_local(tr: Tracks) -> np.ndarray:
    """(T, 24, 3, 3) local joint rotations (joint 0 without heading) from angle tracks.

    SMPL axes at rest: hip/knee/ankle flexion is about x (hip flexion and dorsiflexion are
    negative x, knee flexion positive x), spine flexion is +x, the left arm lies along +x
    (adduction = -z), the right arm along -x (adduction = +z), left elbow flexion is -y and
    right elbow flexion +y for the hanging arm.
    """
    n = len(tr.hip_l)
    rot = np.broadcast_to(np.eye(3), (n, NUM_JOINTS, 3, 3)).copy()
    d = _DEG
    rot[:, 0] = (axis_rotation("z", tr.root_roll * d) @ axis_rotation("x", tr.root_pitch * d)
                 @ axis_rotation("y", tr.root_yaw * d))
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        hip, knee, ankle = (getattr(tr, f"{k}_{side}") for k in ("hip", "knee", "ankle"))
        abd = getattr(tr, f"hip_abd_{side}")
        s = "left" if side == "l" else "right"
        rot[:, SMPL_INDEX[f"{s}_hip"]] = (axis_rotation("z", sgn * abd * d)
                                          @ axis_rotation("x", -hip * d))
        rot[:, SMPL_INDEX[f"{s}_knee"]] = axis_rotation("x", knee * d)
        rot[:, SMPL_INDEX[f"{s}_ankle"]] = axis_rotation("x", -ankle * d)
        rot[:, SMPL_INDEX[f"{s}_foot"]] = axis_rotation("x", -getattr(tr, f"toe_{side}") * d)
        down = getattr(tr, f"arm_down_{side}")
        flex = getattr(tr, f"shoulder_{side}")
        rot[:, SMPL_INDEX[f"{s}_shoulder"]] = (axis_rotation("x", -flex * d)
                                               @ axis_rotation("z", -sgn * down * d))
        elbow = axis_rotation("y", -sgn * getattr(tr, f"elbow_{side}") * d)
        if side == "r":
            elbow = axis_rotation("z", -tr.elbow_up_r * d) @ elbow
        rot[:, SMPL_INDEX[f"{s}_elbow"]] = elbow
    for j in ("spine1", "spine2", "spine3"):
        rot[:, SMPL_INDEX[j]] = (axis_rotation("z", tr.trunk_roll * d / 3)
                                 @ axis_rotation("y", tr.trunk_yaw * d / 3)
                                 @ axis_rotation("x", tr.trunk * d / 3))
    rot[:, SMPL_INDEX["neck"]] = (axis_rotation("y", tr.neck_yaw * d)
                                  @ axis_rotation("x", tr.neck * d))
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
class Jitter:
    """Per-seed variation: multiplicative factors near 1 and a phase in cycles."""

    amp: float
    freq: float
    speed: float
    phase: float
    side: float  # +1 or -1 (turn direction, waving hand timing)
    extra: float  # one more factor near 1 (turn radius, jump height)


RUN_DUTY = 0.38  # stance fraction of a running stride per foot (flight between stances)
WALK_DUTY = 0.60  # walking: toe-off at ~60 % of the stride (double support twice)


@dataclass(frozen=True)
class Gait:
    """A locomotion pattern: stride frequency (Hz), speed (m/s), heading rate (rad/s)."""

    freq_hz: float
    speed_mps: float
    yaw_rate_rps: float
    run: bool


def gait_tracks(t: np.ndarray, g: Gait, jit: Jitter, leg_m: float, hip_gain: float
                ) -> tuple[Tracks, np.ndarray]:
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
        hip_c, hip_peak, duty = 15.0, 1.0, RUN_DUTY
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


def inplace_tracks(kind: str, t: np.ndarray, jit: Jitter, speed_scale: float
                   ) -> tuple[Tracks, np.ndarray]:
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
