"""Moving cameras: trajectories (follow, orbit, pan, static), clocks and pinhole projection.

Poses are ``wTc`` (camera-to-world, OpenCV axes: x right, y down, z forward). A camera's
frames are evenly spaced on its own clock, ``t_cam = (1 + drift_ppm 1e-6) t_true +
offset_s``; its true frame times (LiDAR clock) go to the ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.core.types import CameraIntrinsics
from freecap_graph.sim.params import CameraParams
from freecap_graph.sim.scene import Scene, ar1, rng_stream

_LOOK_HEIGHT_M = 1.0  # cameras aim at about this height on a person
_UP_W = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class SimCamera:
    """Ground truth of one simulated camera.

    Attributes:
        camera_id: ``cam0``, ``cam1``...
        intrinsics: pinhole intrinsics (no distortion).
        pattern: ``follow``, ``orbit``, ``pan`` or ``static``.
        target_person: the person the pattern is built around.
        rate_hz: nominal frame rate on the camera clock.
        times_s: (F,) true frame times on the LiDAR clock.
        timestamps_s: (F,) the same frames on the camera clock.
        wTc: (F, 4, 4) camera-to-world poses.
        time_offset_s, clock_drift_ppm: the clock model.
    """

    camera_id: str
    intrinsics: CameraIntrinsics
    pattern: str
    target_person: int
    rate_hz: float
    times_s: np.ndarray
    timestamps_s: np.ndarray
    wTc: np.ndarray
    time_offset_s: float
    clock_drift_ppm: float


# --- projection -------------------------------------------------------------------------

def world_to_camera(wTc: np.ndarray, points_w: np.ndarray) -> np.ndarray:
    """Points in camera coordinates.

    Args:
        wTc: (4, 4) or (F, 4, 4).
        points_w: (..., 3); with (F, 4, 4) poses the leading axis must be F.
    """
    R, t = wTc[..., :3, :3], wTc[..., :3, 3]
    if wTc.ndim == 2:
        return (points_w - t) @ R
    extra = points_w.ndim - 2
    Rb = R.reshape(R.shape[:1] + (1,) * extra + (3, 3))
    tb = t.reshape(t.shape[:1] + (1,) * extra + (3,))
    return np.einsum("...a,...ab->...b", points_w - tb, Rb)


def project_points(points_c: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """OpenCV pinhole projection with (k1, k2, p1, p2, k3) distortion, as
    ``cv2.projectPoints`` computes it.

    Args:
        points_c: (..., 3) points in camera coordinates (z > 0 in front).
    Returns:
        (..., 2) pixels; NaN for points with z <= 0.
    """
    z = points_c[..., 2]
    front = z > 1e-9
    zs = np.where(front, z, 1.0)
    x, y = points_c[..., 0] / zs, points_c[..., 1] / zs
    k1, k2, p1, p2, k3 = intrinsics.dist
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    uv = np.stack([intrinsics.fx * xd + intrinsics.cx, intrinsics.fy * yd + intrinsics.cy], -1)
    uv[~front] = np.nan
    return uv


def look_at(eye_w: np.ndarray, target_w: np.ndarray) -> np.ndarray:
    """(N, 4, 4) ``wTc`` of cameras at ``eye_w`` (N, 3) looking at ``target_w`` (N, 3),
    image x axis horizontal."""
    z = target_w - eye_w
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross(z, _UP_W)
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    x = np.where(n > 1e-9, x / np.maximum(n, 1e-12), np.array([1.0, 0.0, 0.0]))
    y = np.cross(z, x)
    T = np.tile(np.eye(4), (len(eye_w), 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, y, z, eye_w
    return T


# --- trajectories -----------------------------------------------------------------------

def build_cameras(cp: CameraParams, scene: Scene, duration_s: float, seed: int
                  ) -> tuple[SimCamera, ...]:
    """Draw every camera's pattern, target, clock and true trajectory."""
    num_people = len(scene.people)
    order = rng_stream(seed, "cameras", "targets").permutation(num_people)
    intr = CameraIntrinsics.from_fov(cp.width_px, cp.height_px, cp.hfov_deg)
    cams = []
    for c in range(cp.count):
        rng = rng_stream(seed, "cameras", c)
        pattern = cp.patterns[c % len(cp.patterns)]
        target = int(order[c % num_people])
        drift_ppm = float(rng.uniform(-cp.clock_drift_max_ppm, cp.clock_drift_max_ppm))
        offset_s = float(rng.uniform(-cp.time_offset_max_s, cp.time_offset_max_s))
        delay_s = float(rng.uniform(0.0, cp.start_delay_max_s))
        scale = 1.0 + drift_ppm * 1e-6
        n = int(np.floor((duration_s - delay_s) * scale * cp.rate_hz + 1e-9)) + 1
        stamps = (delay_s * scale + offset_s) + np.arange(n) / cp.rate_hz
        times = (stamps - offset_s) / scale
        eye, aim = _PATTERNS[pattern](cp, scene, target, times, rng)
        eye = _keep_clear(eye, scene, times, cp.clearance_m)
        wTc = look_at(eye, aim)
        wTc = _shake(wTc, cp, pattern, times, rng)
        cams.append(SimCamera(f"cam{c}", intr, pattern, target, cp.rate_hz, times, stamps,
                              wTc, offset_s, drift_ppm))
    return tuple(cams)


def _lowpass(x: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """Causal first-order low-pass along axis 0, started at the first sample."""
    a = 1.0 - np.exp(-dt_s / tau_s)
    y = np.empty_like(x)
    y[0] = x[0]
    for i in range(1, len(x)):
        y[i] = y[i - 1] + a * (x[i] - y[i - 1])
    return y


def _height(cp: CameraParams, rng: np.random.Generator) -> float:
    return float(rng.uniform(cp.height_min_m, cp.height_max_m))


def _follow(cp, scene, target, times, rng):
    dt = 1.0 / cp.rate_hz
    p = _lowpass(scene.people[target].pelvis_at(times)[:, :2], dt, cp.follow_lag_s)
    vel = np.gradient(p, dt, axis=0)
    v_s = _lowpass(vel, dt, 2.0 * cp.follow_lag_s)
    speed = np.linalg.norm(v_s, axis=1, keepdims=True)
    side = float(rng.uniform(-np.pi / 3, np.pi / 3))  # behind, or behind to one side
    a0 = float(rng.uniform(-np.pi, np.pi))
    default = np.array([np.cos(a0), np.sin(a0)])
    fwd = np.empty_like(v_s)
    last = default
    for i in range(len(v_s)):  # hold the last walking direction while the target stands
        if speed[i, 0] > 0.3:
            last = v_s[i] / speed[i, 0]
        fwd[i] = last
    fwd = _lowpass(fwd, dt, cp.follow_lag_s)
    fwd /= np.maximum(np.linalg.norm(fwd, axis=1, keepdims=True), 1e-9)
    c, s = np.cos(side), np.sin(side)
    back = -np.stack([c * fwd[:, 0] - s * fwd[:, 1], s * fwd[:, 0] + c * fwd[:, 1]], 1)
    d = float(rng.uniform(cp.distance_min_m, cp.distance_max_m))
    eye = np.concatenate([p + d * back, np.full((len(p), 1), _height(cp, rng))], 1)
    aim = np.concatenate([p, np.full((len(p), 1), _LOOK_HEIGHT_M)], 1)
    return eye, aim


def _orbit(cp, scene, target, times, rng):
    dt = 1.0 / cp.rate_hz
    xy = scene.pelvis_xy()  # (P, T, 2) on the grid
    d0 = np.linalg.norm(xy[:, 0] - xy[target, 0], axis=1)
    group = np.argsort(d0, kind="stable")[:cp.orbit_group_count]
    centre = np.mean([scene.people[g].pelvis_at(times)[:, :2] for g in group], axis=0)
    centre = _lowpass(centre, dt, 2.0)
    spread = float(d0[group].max()) if len(group) else 0.0
    r = float(rng.uniform(cp.distance_min_m, cp.distance_max_m)) + spread
    sign = 1.0 if rng.random() < 0.5 else -1.0
    ang = float(rng.uniform(-np.pi, np.pi)) + sign * np.deg2rad(cp.orbit_speed_deg_per_s) * (
        times - times[0])
    eye = np.concatenate([centre + r * np.stack([np.cos(ang), np.sin(ang)], 1),
                          np.full((len(times), 1), _height(cp, rng))], 1)
    aim = np.concatenate([centre, np.full((len(times), 1), _LOOK_HEIGHT_M)], 1)
    return eye, aim


def _standoff(cp, scene, target, times, rng):
    """A fixed eye position near the target's mean position, clear of everyone."""
    p = scene.people[target].pelvis_at(times)[:, :2]
    centre = p.mean(0)
    d = float(rng.uniform(cp.distance_min_m, cp.distance_max_m)) + float(
        np.linalg.norm(p - centre, axis=1).max()) * 0.5
    xy = scene.pelvis_xy()
    best, best_clear = None, -np.inf
    a0 = float(rng.uniform(-np.pi, np.pi))
    for k in range(16):
        a = a0 + 2 * np.pi * k / 16
        e = centre + d * np.array([np.cos(a), np.sin(a)])
        clear = float(np.linalg.norm(xy - e, axis=-1).min())
        if clear >= cp.clearance_m + 0.5:
            best = e
            break
        if clear > best_clear:
            best, best_clear = e, clear
    eye = np.tile(np.array([*best, _height(cp, rng)]), (len(times), 1))
    return eye, centre


def _pan(cp, scene, target, times, rng):
    eye, centre = _standoff(cp, scene, target, times, rng)
    base = np.arctan2(centre[1] - eye[0, 1], centre[0] - eye[0, 0])
    phase = float(rng.uniform(0, 2 * np.pi))
    yaw = base + np.deg2rad(cp.pan_amplitude_deg) * np.sin(
        2 * np.pi * (times - times[0]) / cp.pan_period_s + phase)
    dist = np.linalg.norm(centre - eye[0, :2])
    aim = np.stack([eye[:, 0] + dist * np.cos(yaw), eye[:, 1] + dist * np.sin(yaw),
                    np.full(len(times), _LOOK_HEIGHT_M)], 1)
    return eye, aim


def _static(cp, scene, target, times, rng):
    eye, centre = _standoff(cp, scene, target, times, rng)
    aim = np.tile(np.array([*centre, _LOOK_HEIGHT_M]), (len(times), 1))
    return eye, aim


_PATTERNS = {"follow": _follow, "orbit": _orbit, "pan": _pan, "static": _static}


def _keep_clear(eye: np.ndarray, scene: Scene, times: np.ndarray, clearance_m: float
                ) -> np.ndarray:
    """Push the eye horizontally out of every person's and clutter object's clearance disc."""
    out = eye.copy()
    discs = [(person.pelvis_at(times)[:, :2], clearance_m) for person in scene.people]
    discs += [(np.broadcast_to(o.center_xy_m, (len(times), 2)), o.radius_m + clearance_m)
              for o in scene.clutter]
    for centre, radius in discs:
        d = out[:, :2] - centre
        n = np.linalg.norm(d, axis=1)
        close = n < radius
        if np.any(close):
            u = d[close] / np.maximum(n[close, None], 1e-6)
            out[close, :2] = centre[close] + u * radius
    return out


def _shake(wTc: np.ndarray, cp: CameraParams, pattern: str, times: np.ndarray,
           rng: np.random.Generator) -> np.ndarray:
    """Handheld shake: AR(1) rotation (camera axes) and translation noise."""
    gain = 1.0 if pattern in ("follow", "orbit") else cp.static_shake_frac
    dt = 1.0 / cp.rate_hz
    rot = np.deg2rad(cp.shake_rot_sigma_deg) * gain * ar1(rng, len(times), (3,), dt,
                                                           cp.shake_corr_time_s)
    trans = cp.shake_trans_sigma_m * gain * ar1(rng, len(times), (3,), dt,
                                                cp.shake_corr_time_s)
    out = wTc.copy()
    out[:, :3, :3] = wTc[:, :3, :3] @ Rotation.from_rotvec(rot).as_matrix()
    out[:, :3, 3] += trans
    return out


# --- what a camera sees -----------------------------------------------------------------

# COCO-17 keypoint side: +1 left, -1 right, 0 on the midline (nose).
_COCO_SIDE = np.array([0, 1, -1, 1, -1, 1, -1, 1, -1, 1, -1, 1, -1, 1, -1, 1, -1], float)
_COCO_FACE = np.arange(5)
_PERSON_RADIUS_M = 0.22


@dataclass(frozen=True)
class ViewGeometry:
    """Geometry of the people seen by one camera, dense over (person, frame).

    Attributes:
        uv_px: (P, F, 17, 2) true projections of the COCO-17 keypoints (NaN behind).
        depth_m: (P, F, 17) keypoint depth along the optical axis.
        in_image: (P, F, 17) bool, in front and inside the image.
        occluded: (P, F, 17) bool, hidden by another person or a clutter object.
        self_occluded: (P, F, 17) bool, on the far side of the person's own body.
        height_px: (P, F) image height of the person's keypoint box (in-front keypoints).
        elevation_deg: (P, F) how far the camera looks down on the person's pelvis.
        side_view: (P, F) in [0, 1]: 1 when the camera sees the person's side.
    """

    uv_px: np.ndarray
    depth_m: np.ndarray
    in_image: np.ndarray
    occluded: np.ndarray
    self_occluded: np.ndarray
    height_px: np.ndarray
    elevation_deg: np.ndarray
    side_view: np.ndarray

    @property
    def visible(self) -> np.ndarray:
        """(P, F, 17) bool: in the image and not hidden by someone else."""
        return self.in_image & ~self.occluded


def view_geometry(cam: SimCamera, coco_w: np.ndarray, pelvis_w: np.ndarray,
                  root_rot_w: np.ndarray, clutter: tuple = ()) -> ViewGeometry:
    """What ``cam`` sees of every person at its frames.

    Args:
        cam: the camera.
        coco_w: (P, F, 17, 3) true COCO-17 keypoints in the world at the camera's frames.
        pelvis_w: (P, F, 3) pelvis positions.
        root_rot_w: (P, F, 3, 3) global root orientation (canonical axes -> world).
        clutter: ``ClutterObject`` occluders.
    """
    P, F = coco_w.shape[:2]
    intr = cam.intrinsics
    Xc = world_to_camera(cam.wTc, np.moveaxis(coco_w, 0, 1))  # (F, P, 17, 3)
    Xc = np.moveaxis(Xc, 0, 1)
    uv = project_points(Xc, intr)
    depth = Xc[..., 2]
    in_img = (depth > 0.1) & (uv[..., 0] >= 0) & (uv[..., 0] < intr.width_px) & (
        uv[..., 1] >= 0) & (uv[..., 1] < intr.height_px)
    front = depth > 0.1
    v_hi = np.where(front, uv[..., 1], -np.inf).max(-1)
    v_lo = np.where(front, uv[..., 1], np.inf).min(-1)
    height = np.where(front.any(-1), v_hi - v_lo, 0.0)
    eye = cam.wTc[:, :3, 3]  # (F, 3)
    # Occlusion: segment eye -> keypoint against the other bodies' vertical cylinders.
    occ = np.zeros((P, F, 17), bool)
    top = coco_w[..., 2].max(-1) + 0.15  # (P, F)
    cyl = [(pelvis_w[q, :, :2], _PERSON_RADIUS_M, top[q], q) for q in range(P)]
    cyl += [(np.broadcast_to(o.center_xy_m, (F, 2)), o.radius_m, np.full(F, o.height_m), -1)
            for o in clutter]
    D = coco_w - eye[None, :, None]  # (P, F, 17, 3)
    dd = np.maximum(np.sum(D[..., :2] ** 2, -1), 1e-12)
    for centre, radius, height_m, q in cyl:
        rel = centre[None, :, None] - eye[None, :, None, :2]  # (1, F, 1, 2)
        s = np.clip(np.sum(rel * D[..., :2], -1) / dd, 0.0, 1.0)
        closest = eye[None, :, None, :2] + s[..., None] * D[..., :2]
        dist = np.linalg.norm(closest - centre[None, :, None], axis=-1)
        z = eye[None, :, None, 2] + s * D[..., 2]
        hit = (dist < radius) & (s < 0.97) & (z >= 0.0) & (z <= height_m[None, :, None])
        if q >= 0:
            hit[q] = False
        occ |= hit
    # Self-occlusion from the body's facing and the side the camera is on.
    to_cam = eye[None] - pelvis_w  # (P, F, 3)
    to_cam[..., 2] = 0.0
    to_cam /= np.maximum(np.linalg.norm(to_cam, axis=-1, keepdims=True), 1e-9)
    left = root_rot_w[..., :, 0]  # canonical +x (left) in the world
    fwd = root_rot_w[..., :, 2]   # canonical +z (front) in the world
    lat = np.sum(left * to_cam, -1)  # (P, F): +1 camera on the left side
    facing = np.sum(fwd * to_cam, -1)
    self_occ = (_COCO_SIDE[None, None] * lat[..., None]) < -0.35
    self_occ[..., _COCO_FACE] |= (facing < -0.2)[..., None]
    horiz = np.linalg.norm(to_cam[..., :2], axis=-1)
    dz = eye[None, :, 2] - pelvis_w[..., 2]
    dxy = np.linalg.norm((eye[None] - pelvis_w)[..., :2], axis=-1)
    elev = np.degrees(np.arctan2(dz, np.maximum(dxy, 1e-6))) * (horiz > 0)
    return ViewGeometry(uv, depth, in_img, occ & in_img, self_occ, height, elev, np.abs(lat))
