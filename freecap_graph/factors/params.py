"""Typed parameters of the factor graph. Every noise term is a sigma in physical units.

Defaults equal ``configs/graph/default.yaml``; load that file with
``freecap_graph.io.config.load_params(GraphParams, path)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from freecap_graph.core.skeleton import SMPL24
from freecap_graph.io.config import check_non_negative, check_positive, require

# knees, ankles, feet, elbows, wrists, hands
LIMB_JOINTS = tuple(SMPL24.joint_names.index(n) for n in (
    "left_knee", "right_knee", "left_ankle", "right_ankle", "left_foot", "right_foot",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand"))


def _check_unit(obj, *names: str) -> None:
    """Each named attribute of ``obj`` must lie in [0, 1] (a confidence threshold)."""
    for n in names:
        v = getattr(obj, n)
        require(0.0 <= v <= 1.0, n, f"must be in [0, 1], got {v!r}")

@dataclass(frozen=True)
class LidarNoise:
    """LiDAR keypoint noise. A learned front-end's error is mostly common to a person's
    joints (global translation: LiveHPS has ~97 mm PST against ~58 mm PS), so it is
    modelled in two parts: an absolute ``PriorFactorPoint3`` per joint with ``sigma_m``,
    and a relative ``BetweenFactorPoint3`` per bone (parent to child vector) with
    ``bone_vector_sigma_m`` (0 disables). Both scale with confidence, range, points.

    ``bone_vector_scope``: ``camera_states`` adds bone vectors only at the states where a
    camera observes the person (their job is to keep reprojections from bending the
    skeleton; without a camera they double-count the LiDAR's own, temporally correlated
    error and cost PS, BENCHMARKS.md); ``all`` adds them everywhere.

    ``person_offset``: instead, each person has an offset variable per state (the common
    error: ``BetweenFactorPoint3(offset, joint, keypoint)`` per joint with the relative
    sigma ``bone_vector_sigma_m / sqrt 2``, the offsets an AR(1) chain of per-axis sigma
    ``sigma_m * sqrt(1 - rel^2)`` and correlation time ``person_offset_corr_time_s``), and
    no bone vectors: the split the online estimator uses."""

    sigma_m: float = 0.09
    bone_vector_sigma_m: float = 0.035
    bone_vector_scope: Literal["camera_states", "all"] = "camera_states"
    range_ref_m: float = 15.0
    points_ref: int = 300
    max_sigma_m: float = 0.5
    min_conf: float = 0.05
    person_offset: bool = False
    person_offset_corr_time_s: float = 1.0

    def __post_init__(self) -> None:
        check_positive(self, "sigma_m", "range_ref_m", "points_ref", "max_sigma_m",
                       "person_offset_corr_time_s")
        check_non_negative(self, "bone_vector_sigma_m")
        _check_unit(self, "min_conf")

    def split(self) -> tuple[float, float]:
        """The error split into each joint's own part and the part common to the person,
        as the bone vectors imply it (their sigma is that of a difference of two joints):
        (fraction of a joint's sigma that is its own, per-axis sigma of the common part in
        m, from ``sigma_m``); (1, 0) without bone vectors."""
        if self.bone_vector_sigma_m <= 0:
            return 1.0, 0.0
        rel = min(1.0, self.bone_vector_sigma_m / math.sqrt(2.0) / self.sigma_m)
        return rel, self.sigma_m * math.sqrt(max(0.0, 1.0 - rel ** 2))


@dataclass(frozen=True)
class ReprojectionNoise:
    sigma_px: float = 12.0
    huber_k: float = 1.345
    min_conf: float = 0.2
    keypoint_offset_inflation: float = 1.0
    max_interp_gap_s: float = 0.05
    min_landmark_sigma_m: float = 0.01

    def __post_init__(self) -> None:
        check_positive(self, "sigma_px", "huber_k")
        check_non_negative(self, "keypoint_offset_inflation", "max_interp_gap_s",
                           "min_landmark_sigma_m")
        _check_unit(self, "min_conf")


@dataclass(frozen=True)
class JointSmoothness:
    """Constant-velocity model of each joint (white-noise acceleration).

    ``sigma_accel_mps2`` for the trunk, head and shoulders; ``sigma_accel_limb_mps2`` (None:
    the same) for knees, ankles, feet, elbows, wrists and hands, which accelerate far more
    (a foot at heel strike, a hand in a wave)."""

    sigma_accel_mps2: float = 60.0
    sigma_accel_limb_mps2: float | None = 200.0

    def __post_init__(self) -> None:
        check_positive(self, "sigma_accel_mps2")
        if self.sigma_accel_limb_mps2 is not None:
            check_positive(self, "sigma_accel_limb_mps2")

    def sigma_per_joint(self) -> np.ndarray:
        """(24,) acceleration sigma of each SMPL-24 joint, m/s^2."""
        s = np.full(24, float(self.sigma_accel_mps2))
        if self.sigma_accel_limb_mps2 is not None:
            s[list(LIMB_JOINTS)] = self.sigma_accel_limb_mps2
        return s


@dataclass(frozen=True)
class CameraSmoothness:
    """``random_walk``: BetweenFactorPose3(identity) with sigma = rate x dt.
    ``constant_velocity``: WnoaMotionFactorPose3 (white noise on acceleration) with twist
    states; sigma_accel_* are the acceleration noise densities."""

    sigma_rot_deg_per_s: float = 60.0
    sigma_trans_m_per_s: float = 2.0
    model: Literal["random_walk", "constant_velocity"] = "constant_velocity"
    sigma_accel_rot_deg_per_s2: float = 120.0
    sigma_accel_trans_mps2: float = 4.0

    def __post_init__(self) -> None:
        check_positive(self, "sigma_rot_deg_per_s", "sigma_trans_m_per_s",
                       "sigma_accel_rot_deg_per_s2", "sigma_accel_trans_mps2")


@dataclass(frozen=True)
class CameraPrior:
    sigma_rot_deg: float = 30.0
    sigma_trans_m: float = 5.0

    def __post_init__(self) -> None:
        check_positive(self, "sigma_rot_deg", "sigma_trans_m")


@dataclass(frozen=True)
class Bones:
    sigma_m: float = 0.02
    enabled: bool = True

    def __post_init__(self) -> None:
        check_positive(self, "sigma_m")


@dataclass(frozen=True)
class Observability:
    min_points: int = 6
    min_spread_m: float = 0.15

    def __post_init__(self) -> None:
        check_non_negative(self, "min_points", "min_spread_m")


@dataclass(frozen=True)
class Outliers:
    association_max_median_px: float = 30.0

    def __post_init__(self) -> None:
        check_positive(self, "association_max_median_px")


@dataclass(frozen=True)
class SolverParams:
    linear_solver: Literal["multifrontal_cholesky", "pcg", "sequential_cholesky"] = "pcg"
    max_iterations: int = 30
    relative_error_tol: float = 1e-3
    absolute_error_tol: float = 1e-5
    lambda_upper_bound: float = 1e6
    # LM's damping may not fall below this: with the inexact PCG steps, lambda collapsing
    # to 1e-8 cost up to 9 retries of a 2 s solve to climb back (same final error, solve
    # time 34-50 s -> 22 s on a 10-person, 2-camera, 100-frame problem; BENCHMARKS.md)
    lambda_lower_bound: float = 1e-2
    # PCG's relative residual tolerance per LM step: inexact steps are enough for LM. On
    # the 60 s, 10-person, 4-camera session 1e-2 halved the solve (73 -> 38 s) at the same
    # MPJPE (48.17 -> 48.23 mm PS, 72.74 -> 72.73 PST); 1e-3 was GTSAM's default
    pcg_relative_tol: float = 1e-2

    def __post_init__(self) -> None:
        check_positive(self, "max_iterations", "lambda_upper_bound", "lambda_lower_bound")
        check_non_negative(self, "relative_error_tol", "absolute_error_tol")
        require(self.lambda_lower_bound <= self.lambda_upper_bound, "lambda_lower_bound",
                f"must be <= lambda_upper_bound ({self.lambda_upper_bound}), "
                f"got {self.lambda_lower_bound}")
        require(0 < self.pcg_relative_tol < 1, "pcg_relative_tol",
                f"must be in (0, 1), got {self.pcg_relative_tol}")


@dataclass(frozen=True)
class GraphParams:
    lidar: LidarNoise = field(default_factory=LidarNoise)
    reprojection: ReprojectionNoise = field(default_factory=ReprojectionNoise)
    joint_smoothness: JointSmoothness = field(default_factory=JointSmoothness)
    camera_smoothness: CameraSmoothness = field(default_factory=CameraSmoothness)
    camera_prior: CameraPrior = field(default_factory=CameraPrior)
    bones: Bones = field(default_factory=Bones)
    observability: Observability = field(default_factory=Observability)
    outliers: Outliers = field(default_factory=Outliers)
    solver: SolverParams = field(default_factory=SolverParams)
