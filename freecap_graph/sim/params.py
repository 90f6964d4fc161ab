"""Typed parameters of the scene simulator, loaded from ``configs/sim/*.yaml``.

Every parameter carries its unit in its name (``_m``, ``_s``, ``_deg``, ``_px``, ``_hz``,
``_per_min``); counts, probabilities and fractions are unitless and say so (``count``,
``_prob``, ``_frac``). The dataclass defaults are the values of the shipped presets' shared
parts (``configs/sim/frontends.yaml`` for the front-end error models), so a scene YAML only
needs to state what differs.

Loading is strict: an unknown key, a value of the wrong type or out of range raises
``InputError(path, field, reason)`` naming the dotted field (``cameras.hfov_deg``).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from freecap_graph.io.errors import InputError

#: Folder of the shipped presets (``tiny``, ``humanm3_like``, ``freemotion_like``).
PRESET_DIR = Path(__file__).resolve().parents[2] / "configs" / "sim"

MotionKind = Literal["walk", "run", "turn", "wave", "jump", "sit_stand", "crouch", "idle"]
CameraPattern = Literal["follow", "orbit", "pan", "static"]
SavePoints = Literal["persons", "all", "none"]


class ParamError(ValueError):
    """A parameter value is out of range; ``field`` is its dotted name inside the section."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


def _require(ok: bool, field: str, reason: str) -> None:
    if not ok:
        raise ParamError(field, reason)


# --- sections ---------------------------------------------------------------------------

@dataclass(frozen=True)
class SyncGroupParams:
    """People doing the same action in step (same motion, same phase), side by side.

    Attributes:
        count: number of people in the group.
        kind: procedural motion kind they all perform.
        spacing_m: distance between neighbours in the row.
    """

    count: int = 3
    kind: MotionKind = "wave"
    spacing_m: float = 1.2

    def validate(self) -> None:
        _require(self.count >= 2, "count", f"a group needs at least 2 people, got {self.count}")
        _require(self.spacing_m >= 0.5, "spacing_m", f"must be >= 0.5 m, got {self.spacing_m}")


@dataclass(frozen=True)
class PeopleParams:
    """People, their motions and where they may go.

    Attributes:
        count: number of people (including the members of ``sync_groups``).
        area_center_m: (x, y) centre of the rectangle people stay in, world frame.
        area_size_m: (x, y) size of that rectangle.
        min_separation_m: smallest pelvis-to-pelvis horizontal distance at any time.
        lidar_clearance_m: smallest horizontal distance of a pelvis to the LiDAR mast.
        motion_kinds: procedural motion kinds to draw from (uniformly).
        speed_scale_min, speed_scale_max: range of the per-person ``speed_scale`` (unitless
            multiplier of the motion's nominal speed/tempo).
        beta_sigma: standard deviation of the random shape coefficients (SMPL shape units).
        turn_rate_sigma_deg_per_s: wander of a walker's heading (OU process, std).
        turn_rate_corr_time_s: correlation time of that wander.
        motion_rate_hz: rate the motions are generated at (the interpolation grid).
        placement_attempts: candidate trajectories drawn per person before giving up.
        sync_groups: groups acting in step.
    """

    count: int = 2
    area_center_m: tuple[float, float] = (6.0, 0.0)
    area_size_m: tuple[float, float] = (8.0, 8.0)
    min_separation_m: float = 0.8
    lidar_clearance_m: float = 1.5
    motion_kinds: tuple[MotionKind, ...] = ("walk", "wave", "idle", "turn")
    speed_scale_min: float = 0.8
    speed_scale_max: float = 1.2
    beta_sigma: float = 0.8
    turn_rate_sigma_deg_per_s: float = 25.0
    turn_rate_corr_time_s: float = 2.0
    motion_rate_hz: float = 30.0
    placement_attempts: int = 256
    sync_groups: tuple[SyncGroupParams, ...] = ()

    def validate(self) -> None:
        _require(self.count >= 1, "count", f"must be >= 1, got {self.count}")
        _require(all(s > 0 for s in self.area_size_m), "area_size_m", "sizes must be > 0")
        _require(self.min_separation_m > 0, "min_separation_m", "must be > 0")
        _require(len(self.motion_kinds) > 0, "motion_kinds", "needs at least one kind")
        _require(0 < self.speed_scale_min <= self.speed_scale_max, "speed_scale_min",
                 "need 0 < speed_scale_min <= speed_scale_max")
        _require(self.beta_sigma >= 0, "beta_sigma", "must be >= 0")
        _require(self.turn_rate_corr_time_s > 0, "turn_rate_corr_time_s", "must be > 0")
        _require(self.motion_rate_hz > 0, "motion_rate_hz", "must be > 0")
        _require(self.placement_attempts >= 1, "placement_attempts", "must be >= 1")
        for i, g in enumerate(self.sync_groups):
            _require(g.spacing_m >= self.min_separation_m, f"sync_groups[{i}].spacing_m",
                     f"must be >= min_separation_m ({self.min_separation_m})")
        grouped = sum(g.count for g in self.sync_groups)
        _require(grouped <= self.count, "sync_groups",
                 f"groups hold {grouped} people but count is {self.count}")


@dataclass(frozen=True)
class ClutterParams:
    """Static person-sized objects (poles, bins, bushes): occluders and false LiDAR tracks.

    Attributes:
        count: number of objects.
        radius_min_m, radius_max_m: cylinder radius range.
        height_min_m, height_max_m: cylinder height range.
    """

    count: int = 0
    radius_min_m: float = 0.15
    radius_max_m: float = 0.4
    height_min_m: float = 0.8
    height_max_m: float = 2.0

    def validate(self) -> None:
        _require(self.count >= 0, "count", "must be >= 0")
        _require(0 < self.radius_min_m <= self.radius_max_m, "radius_min_m",
                 "need 0 < radius_min_m <= radius_max_m")
        _require(0 < self.height_min_m <= self.height_max_m, "height_min_m",
                 "need 0 < height_min_m <= height_max_m")


@dataclass(frozen=True)
class LidarParams:
    """A spinning multi-beam LiDAR on a mast at the world origin.

    The world frame is the LiDAR frame moved down to the ground: the optical centre sits at
    ``(0, 0, mount_height_m)`` and the ground is ``z = 0``. Beams are spread uniformly over
    the vertical field of view; a sweep is treated as instantaneous (no rolling skew).

    Attributes:
        rate_hz: sweep rate.
        frames: number of sweeps in the session.
        beams: number of vertical channels.
        vfov_min_deg, vfov_max_deg: elevation of the lowest and highest beam.
        azimuth_steps: columns per revolution.
        mount_height_m: height of the optical centre above the ground.
        min_range_m, max_range_m: returns outside are dropped.
        range_noise_sigma_m: Gaussian noise along the ray.
        save_points: which points go to the session's raw scans: ``persons`` (people,
            clutter and a thinned ground), ``all`` (every return), ``none`` (no raw scans).
        ground_keep_frac: fraction of ground returns kept with ``save_points: persons``.
    """

    rate_hz: float = 10.0
    frames: int = 10
    beams: int = 128
    vfov_min_deg: float = -22.5
    vfov_max_deg: float = 22.5
    azimuth_steps: int = 2048
    mount_height_m: float = 1.6
    min_range_m: float = 0.5
    max_range_m: float = 60.0
    range_noise_sigma_m: float = 0.01
    save_points: SavePoints = "persons"
    ground_keep_frac: float = 0.02

    def validate(self) -> None:
        _require(self.rate_hz > 0, "rate_hz", "must be > 0")
        _require(self.frames >= 1, "frames", f"must be >= 1, got {self.frames}")
        _require(self.beams >= 1, "beams", "must be >= 1")
        _require(-90 < self.vfov_min_deg < self.vfov_max_deg < 90, "vfov_min_deg",
                 "need -90 < vfov_min_deg < vfov_max_deg < 90")
        _require(self.azimuth_steps >= 16, "azimuth_steps", "must be >= 16")
        _require(self.mount_height_m > 0, "mount_height_m", "must be > 0")
        _require(0 <= self.min_range_m < self.max_range_m, "min_range_m",
                 "need 0 <= min_range_m < max_range_m")
        _require(self.range_noise_sigma_m >= 0, "range_noise_sigma_m", "must be >= 0")
        _require(0 <= self.ground_keep_frac <= 1, "ground_keep_frac", "must be in [0, 1]")


@dataclass(frozen=True)
class CameraParams:
    """Moving cameras. Camera ``c`` uses ``patterns[c % len(patterns)]``.

    Attributes:
        count: number of cameras.
        rate_hz: frame rate on the camera's own clock.
        width_px, height_px, hfov_deg: pinhole intrinsics (no distortion).
        patterns: motion patterns: ``follow`` (handheld, behind a target person),
            ``orbit`` (circles a group), ``pan`` (fixed position, sweeping yaw), ``static``.
        distance_min_m, distance_max_m: follow distance / orbit radius / standoff range.
        height_min_m, height_max_m: camera height above the ground.
        follow_lag_s: time constant of the follower's smoothing of the target position.
        orbit_speed_deg_per_s: angular speed of an orbiting camera.
        orbit_group_count: people an orbiting camera circles (target and its neighbours).
        pan_amplitude_deg, pan_period_s: yaw sweep of a panning camera.
        shake_rot_sigma_deg, shake_corr_time_s: handheld rotation shake (AR(1) per axis).
        shake_trans_sigma_m: handheld translation shake (AR(1) per axis, same time).
        static_shake_frac: shake of ``static``/``pan`` cameras as a fraction of handheld.
        clearance_m: smallest horizontal camera-to-person distance.
        time_offset_max_s: per-camera constant clock offset drawn from +-this.
        clock_drift_max_ppm: per-camera clock drift drawn from +-this.
        start_delay_max_s: cameras start recording up to this long after the LiDAR.
    """

    count: int = 1
    rate_hz: float = 30.0
    width_px: int = 1920
    height_px: int = 1080
    hfov_deg: float = 65.0
    patterns: tuple[CameraPattern, ...] = ("follow", "orbit", "pan", "static")
    distance_min_m: float = 3.5
    distance_max_m: float = 6.0
    height_min_m: float = 1.4
    height_max_m: float = 1.8
    follow_lag_s: float = 0.8
    orbit_speed_deg_per_s: float = 8.0
    orbit_group_count: int = 3
    pan_amplitude_deg: float = 25.0
    pan_period_s: float = 12.0
    shake_rot_sigma_deg: float = 0.8
    shake_corr_time_s: float = 0.4
    shake_trans_sigma_m: float = 0.02
    static_shake_frac: float = 0.15
    clearance_m: float = 1.0
    time_offset_max_s: float = 0.2
    clock_drift_max_ppm: float = 50.0
    start_delay_max_s: float = 0.3

    def validate(self) -> None:
        _require(self.count >= 0, "count", "must be >= 0")
        _require(self.rate_hz > 0, "rate_hz", "must be > 0")
        _require(self.width_px > 0 and self.height_px > 0, "width_px", "must be > 0")
        _require(1 < self.hfov_deg < 170, "hfov_deg", "must be in (1, 170)")
        _require(len(self.patterns) > 0, "patterns", "needs at least one pattern")
        _require(0 < self.distance_min_m <= self.distance_max_m, "distance_min_m",
                 "need 0 < distance_min_m <= distance_max_m")
        _require(0 < self.height_min_m <= self.height_max_m, "height_min_m",
                 "need 0 < height_min_m <= height_max_m")
        _require(self.follow_lag_s > 0, "follow_lag_s", "must be > 0")
        _require(self.orbit_group_count >= 1, "orbit_group_count", "must be >= 1")
        _require(self.pan_period_s > 0, "pan_period_s", "must be > 0")
        _require(self.shake_corr_time_s > 0, "shake_corr_time_s", "must be > 0")
        _require(self.time_offset_max_s >= 0 and self.clock_drift_max_ppm >= 0
                 and self.start_delay_max_s >= 0, "time_offset_max_s", "must be >= 0")


@dataclass(frozen=True)
class LidarDetectionParams:
    """LiDAR person detection/tracking stand-in.

    Attributes:
        min_points: a person is tracked in a sweep only with at least this many returns.
        max_gap_s: a track survives gaps up to this long; a longer gap starts a new id.
        id_switch_rate_per_min: spontaneous track fragmentations (new id), per track-minute.
        false_tracks_per_min: false tracks on clutter objects, per minute of session.
        false_track_duration_min_s, false_track_duration_max_s: their duration range.
    """

    min_points: int = 15
    max_gap_s: float = 0.5
    id_switch_rate_per_min: float = 0.5
    false_tracks_per_min: float = 2.0
    false_track_duration_min_s: float = 1.0
    false_track_duration_max_s: float = 4.0


@dataclass(frozen=True)
class LidarKeypointParams:
    """LiveHPS-like SMPL-24 keypoints in the world frame.

    The error of joint ``j`` (root-relative) is an AR(1) bias of std ``ar_sigma_m`` (per
    axis, times ``extremity_gain`` on wrists/hands/ankles/feet/head), plus a pull of
    ``mean_pose_shrink_frac`` towards the person's mean pose, plus ``white_sigma_m``. The
    sigmas grow with ``sqrt(ref_points / points)`` once a person has fewer than
    ``ref_points`` returns (capped at ``max_points_gain``), with range
    (``range_gain_per_m``) and with the occluded share of the person's rays
    (``occlusion_gain``); more returns than ``ref_points`` do not make it better (the
    network's pose prior dominates, LiveHPS is about as good on both datasets). Gross failures move one limb by about ``gross_offset_m`` for
    a while. The root (translation) error is a separate AR(1) of ``root_ar_sigma_m``.
    """

    ar_sigma_m: float = 0.026
    corr_time_s: float = 1.0
    white_sigma_m: float = 0.005
    extremity_gain: float = 1.5
    mean_pose_shrink_frac: float = 0.1
    ref_points: int = 60
    max_points_gain: float = 2.5
    range_gain_per_m: float = 0.002
    occlusion_gain: float = 0.5
    gross_rate_per_min: float = 1.0
    gross_offset_m: float = 0.3
    gross_duration_min_s: float = 0.3
    gross_duration_max_s: float = 1.2
    root_ar_sigma_m: float = 0.04
    root_corr_time_s: float = 1.0


@dataclass(frozen=True)
class BodyPoseErrorParams:
    """Error of a body-pose front-end (local joint rotations of SMPL joints 1..23).

    The estimate is the true local rotation pulled towards the person's mean rotation by
    ``mean_pose_shrink_frac`` and composed with an AR(1) rotation-vector error of std
    ``ar_sigma_deg`` per axis (``extremity_gain`` on distal joints) and a little white
    noise. ``view_gain_per_deg`` grows it with the camera elevation above
    ``unusual_elevation_deg`` (camera front-ends only), ``truncation_gain`` with the
    share of keypoints not seen; gross failures turn one limb by about ``gross_deg``.
    """

    ar_sigma_deg: float = 4.5
    corr_time_s: float = 1.0
    white_sigma_deg: float = 1.0
    extremity_gain: float = 1.3
    mean_pose_shrink_frac: float = 0.1
    unusual_elevation_deg: float = 20.0
    view_gain_per_deg: float = 0.02
    truncation_gain: float = 1.0
    gross_rate_per_min: float = 1.0
    gross_deg: float = 45.0
    gross_duration_min_s: float = 0.3
    gross_duration_max_s: float = 1.2


@dataclass(frozen=True)
class Keypoint2dParams:
    """RTMPose-like COCO-17 keypoints in pixels.

    Sigmas are given for a person ``ref_height_px`` tall and scale with the square root of
    the person's image height. Self-occluded keypoints (far side of the body) get
    ``self_occlusion_gain`` times the error; keypoints hidden by another body are dropped
    with ``occluded_miss_prob`` or else get ``occluded_gain`` times the error. Outliers
    land about ``outlier_offset_frac`` of the person height away; flips swap left and right
    for a while (more likely in side views).
    """

    ar_sigma_px: float = 3.0
    corr_time_s: float = 0.8
    white_sigma_px: float = 0.8
    ref_height_px: float = 400.0
    self_occlusion_gain: float = 1.8
    occluded_gain: float = 3.0
    occluded_miss_prob: float = 0.5
    random_miss_prob: float = 0.01
    outlier_prob: float = 0.01
    outlier_offset_frac: float = 0.2
    outlier_confident_prob: float = 0.2
    flip_rate_per_min: float = 1.0
    flip_duration_min_s: float = 0.1
    flip_duration_max_s: float = 0.5
    confidence_noise_sigma: float = 0.05


@dataclass(frozen=True)
class CameraDetectionParams:
    """Camera person detection/tracking stand-in.

    Attributes:
        min_height_px: smallest person height in the image that is detected.
        min_visible_keypoints: fewer visible keypoints and the person is not detected.
        max_depth_m: farther people are not detected.
        miss_prob: chance per frame that a missed-detection run starts.
        miss_mean_duration_s: mean length of such a run.
        max_gap_s: a track survives gaps up to this long.
        id_switch_rate_per_min: spontaneous fragmentations per track-minute.
        false_tracks_per_min: false tracks (reflections, posters) per camera-minute.
        false_track_duration_min_s, false_track_duration_max_s: their duration range.
    """

    min_height_px: float = 40.0
    min_visible_keypoints: int = 6
    max_depth_m: float = 40.0
    miss_prob: float = 0.01
    miss_mean_duration_s: float = 0.2
    max_gap_s: float = 0.5
    id_switch_rate_per_min: float = 0.5
    false_tracks_per_min: float = 2.0
    false_track_duration_min_s: float = 0.5
    false_track_duration_max_s: float = 3.0


@dataclass(frozen=True)
class FrontendParams:
    """All front-end stand-ins (see ``configs/sim/frontends.yaml``).

    Attributes:
        perfect: every stand-in returns the truth: no noise, outliers, flips, misses
            (beyond visibility and ``min_points``), id switches or false tracks. For
            recovery tests with noise-free inputs.
    """

    perfect: bool = False
    lidar_detection: LidarDetectionParams = field(default_factory=LidarDetectionParams)
    lidar_keypoints: LidarKeypointParams = field(default_factory=LidarKeypointParams)
    lidar_body_pose: BodyPoseErrorParams = field(default_factory=lambda: BodyPoseErrorParams(
        ar_sigma_deg=3.2, view_gain_per_deg=0.0))
    camera_detection: CameraDetectionParams = field(default_factory=CameraDetectionParams)
    keypoints_2d: Keypoint2dParams = field(default_factory=Keypoint2dParams)
    camera_body_pose: BodyPoseErrorParams = field(default_factory=BodyPoseErrorParams)


@dataclass(frozen=True)
class RenderParams:
    """Optional preview images (``--render``).

    Attributes:
        width_px: rendered width (height keeps the camera's aspect ratio).
        frames: images per camera, evenly spread over its frames.
    """

    width_px: int = 320
    frames: int = 3

    def validate(self) -> None:
        _require(16 <= self.width_px <= 4096, "width_px", "must be in [16, 4096]")
        _require(self.frames >= 1, "frames", "must be >= 1")


@dataclass(frozen=True)
class SceneParams:
    """A whole simulated session.

    Attributes:
        name: session name.
        people, clutter, lidar, cameras, frontends, render: the sections above.
        source: file the parameters came from (for error messages), ``""`` if built in code.
    """

    name: str = "sim"
    people: PeopleParams = field(default_factory=PeopleParams)
    clutter: ClutterParams = field(default_factory=ClutterParams)
    lidar: LidarParams = field(default_factory=LidarParams)
    cameras: CameraParams = field(default_factory=CameraParams)
    frontends: FrontendParams = field(default_factory=FrontendParams)
    render: RenderParams = field(default_factory=RenderParams)
    source: str = ""

    @property
    def duration_s(self) -> float:
        """Time from the first to the last LiDAR sweep."""
        return (self.lidar.frames - 1) / self.lidar.rate_hz

    def with_overrides(self, *, persons: int | None = None, cameras: int | None = None,
                       frames: int | None = None) -> SceneParams:
        """Copy with the CLI's ``--persons``, ``--cameras`` and ``--frames`` applied."""
        out = self
        if persons is not None:
            groups = out.people.sync_groups
            while groups and sum(g.count for g in groups) > persons:
                groups = groups[:-1]
            out = dataclasses.replace(out, people=dataclasses.replace(
                out.people, count=persons, sync_groups=groups))
        if cameras is not None:
            out = dataclasses.replace(out, cameras=dataclasses.replace(out.cameras,
                                                                       count=cameras))
        if frames is not None:
            out = dataclasses.replace(out, lidar=dataclasses.replace(out.lidar, frames=frames))
        validate_params(out, out.source or "<overrides>")
        return out


# --- loading ----------------------------------------------------------------------------

def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_type_name(args[0])}"
        return f"a list of {len(args)} values"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return {float: "a number", int: "an integer", bool: "true/false", str: "a string"}.get(
        tp, str(tp))


def _convert(value: Any, tp: Any, path: str, fld: str, base_dir: Path) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(value, args[0], path, fld, base_dir)
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise InputError(path, fld, f"expected {_type_name(tp)}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise InputError(path, fld, f"expected {_type_name(tp)}, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], path, f"{fld}[{i}]", base_dir)
                         for i, v in enumerate(value))
        if len(value) != len(args):
            raise InputError(path, fld, f"expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, path, f"{fld}[{i}]", base_dir)
                     for i, (v, a) in enumerate(zip(value, args)))
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, path, fld, base_dir)
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(path, fld, f"expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(path, fld, f"expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(path, fld, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise InputError(path, fld, f"must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise InputError(path, fld, f"expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported parameter type {tp!r} for {fld}")  # programming error


def _build(cls: type, data: Any, path: str, prefix: str, base_dir: Path) -> Any:
    if cls is FrontendParams and isinstance(data, str):
        # A string names a YAML file holding the section, relative to the including file.
        sub = (base_dir / data).resolve()
        return _build(cls, _read_yaml(sub, prefix or "frontends"), str(sub), "", sub.parent)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise InputError(path, prefix or "<top>", f"expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.name != "source"}
    unknown = sorted(str(k) for k in data if k not in names)
    if unknown:
        where = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise InputError(path, where, f"unknown key (known: {', '.join(sorted(names))})")
    kwargs = {}
    for name in sorted(data):
        fld = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _convert(data[name], hints[name], path, fld, base_dir)
    obj = cls(**kwargs)
    _validate_one(obj, path, prefix)
    return obj


_NON_NEGATIVE = ("sigma", "rate_per_min", "gain", "duration", "offset", "points", "gap",
                 "height_px", "depth_m", "ref_")


def _generic_checks(obj: Any) -> None:
    """Checks that follow from the naming rules: ``_prob``/``_frac`` in [0, 1]; sigmas,
    rates, gains, durations and counts of points non-negative; correlation times positive;
    ``x_min_u <= x_max_u``."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        n = f.name
        if n.endswith(("_prob", "_frac")):
            _require(0.0 <= v <= 1.0, n, f"must be in [0, 1], got {v}")
        elif "corr_time" in n:
            _require(v > 0.0, n, f"must be > 0, got {v}")
        elif any(k in n for k in _NON_NEGATIVE):
            _require(v >= 0.0, n, f"must be >= 0, got {v}")
        other = n.replace("_min_", "_max_") if "_min_" in n else (
            n[:-4] + "_max" if n.endswith("_min") else None)
        if other and hasattr(obj, other):
            _require(v <= getattr(obj, other), n, f"must be <= {other} "
                                                 f"({getattr(obj, other)}), got {v}")


def _validate_one(obj: Any, path: str, prefix: str) -> None:
    try:
        _generic_checks(obj)
        check = getattr(obj, "validate", None)
        if check is not None:
            check()
    except ParamError as e:
        raise InputError(path, f"{prefix}.{e.field}" if prefix else e.field, e.reason) from None


def validate_params(params: SceneParams, path: str = "<params>") -> None:
    """Run every section's range checks; raise ``InputError`` naming the field."""
    for f in dataclasses.fields(params):
        sec = getattr(params, f.name)
        if dataclasses.is_dataclass(sec):
            _validate_one(sec, path, f.name)
            for g in dataclasses.fields(sec):
                sub = getattr(sec, g.name)
                if dataclasses.is_dataclass(sub):
                    _validate_one(sub, path, f"{f.name}.{g.name}")
    for i, g in enumerate(params.people.sync_groups):
        _validate_one(g, path, f"people.sync_groups[{i}]")


def _read_yaml(path: Path, fld: str) -> Any:
    if not path.is_file():
        raise InputError(path, fld, "file not found")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise InputError(path, "yaml", f"not valid YAML ({str(e).splitlines()[0]})") from None


def load_scene_params(name_or_path: str | Path) -> SceneParams:
    """Load a preset by name (``tiny``, ``humanm3_like``, ``freemotion_like``) or a YAML file.

    Raises:
        InputError: unknown preset, unreadable or malformed YAML, unknown key, wrong type,
            out-of-range value.
    """
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml") and not p.exists():
        preset = PRESET_DIR / f"{name_or_path}.yaml"
        if not preset.is_file():
            known = sorted(q.stem for q in PRESET_DIR.glob("*.yaml") if q.stem != "frontends")
            raise InputError(str(name_or_path), "scene",
                             f"no such preset or file (presets: {', '.join(known)})")
        p = preset
    data = _read_yaml(p, "scene")
    params = _build(SceneParams, data, str(p), "", p.parent)
    params = dataclasses.replace(params, source=str(p))
    validate_params(params, str(p))
    return params
