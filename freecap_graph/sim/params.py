"""Typed parameters of the scene simulator, loaded from ``configs/sim/*.yaml``.

Every parameter carries its unit in its name (``_m``, ``_s``, ``_deg``, ``_px``, ``_hz``,
``_per_min``); counts, probabilities and fractions are unitless and say so (``count``,
``_prob``, ``_frac``). The dataclass defaults are the values of the shipped presets' shared
parts (``configs/sim/frontends.yaml`` for the front-end error models), so a scene YAML only
needs to state what differs.

Each section checks its ranges in ``__post_init__`` (the naming rules of ``_name_rules``,
then its own); loading is ``freecap_graph.io.config.load_params``, so an unknown key, a
value of the wrong type or out of range raises ``InputError(path, field, reason)`` naming
the dotted field (``cameras.hfov_deg``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from freecap_graph.io.config import (
    CONFIG_DIR,
    check_params,
    load_params,
    require,
    resolve_preset,
    to_input_error,
)

#: Folder of the shipped presets (``tiny``, ``humanm3_like``, ``freemotion_like``).
PRESET_DIR = CONFIG_DIR / "sim"

MotionKind = Literal["walk", "run", "turn", "wave", "jump", "sit_stand", "crouch", "idle"]
CameraPattern = Literal["follow", "orbit", "pan", "static"]
SavePoints = Literal["persons", "all", "none"]

_NON_NEGATIVE = ("sigma", "rate_per_min", "gain", "duration", "offset", "points", "gap",
                 "height_px", "depth_m", "ref_")


def _name_rules(obj: Any) -> None:
    """Checks that follow from the naming rules: ``_prob``/``_frac`` in [0, 1]; sigmas,
    rates, gains, durations and counts of points non-negative; correlation times positive;
    ``x_min_u <= x_max_u``."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        n = f.name
        if n.endswith(("_prob", "_frac")):
            require(0.0 <= v <= 1.0, n, f"must be in [0, 1], got {v}")
        elif "corr_time" in n:
            require(v > 0.0, n, f"must be > 0, got {v}")
        elif any(k in n for k in _NON_NEGATIVE):
            require(v >= 0.0, n, f"must be >= 0, got {v}")
        other = n.replace("_min_", "_max_") if "_min_" in n else (
            n[:-4] + "_max" if n.endswith("_min") else None)
        if other and hasattr(obj, other):
            require(v <= getattr(obj, other), n, f"must be <= {other} "
                                                f"({getattr(obj, other)}), got {v}")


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

    def __post_init__(self) -> None:
        _name_rules(self)
        require(self.count >= 2, "count", f"a group needs at least 2 people, got {self.count}")
        require(self.spacing_m >= 0.5, "spacing_m", f"must be >= 0.5 m, got {self.spacing_m}")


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

    def __post_init__(self) -> None:
        _name_rules(self)
        require(self.count >= 1, "count", f"must be >= 1, got {self.count}")
        require(all(s > 0 for s in self.area_size_m), "area_size_m", "sizes must be > 0")
        require(self.min_separation_m > 0, "min_separation_m", "must be > 0")
        require(len(self.motion_kinds) > 0, "motion_kinds", "needs at least one kind")
        require(0 < self.speed_scale_min <= self.speed_scale_max, "speed_scale_min",
                "need 0 < speed_scale_min <= speed_scale_max")
        require(self.beta_sigma >= 0, "beta_sigma", "must be >= 0")
        require(self.turn_rate_corr_time_s > 0, "turn_rate_corr_time_s", "must be > 0")
        require(self.motion_rate_hz > 0, "motion_rate_hz", "must be > 0")
        require(self.placement_attempts >= 1, "placement_attempts", "must be >= 1")
        for i, g in enumerate(self.sync_groups):
            require(g.spacing_m >= self.min_separation_m, f"sync_groups[{i}].spacing_m",
                    f"must be >= min_separation_m ({self.min_separation_m})")
        grouped = sum(g.count for g in self.sync_groups)
        require(grouped <= self.count, "sync_groups",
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

    def __post_init__(self) -> None:
        _name_rules(self)
        require(self.count >= 0, "count", "must be >= 0")
        require(0 < self.radius_min_m <= self.radius_max_m, "radius_min_m",
                "need 0 < radius_min_m <= radius_max_m")
        require(0 < self.height_min_m <= self.height_max_m, "height_min_m",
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

    def __post_init__(self) -> None:
        _name_rules(self)
        require(self.rate_hz > 0, "rate_hz", "must be > 0")
        require(self.frames >= 1, "frames", f"must be >= 1, got {self.frames}")
        require(self.beams >= 1, "beams", "must be >= 1")
        require(-90 < self.vfov_min_deg < self.vfov_max_deg < 90, "vfov_min_deg",
                "need -90 < vfov_min_deg < vfov_max_deg < 90")
        require(self.azimuth_steps >= 16, "azimuth_steps", "must be >= 16")
        require(self.mount_height_m > 0, "mount_height_m", "must be > 0")
        require(0 <= self.min_range_m < self.max_range_m, "min_range_m",
                "need 0 <= min_range_m < max_range_m")
        require(self.range_noise_sigma_m >= 0, "range_noise_sigma_m", "must be >= 0")
        require(0 <= self.ground_keep_frac <= 1, "ground_keep_frac", "must be in [0, 1]")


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

    def __post_init__(self) -> None:
        _name_rules(self)
        require(self.count >= 0, "count", "must be >= 0")
        require(self.rate_hz > 0, "rate_hz", "must be > 0")
        require(self.width_px > 0 and self.height_px > 0, "width_px", "must be > 0")
        require(1 < self.hfov_deg < 170, "hfov_deg", "must be in (1, 170)")
        require(len(self.patterns) > 0, "patterns", "needs at least one pattern")
        require(0 < self.distance_min_m <= self.distance_max_m, "distance_min_m",
                "need 0 < distance_min_m <= distance_max_m")
        require(0 < self.height_min_m <= self.height_max_m, "height_min_m",
                "need 0 < height_min_m <= height_max_m")
        require(self.follow_lag_s > 0, "follow_lag_s", "must be > 0")
        require(self.orbit_group_count >= 1, "orbit_group_count", "must be >= 1")
        require(self.pan_period_s > 0, "pan_period_s", "must be > 0")
        require(self.shake_corr_time_s > 0, "shake_corr_time_s", "must be > 0")
        require(self.time_offset_max_s >= 0 and self.clock_drift_max_ppm >= 0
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

    def __post_init__(self) -> None:
        _name_rules(self)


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
    network's pose prior dominates, LiveHPS is about as good on both datasets). Gross
    failures move one limb by about ``gross_offset_m`` for a while. The root (translation)
    error is a separate AR(1) of ``root_ar_sigma_m``.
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

    def __post_init__(self) -> None:
        _name_rules(self)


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

    def __post_init__(self) -> None:
        _name_rules(self)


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

    def __post_init__(self) -> None:
        _name_rules(self)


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

    def __post_init__(self) -> None:
        _name_rules(self)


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

    def __post_init__(self) -> None:
        _name_rules(self)
        require(16 <= self.width_px <= 4096, "width_px", "must be in [16, 4096]")
        require(self.frames >= 1, "frames", "must be >= 1")


@dataclass(frozen=True)
class RecordingParams:
    """Recordings written by ``freecap simulate --recording`` (``sim.recording``).

    Attributes:
        width_px: video width (even); the height keeps the camera's aspect ratio (rounded to
            even), and the calibration file is written for that size.
        mesh_cell_m: vertex-clustering cell of the rendered body mesh (``sim.raster``).
    """

    width_px: int = 960
    mesh_cell_m: float = 0.03

    def __post_init__(self) -> None:
        _name_rules(self)
        require(32 <= self.width_px <= 7680 and self.width_px % 2 == 0, "width_px",
                f"must be even and in [32, 7680], got {self.width_px}")
        require(0.005 <= self.mesh_cell_m <= 0.2, "mesh_cell_m",
                f"must be in [0.005, 0.2] m, got {self.mesh_cell_m}")


@dataclass(frozen=True)
class SceneParams:
    """A whole simulated session.

    Attributes:
        name: session name.
        people, clutter, lidar, cameras, frontends, render, recording: the sections above.
        source: file the parameters came from (for error messages), ``""`` if built in code.
    """

    name: str = "sim"
    people: PeopleParams = field(default_factory=PeopleParams)
    clutter: ClutterParams = field(default_factory=ClutterParams)
    lidar: LidarParams = field(default_factory=LidarParams)
    cameras: CameraParams = field(default_factory=CameraParams)
    frontends: FrontendParams = field(default_factory=FrontendParams)
    render: RenderParams = field(default_factory=RenderParams)
    recording: RecordingParams = field(default_factory=RecordingParams)
    source: str = field(default="", metadata={"in_config": False})

    @property
    def duration_s(self) -> float:
        """Time from the first to the last LiDAR sweep."""
        return (self.lidar.frames - 1) / self.lidar.rate_hz

    def with_overrides(self, *, persons: int | None = None, cameras: int | None = None,
                       frames: int | None = None) -> SceneParams:
        """Copy with the CLI's ``--persons``, ``--cameras`` and ``--frames`` applied.

        Raises:
            InputError: an override out of range, naming the field (``lidar.frames``).
        """
        changes: dict[str, dict[str, Any]] = {}
        if persons is not None:
            groups = self.people.sync_groups
            while groups and sum(g.count for g in groups) > persons:
                groups = groups[:-1]
            changes["people"] = {"count": persons, "sync_groups": groups}
        if cameras is not None:
            changes["cameras"] = {"count": cameras}
        if frames is not None:
            changes["lidar"] = {"frames": frames}
        out = self
        for name, kw in changes.items():
            section = getattr(out, name)
            try:
                out = dataclasses.replace(out, **{name: dataclasses.replace(section, **kw)})
            except ValueError as e:
                raise to_input_error(e, self.source or "<overrides>", name,
                                     type(section)) from None
        return out


# --- loading ----------------------------------------------------------------------------

def validate_params(params: SceneParams, path: str = "<params>") -> None:
    """Re-run every section's range checks; raise ``InputError`` naming the field."""
    check_params(params, path)


def load_scene_params(name_or_path: str | Path) -> SceneParams:
    """Load a preset by name (``tiny``, ``humanm3_like``, ``freemotion_like``) or a YAML file.

    Raises:
        InputError: unknown preset, unreadable or malformed YAML, unknown key, wrong type,
            out-of-range value.
    """
    path = resolve_preset(name_or_path, PRESET_DIR, hidden=("frontends",))
    return dataclasses.replace(load_params(SceneParams, path), source=str(path))
