"""Procedural body motions: synthetic, deterministic clips of eight kinds of motion.

The joint angles come from ``freecap_graph.body.procedural_tracks``; this module poses
them with a body model and puts the body on the ground so that planted feet do not slide
(see ``procedural_motion``). Frame conventions: ``freecap_graph.body.motion``.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.body.motion import NUM_BETAS, Motion, default_body_model
from freecap_graph.body.procedural_tracks import (
    GRAVITY_MPS2,
    RUN_DUTY,
    WALK_DUTY,
    Gait,
    Jitter,
    Tracks,
    axis_rotation,
    gait_tracks,
    inplace_tracks,
    tracks_to_local,
)
from freecap_graph.body.soles import Soles, posed_soles, sole_points
from freecap_graph.core.skeleton import NUM_JOINTS

if TYPE_CHECKING:
    from freecap_graph.body.model import BodyModel

logger = logging.getLogger(__name__)

PROCEDURAL_KINDS = ("idle", "walk", "run", "turn", "wave", "jump", "sit_stand", "crouch")


def _jitter(kind: str, seed: int) -> Jitter:
    rng = np.random.default_rng([int(seed), PROCEDURAL_KINDS.index(kind)])
    a, f, s, e = rng.uniform(-1.0, 1.0, size=4)
    return Jitter(amp=1 + 0.10 * a, freq=1 + 0.06 * f, speed=1 + 0.06 * s,
                  phase=float(rng.uniform()), side=1.0 if rng.uniform() < 0.5 else -1.0,
                  extra=1 + 0.15 * e)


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


def _locomotion_tracks(t: np.ndarray, g: Gait, jit: Jitter, leg_m: float, hip_gain: float
                       ) -> tuple[Tracks, np.ndarray, np.ndarray, np.ndarray]:
    """Gait tracks, heading (T,) rad, ballistic lift (T,) m (running float phases) and
    stance (T, 2) bool per foot (toe-off at ``WALK_DUTY`` / ``RUN_DUTY`` of the stride)."""
    tracks, u_l = gait_tracks(t, g, jit, leg_m, hip_gain)
    duty = RUN_DUTY if g.run else WALK_DUTY
    phases = np.stack([u_l, (u_l + 0.5) % 1.0], axis=1)
    lift = np.zeros(len(t))
    if g.run:  # float phases: both feet off the ground between the stances
        float_s = (0.5 - duty) / g.freq_hz
        for u in phases.T:
            tau = ((u - duty) % 1.0) / g.freq_hz
            lift += np.where(tau < float_s, 0.5 * GRAVITY_MPS2 * tau * (float_s - tau), 0.0)
    return tracks, g.yaw_rate_rps * t, lift, phases < duty


def _place(tracks: Tracks, heading: np.ndarray, lift: np.ndarray, stance: np.ndarray,
           model: BodyModel, beta: np.ndarray, soles: Soles, locomotion: bool = True
           ) -> tuple[np.ndarray, np.ndarray]:
    """Pose the tracks and put the body on the ground (see ``procedural_motion``).

    ``stance`` (T, 2) bool marks the feet that may carry the body (``_planted_root_xz``);
    ``locomotion`` keeps the travel velocity through flight phases.

    Returns:
        theta (T, 24, 3) axis-angle, trans (T, 3) metres.
    """
    n = len(heading)
    rot = tracks_to_local(tracks)
    rot[:, 0] = axis_rotation("y", heading) @ rot[:, 0]
    theta = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec().reshape(n, NUM_JOINTS, 3)
    posed = model.forward(theta, beta, np.zeros((n, 3)), return_vertices=False)
    j0 = model.rest_joints(beta)[0]
    sole = posed_soles(soles, model, beta, posed.joint_transforms)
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
    model = default_body_model(model)
    beta = np.zeros(NUM_BETAS) if beta is None else np.asarray(beta, dtype=np.float64)
    soles = sole_points(model, beta)
    n = round(duration_s * fps) + 1
    t = np.arange(n) / fps
    jit = _jitter(kind, seed)

    if kind in ("walk", "run", "turn"):
        run = kind == "run"
        speed = (3.0 if run else 1.3) * speed_scale * jit.speed
        freq = (1.4 if run else 0.9) * math.sqrt(speed_scale) * jit.freq
        yaw_rate = jit.side * speed / (2.2 * jit.extra) if kind == "turn" else 0.0
        gait = Gait(freq, speed, yaw_rate, run)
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
        tracks, lift = inplace_tracks(kind, t, jit, speed_scale)
        grounded = np.repeat((lift <= 0)[:, None], 2, axis=1)  # both feet, except in flight
        theta, trans = _place(tracks, np.zeros(n), lift, grounded, model, beta, soles,
                              locomotion=False)
    logger.debug("procedural %s: %d frames at %.3g fps, seed %d", kind, n, fps, seed)
    return Motion(theta, trans, fps, f"{kind}_s{seed}", beta)
