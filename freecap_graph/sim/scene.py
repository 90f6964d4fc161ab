"""People, their motions and non-colliding trajectories on the ground plane ``z = 0``.

A person's motion comes from ``freecap_graph.body.motion`` in the body model's canonical
frame (y up). It is placed in the z-up world with a time-varying heading: the canonical
root rotation is composed as ``Rz(psi(t)) @ R_yup_to_zup @ R_root(t)`` and the canonical
pelvis displacement of each step is turned by the same ``psi(t)``. Walkers steer (a slow
random wander, a pull back into the area and a push away from people already placed);
whole candidate trajectories are drawn in batches and the first one that keeps the
minimum separation from everyone placed before is kept.

Also here, shared by every stage: the per-component random streams, the AR(1) process,
event windows and small quaternion helpers (numpy, xyzw order).
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from freecap_graph.io.errors import InputError
from freecap_graph.sim.params import ClutterParams, PeopleParams, SceneParams
from freecap_graph.sim.posing import Poser

logger = logging.getLogger(__name__)

#: Rotation taking the body model's canonical frame (y up, z forward) to the world (z up).
R_YUP_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

_STATIONARY_SPEED_M_PER_S = 0.15
_AVOID_RADIUS_M = 3.0
_AVOID_GAIN_RAD_PER_S = np.deg2rad(120.0)
_BOUNDARY_GAIN_PER_S = 2.5  # heading error (rad) -> turn rate (rad/s) outside the area
_MAX_TURN_RATE_RAD_PER_S = np.deg2rad(150.0)
_AREA_MARGIN_M = 1.0
_BATCH = 64
_LONG_SESSION_S = 120.0  # longer sessions place each walk in segments of _SEGMENT_S
_SEGMENT_S = 10.0
_SEGMENT_ATTEMPTS = 128  # candidates for a continuing segment before backing up one
_MAX_BACKTRACKS = 50


# --- random streams and processes -------------------------------------------------------

def rng_stream(seed: int, *key: str | int) -> np.random.Generator:
    """An independent generator for one component, e.g. ``rng_stream(seed, "lidar", 3)``.

    Streams are keyed by name (crc32 of strings), so adding a component does not shift the
    numbers any other component draws.
    """
    words = [int(seed) & 0xFFFFFFFF]
    for k in key:
        words.append(zlib.crc32(k.encode()) if isinstance(k, str) else int(k) & 0xFFFFFFFF)
    return np.random.default_rng(words)


def ar1(rng: np.random.Generator, num: int, shape: tuple[int, ...], dt_s: float,
        corr_time_s: float) -> np.ndarray:
    """Stationary unit-variance AR(1) samples along axis 0.

    ``x[t] = phi x[t-1] + sqrt(1 - phi^2) w[t]`` with ``phi = exp(-dt/corr_time)``; the
    autocorrelation at lag ``tau`` is ``exp(-tau / corr_time_s)``.

    Returns:
        (num, *shape) float64.
    """
    phi = float(np.exp(-dt_s / corr_time_s))
    w = rng.standard_normal((num,) + tuple(shape))
    if num == 0:
        return w
    w[1:] *= np.sqrt(1.0 - phi * phi)
    return lfilter([1.0], [1.0, -phi], w, axis=0)


def event_windows(rng: np.random.Generator, num: int, dt_s: float, rate_per_s: np.ndarray | float,
                  duration_min_s: float, duration_max_s: float) -> list[tuple[int, int]]:
    """Random events (Poisson starts, uniform durations) as ``[start, end)`` frame ranges.

    ``rate_per_s`` may vary per frame ((num,) array).
    """
    rate = np.broadcast_to(np.asarray(rate_per_s, dtype=np.float64), (num,))
    starts = np.flatnonzero(rng.random(num) < rate * dt_s)
    dur = rng.uniform(duration_min_s, duration_max_s, size=len(starts))
    return [(int(s), int(min(num, s + max(1, round(d / dt_s))))) for s, d in zip(starts, dur)]


def smooth_window(n: int, ramp: int) -> np.ndarray:
    """(n,) window rising from 0 to 1 over ``ramp`` samples and falling back at the end."""
    w = np.ones(n)
    r = min(ramp, n // 2)
    if r > 0:
        up = 0.5 - 0.5 * np.cos(np.pi * (np.arange(r) + 1) / (r + 1))
        w[:r] = up
        w[n - r:] = up[::-1]
    return w


# --- rotations --------------------------------------------------------------------------

def rotvec_to_quat(rv: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle -> (..., 4) unit quaternions (x, y, z, w)."""
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half) / angle, with its Taylor series near zero
    k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0),
                 0.5 - angle * angle / 48.0)
    return np.concatenate([rv * k, np.cos(half)], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (x, y, z, w) -> (..., 3) axis-angle with angle in [0, pi]."""
    q = np.where(q[..., 3:] < 0, -q, q)
    s = np.linalg.norm(q[..., :3], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., 3:])
    k = np.where(s > 1e-8, angle / np.where(s > 1e-8, s, 1.0), 2.0 / q[..., 3:])
    return q[..., :3] * k


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) (x, y, z, w) quaternions: the rotation ``a`` after
    ``b`` is applied first, i.e. ``R(a) @ R(b)``."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def quat_mean(q: np.ndarray) -> np.ndarray:
    """Mean rotation along axis 0 of (F, ..., 4) quaternions (Markley's eigenvector)."""
    M = np.einsum("f...a,f...b->...ab", q, q)
    return np.linalg.eigh(M)[1][..., -1]


def slerp_rotvec(times_s: np.ndarray, rotvec: np.ndarray, query_s: np.ndarray) -> np.ndarray:
    """Spherical interpolation of axis-angle rotations sampled on a time grid.

    Args:
        times_s: (T,) increasing sample times.
        rotvec: (T, ..., 3) axis-angle.
        query_s: (Q,) query times, clamped to the grid.
    Returns:
        (Q, ..., 3) axis-angle.
    """
    q = rotvec_to_quat(rotvec)
    i, a = _bracket(times_s, query_s)
    q0, q1 = q[i], q[i + 1]
    a = a.reshape((-1,) + (1,) * (q.ndim - 1))
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # the shorter way round
    omega = np.arccos(np.clip(np.abs(dot), 0.0, 1.0))
    so = np.sin(omega)
    small = so < 1e-8
    so = np.where(small, 1.0, so)
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * omega) / so)
    w1 = np.where(small, a, np.sin(a * omega) / so)
    out = w0 * q0 + w1 * q1
    return quat_to_rotvec(out / np.linalg.norm(out, axis=-1, keepdims=True))


def lerp(times_s: np.ndarray, values: np.ndarray, query_s: np.ndarray) -> np.ndarray:
    """Linear interpolation of (T, ...) samples at (Q,) times (clamped to the grid)."""
    i, a = _bracket(times_s, query_s)
    a = a.reshape((-1,) + (1,) * (values.ndim - 1))
    return (1.0 - a) * values[i] + a * values[i + 1]


def _bracket(times_s: np.ndarray, query_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if len(times_s) < 2:
        raise ValueError("need at least two samples to interpolate")
    q = np.clip(np.asarray(query_s, dtype=np.float64), times_s[0], times_s[-1])
    i = np.clip(np.searchsorted(times_s, q, side="right") - 1, 0, len(times_s) - 2)
    a = (q - times_s[i]) / (times_s[i + 1] - times_s[i])
    return i, np.clip(a, 0.0, 1.0)


def rot_z(angle_rad: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about world z."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


# --- scene data -------------------------------------------------------------------------

@dataclass(frozen=True)
class ScenePerson:
    """One simulated person on the motion grid (times on the LiDAR clock).

    Attributes:
        person_id: ground-truth id.
        motion_name: e.g. ``walk`` or a BVH file stem.
        group: index of the sync group, -1 if none.
        speed_scale: unitless multiplier given to the motion generator.
        beta: (10,) shape.
        times_s: (T,) motion grid.
        theta_w: (T, 24, 3) axis-angle; joint 0 is the global orientation in the world.
        trans_w: (T, 3) model translation in the world, metres: ``forward(theta_w, beta,
            trans_w)`` gives world-frame joints and vertices.
        pelvis_w: (T, 3) pelvis joint in the world, metres.
    """

    person_id: int
    motion_name: str
    group: int
    speed_scale: float
    beta: np.ndarray
    times_s: np.ndarray
    theta_w: np.ndarray
    trans_w: np.ndarray
    pelvis_w: np.ndarray

    def sample(self, query_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(theta (Q, 24, 3), trans (Q, 3)) at arbitrary times: slerp and lerp."""
        return (slerp_rotvec(self.times_s, self.theta_w, query_s),
                lerp(self.times_s, self.trans_w, query_s))

    def pelvis_at(self, query_s: np.ndarray) -> np.ndarray:
        """(Q, 3) pelvis positions."""
        return lerp(self.times_s, self.pelvis_w, query_s)


@dataclass(frozen=True)
class ClutterObject:
    """A static vertical cylinder standing on the ground (pole, bin, bush).

    Attributes:
        center_xy_m: (2,) axis position.
        radius_m, height_m: size.
    """

    center_xy_m: np.ndarray
    radius_m: float
    height_m: float

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (V, 3) world, faces (F, 3)) of a closed 16-sided cylinder."""
        import trimesh

        m = trimesh.creation.cylinder(radius=self.radius_m, height=self.height_m, sections=16)
        v = np.asarray(m.vertices) + np.array([*self.center_xy_m, self.height_m / 2.0])
        return v, np.asarray(m.faces, np.int64)


@dataclass(frozen=True)
class Scene:
    """Everything that moves or stands in the simulated world.

    Attributes:
        people: the people, ordered by id.
        clutter: static objects.
        times_s: (T,) the motion grid shared by all people.
    """

    people: tuple[ScenePerson, ...]
    clutter: tuple[ClutterObject, ...]
    times_s: np.ndarray

    def pelvis_xy(self) -> np.ndarray:
        """(P, T, 2) horizontal pelvis positions on the grid."""
        return np.stack([p.pelvis_w[:, :2] for p in self.people])


class PlacementError(InputError):
    """The people do not fit into the area with the requested separation."""


# --- building ---------------------------------------------------------------------------

@dataclass(frozen=True)
class _Plan:
    """What one placement slot (a single person or a sync group) performs."""

    name: str
    motion: object  # freecap_graph.body.motion.Motion, canonical frame, on the grid
    betas: tuple[np.ndarray, ...]  # one per member
    spacing_m: float
    group: int
    speed_scale: float


def build_scene(params: SceneParams, seed: int, model, motions: Sequence = ()) -> Scene:
    """Generate motions, shapes and non-colliding world trajectories for every person.

    Args:
        params: scene parameters.
        seed: master seed.
        model: body model (``load_body_model("anny24")``).
        motions: optional motions (``freecap_graph.body.motion.Motion``, e.g. retargeted
            BVH clips) handed out in turn to the people outside sync groups; without any,
            people get procedural motions of ``people.motion_kinds``.
    Raises:
        PlacementError: no valid trajectory for someone after ``placement_attempts`` tries.
    """
    from freecap_graph.body.procedural import procedural_motion

    pp = params.people
    rate = pp.motion_rate_hz
    duration = params.duration_s + 1.0  # margin for camera clocks and interpolation
    num_t = round(duration * rate) + 1
    times = np.arange(num_t) / rate
    rng = rng_stream(seed, "scene", "plan")

    def beta() -> np.ndarray:
        return rng.normal(0.0, pp.beta_sigma, 10)

    plans: list[_Plan] = []
    for g, grp in enumerate(pp.sync_groups):
        s = float(rng.uniform(pp.speed_scale_min, pp.speed_scale_max))
        betas = tuple(beta() for _ in range(grp.count))
        m = procedural_motion(grp.kind, duration, rate, int(rng.integers(2**31)), s,
                              model=model, beta=betas[0])
        plans.append(_Plan(grp.kind, m, betas, grp.spacing_m, g, s))
    for i in range(pp.count - sum(g.count for g in pp.sync_groups)):
        s = float(rng.uniform(pp.speed_scale_min, pp.speed_scale_max))
        b = beta()
        if motions:
            m = motions[i % len(motions)]
            plans.append(_Plan(m.name, _fit_motion(m, num_t, rate), (b,), 0.0, -1, 1.0))
        else:
            kind = pp.motion_kinds[int(rng.integers(len(pp.motion_kinds)))]
            m = procedural_motion(kind, duration, rate, int(rng.integers(2**31)), s,
                                  model=model, beta=b)
            plans.append(_Plan(kind, m, (b,), 0.0, -1, s))
    # Place groups and walkers first: they need the most room.
    order = sorted(range(len(plans)), key=lambda k: (-len(plans[k].betas),
                                                     -_mean_speed(plans[k].motion, rate), k))
    if duration > _LONG_SESSION_S:
        # Long sessions: people who stay put go first, as fixed obstacles the walkers steer
        # around (no walker's minutes-long path would leave a free spot for them).
        order.sort(key=lambda k: _mean_speed(plans[k].motion, rate) > _STATIONARY_SPEED_M_PER_S)
    clutter = _place_clutter(params.clutter, pp, rng_stream(seed, "scene", "clutter"))
    placed_xy: list[np.ndarray] = []  # (T, 2) per placed person
    people: list[ScenePerson] = []
    for k in order:
        plan = plans[k]
        paths = _place(plan, model, times, pp, clutter, placed_xy,
                       rng_stream(seed, "scene", "place", k), params.source or "<params>")
        for b, (theta_w, trans_w, pelvis_w) in zip(plan.betas, paths):
            people.append(ScenePerson(len(people), plan.name, plan.group, plan.speed_scale, b,
                                      times, theta_w, trans_w, pelvis_w))
            placed_xy.append(pelvis_w[:, :2])
    return Scene(tuple(people), tuple(clutter), times)


def _fit_motion(motion, num_t: int, rate_hz: float):
    """Resample a given motion to the grid; hold its last frame if it is too short."""
    from freecap_graph.body.motion import Motion

    m = motion.resample(rate_hz) if abs(motion.fps - rate_hz) > 1e-9 else motion
    theta, trans = np.asarray(m.theta, float), np.asarray(m.trans, float)
    if len(theta) < num_t:
        logger.warning("motion %s lasts %.1f s, shorter than the session; holding its last "
                       "frame", m.name, len(theta) / rate_hz)
        pad = num_t - len(theta)
        theta = np.concatenate([theta, np.repeat(theta[-1:], pad, 0)])
        trans = np.concatenate([trans, np.repeat(trans[-1:], pad, 0)])
    return Motion(theta[:num_t], trans[:num_t], rate_hz, m.name, m.beta)


def _mean_speed(motion, rate_hz: float) -> float:
    d = np.diff(np.asarray(motion.trans)[:, [0, 2]], axis=0)
    return float(np.linalg.norm(d, axis=1).mean() * rate_hz) if len(d) else 0.0


def _place_clutter(cp: ClutterParams, pp: PeopleParams, rng: np.random.Generator
                   ) -> list[ClutterObject]:
    out: list[ClutterObject] = []
    c, s = np.asarray(pp.area_center_m), np.asarray(pp.area_size_m)
    for _ in range(cp.count):
        for _try in range(200):
            xy = c + rng.uniform(-0.5, 0.5, 2) * s
            r = float(rng.uniform(cp.radius_min_m, cp.radius_max_m))
            h = float(rng.uniform(cp.height_min_m, cp.height_max_m))
            if np.linalg.norm(xy) < pp.lidar_clearance_m + r:
                continue
            if all(np.linalg.norm(xy - o.center_xy_m) > r + o.radius_m + 1.0 for o in out):
                out.append(ClutterObject(xy, r, h))
                break
    return out


def _place(plan: _Plan, model, times: np.ndarray, pp: PeopleParams,
           clutter: list[ClutterObject], placed_xy: list[np.ndarray],
           rng: np.random.Generator, source: str
           ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """World (theta_w, trans_w, pelvis_w) for each member of ``plan``."""
    theta_c = np.asarray(plan.motion.theta, float)
    trans_c = np.asarray(plan.motion.trans, float)
    dt = 1.0 / pp.motion_rate_hz
    betas = plan.betas
    rest = [np.asarray(model.rest_joints(b), float) for b in betas]
    pelvis_c = trans_c + rest[0][0]  # canonical pelvis of the first member (offsets below)
    step = np.diff(pelvis_c, axis=0) @ R_YUP_TO_ZUP.T  # (T-1, 3): unrotated world steps
    step_xy = step[:, :2]
    speed = float(np.linalg.norm(step_xy, axis=1).mean() / dt) if len(step_xy) else 0.0
    moving = speed > _STATIONARY_SPEED_M_PER_S
    # Member offsets along the group's row (canonical x = the person's left side).
    n = len(betas)
    lateral = (np.arange(n) - (n - 1) / 2.0) * plan.spacing_m
    offsets = np.stack([lateral, np.zeros(n)], 1)  # in the heading frame, world x/y

    placed = np.stack(placed_xy, 1) if placed_xy else np.zeros((len(times), 0, 2))
    statics = np.array([[*o.center_xy_m, o.radius_m] for o in clutter]).reshape(-1, 3)
    fixed = np.concatenate([statics[:, :2], np.zeros((1, 2))])  # clutter and the mast
    steer_around = np.concatenate([placed, np.broadcast_to(fixed, (len(times),) + fixed.shape)],
                                  axis=1)
    c, half = np.asarray(pp.area_center_m), np.asarray(pp.area_size_m) / 2.0
    stride = max(1, round(pp.motion_rate_hz / 10.0))  # steer on a ~10 Hz grid

    def candidates(p0, psi0, steps_xy, around):
        """(psi (n, k), members_xy (n, k, M, 2)) of k walkers from p0/psi0 over n-1 steps."""
        k, n_t = len(p0), len(steps_xy) + 1
        if moving:
            wander = pp.turn_rate_sigma_deg_per_s * np.pi / 180.0 * ar1(
                rng, n_t, (k,), dt, pp.turn_rate_corr_time_s)
            # Steer on the coarse grid (the controller is slow), then turn every step.
            n_c = (len(steps_xy) + stride - 1) // stride
            coarse = np.add.reduceat(steps_xy, np.arange(0, len(steps_xy), stride), axis=0)
            _, psi_c = _steer(p0, psi0, coarse, wander[::stride][:n_c + 1], dt * stride,
                              around[::stride], c, half)
            t_c = np.arange(len(psi_c)) * stride
            psi = np.stack([np.interp(np.arange(n_t), t_c, psi_c[:, i]) for i in range(k)],
                           axis=1)
            cs, sn = np.cos(psi[:-1]), np.sin(psi[:-1])  # (n-1, k)
            steps = np.stack([cs * steps_xy[:, :1] - sn * steps_xy[:, 1:],
                              sn * steps_xy[:, :1] + cs * steps_xy[:, 1:]], axis=-1)
            centre_xy = p0[None] + np.concatenate([np.zeros((1, k, 2)),
                                                   np.cumsum(steps, axis=0)])
        else:
            psi = np.repeat(psi0[None], n_t, 0)
            rot = rot_z(psi0)[:, :2, :2]  # (k, 2, 2)
            rel = np.concatenate([np.zeros((1, 2)), np.cumsum(steps_xy, 0)])  # (n, 2)
            centre_xy = p0[None] + np.einsum("kab,tb->tka", rot, rel)
        rot_t = rot_z(psi)[..., :2, :2]  # (n, k, 2, 2)
        return psi, centre_xy[:, :, None] + np.einsum("tkab,mb->tkma", rot_t, offsets)

    def search(lo, hi, start, attempts):
        """A valid (psi (n,), members_xy (n, M, 2)) over times lo..hi, or None.
        ``start``: (p0 (2,), psi0) to continue from, or None for a random start."""
        tries = 0
        while tries < attempts:
            k = min(_BATCH, attempts - tries)
            tries += k
            if start is None:
                p0 = c + rng.uniform(-1.0, 1.0, (k, 2)) * np.maximum(half - _AREA_MARGIN_M, 0.1)
                psi0 = rng.uniform(-np.pi, np.pi, k)
            else:
                p0, psi0 = np.tile(start[0], (k, 1)), np.full(k, start[1])
            psi, members_xy = candidates(p0, psi0, step_xy[lo:hi], steer_around[lo:hi + 1])
            ok = _valid(members_xy, placed[lo:hi + 1], statics, pp, c, half)
            if np.any(ok):
                i = int(np.flatnonzero(ok)[0])
                return psi[:, i], members_xy[:, i]
        return None

    seg = round(_SEGMENT_S / dt)
    if len(times) * dt <= _LONG_SESSION_S or not moving:
        found = search(0, len(times) - 1, None, pp.placement_attempts)
    else:
        # Long sessions: no whole path avoids everyone for minutes, so the walk is placed in
        # segments, each continuing from the end of the one before (random start, heading
        # and turns re-drawn per segment until that segment keeps every separation).
        # A segment with no valid continuation (a walker cornered at speed) sends the search
        # back one segment, at most ``_MAX_BACKTRACKS`` times per walk.
        bounds = [(lo, min(lo + seg, len(times) - 1)) for lo in range(0, len(times) - 1, seg)]
        parts: list[tuple[np.ndarray, np.ndarray]] = []
        backtracks, found = 0, None
        while len(parts) < len(bounds):
            lo, hi = bounds[len(parts)]
            start = None
            if parts:
                start = (parts[-1][1][-1].mean(axis=0), float(parts[-1][0][-1]))  # row centre
            got = search(lo, hi, start, _SEGMENT_ATTEMPTS if parts else pp.placement_attempts)
            if got is not None:
                parts.append(got)
            elif parts and backtracks < _MAX_BACKTRACKS:
                backtracks += 1
                parts.pop()
            else:
                break
        if len(parts) == len(bounds):
            found = (np.concatenate([parts[0][0]] + [p[0][1:] for p in parts[1:]]),
                     np.concatenate([parts[0][1]] + [p[1][1:] for p in parts[1:]]))
    if found is not None:
        psi_i, mem_i = found
        return [_world_motion(theta_c, trans_c, rest[m], psi_i, mem_i[:, m], model, betas[m])
                for m in range(n)]
    raise PlacementError(source, "people.count",
                         f"could not place person/group {plan.name!r} without "
                         f"collisions after {pp.placement_attempts} tries; enlarge "
                         f"people.area_size_m, lower people.count or "
                         f"people.min_separation_m")


def _steer(p0: np.ndarray, psi0: np.ndarray, step_xy: np.ndarray, wander: np.ndarray,
           dt: float, obstacles: np.ndarray, c: np.ndarray, half: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Integrate K candidate walker paths.

    Args:
        p0: (K, 2) start; psi0: (K,) heading; step_xy: (T-1, 2) unrotated motion steps;
        wander: (T, K) random turn rate, rad/s; obstacles: (T, n, 2) positions to avoid.
    Returns:
        pelvis xy (T, K, 2) and heading (T, K).
    """
    num_t, k = len(wander), len(p0)
    pos = np.empty((num_t, k, 2))
    psi = np.empty((num_t, k))
    pos[0], psi[0] = p0, psi0
    inner = np.maximum(half - 2.0 * _AREA_MARGIN_M, 0.5)
    ox, oy = obstacles[..., 0], obstacles[..., 1]  # (T, n)
    for t in range(num_t - 1):
        cs, sn = np.cos(psi[t]), np.sin(psi[t])
        sx, sy = step_xy[t]
        vx, vy = cs * sx - sn * sy, sn * sx + cs * sy  # (k,)
        norm = np.maximum(np.sqrt(vx * vx + vy * vy), 1e-9)
        hx, hy = vx / norm, vy / norm
        omega = wander[t].copy()
        px, py = pos[t, :, 0], pos[t, :, 1]
        # Back into the area: turn towards the centre once outside the inner rectangle.
        dx, dy = px - c[0], py - c[1]
        out = np.maximum(np.abs(dx) / inner[0], np.abs(dy) / inner[1]) > 1.0
        if np.any(out):
            err = np.arctan2(-(hx * dy - hy * dx), -(hx * dx + hy * dy))
            omega = np.where(out, omega + _BOUNDARY_GAIN_PER_S * err, omega)
        # Away from obstacles (people already placed, clutter, the mast) ahead and near.
        if ox.shape[1]:
            rx, ry = ox[t][None] - px[:, None], oy[t][None] - py[:, None]  # (k, n)
            dist = np.sqrt(rx * rx + ry * ry)
            ahead = rx * hx[:, None] + ry * hy[:, None] > 0
            cross = hx[:, None] * ry - hy[:, None] * rx
            w = np.where(ahead & (dist < _AVOID_RADIUS_M), 1.0 - dist / _AVOID_RADIUS_M, 0.0)
            omega = omega - _AVOID_GAIN_RAD_PER_S * np.sum(w * np.sign(cross + 1e-12), axis=1)
        omega = np.clip(omega, -_MAX_TURN_RATE_RAD_PER_S, _MAX_TURN_RATE_RAD_PER_S)
        pos[t + 1, :, 0] = px + vx
        pos[t + 1, :, 1] = py + vy
        psi[t + 1] = psi[t] + omega * dt
    return pos, psi


def _valid(members_xy: np.ndarray, obstacles: np.ndarray, statics: np.ndarray,
           pp: PeopleParams, c: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(K,) candidates that keep every separation. members_xy: (T, K, M, 2)."""
    ok = np.ones(members_xy.shape[1], bool)
    inside = np.all(np.abs(members_xy - c) <= half + _AREA_MARGIN_M, axis=-1)
    ok &= np.all(inside, axis=(0, 2))
    ok &= np.all(np.linalg.norm(members_xy, axis=-1) >= pp.lidar_clearance_m, axis=(0, 2))
    if obstacles.shape[1]:
        d = np.linalg.norm(members_xy[:, :, :, None] - obstacles[:, None, None], axis=-1)
        ok &= np.all(d >= pp.min_separation_m, axis=(0, 2, 3))
    for x, y, r in statics:
        d = np.linalg.norm(members_xy - np.array([x, y]), axis=-1)
        ok &= np.all(d >= r + pp.min_separation_m / 2.0, axis=(0, 2))
    return ok


def _world_motion(theta_c: np.ndarray, trans_c: np.ndarray, rest: np.ndarray, psi: np.ndarray,
                  pelvis_xy: np.ndarray, model, beta: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-frame (theta_w, trans_w, pelvis_w), feet put on the ground."""
    R_place = rot_z(psi) @ R_YUP_TO_ZUP  # (T, 3, 3)
    R_root = Rotation.from_rotvec(theta_c[:, 0]).as_matrix()
    theta_w = theta_c.copy()
    theta_w[:, 0] = Rotation.from_matrix(R_place @ R_root).as_rotvec()
    j0 = rest[0]
    pelvis_z = (trans_c + j0)[:, 1]  # canonical height of the pelvis
    pelvis_w = np.concatenate([pelvis_xy, pelvis_z[:, None]], 1)
    trans_w = pelvis_w - j0
    # Put the lowest vertex (over a subsample of frames) on the ground.
    idx = np.unique(np.linspace(0, len(theta_w) - 1, min(len(theta_w), 24)).astype(int))
    dz = -float(np.min(Poser(model).vertices(theta_w[idx], beta, trans_w[idx])[..., 2]))
    trans_w = trans_w + np.array([0.0, 0.0, dz])
    pelvis_w = pelvis_w + np.array([0.0, 0.0, dz])
    return theta_w, trans_w, pelvis_w


def min_separation_m(scene: Scene) -> float:
    """Smallest horizontal pelvis distance between any two people at any grid time."""
    xy = scene.pelvis_xy()
    if len(xy) < 2:
        return float("inf")
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    iu = np.triu_indices(len(xy), 1)
    return float(d[iu].min())
