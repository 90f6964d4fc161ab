"""Parameters, result and input error of the SMPL fit (``freecap_graph.body.fit``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NUM_BETAS = 10


class FitInputError(ValueError):
    """Inputs to the fit have the wrong shape, convention or body model."""


@dataclass(frozen=True)
class FitParams:
    """Noise model and optimiser settings of ``fit_smpl`` (``configs/smpl/default.yaml``).

    Attributes:
        sigma_joint_m: standard deviation of an observed joint, per axis.
        joint_huber_k: Huber threshold of a joint residual, in sigmas.
        sigma_point_m: point-to-surface standard deviation of a LiDAR point.
        point_huber_k: Huber threshold of a point residual, in sigmas.
        max_points_per_frame: LiDAR points used per frame (an even subsample).
        num_surface_vertices: coarse vertex subset of the first stage of the nearest-vertex
            search (the match itself is a full-resolution vertex).
        sigma_rot_accel_deg_s2: angular acceleration sigma of every local rotation (tangent
            second difference / dt^2); 0 disables the term.
        sigma_trans_accel_m_s2: root translation acceleration sigma; 0 disables it.
        prior_sigma_scale: multiplies the learned pose-prior standard deviations (larger =
            weaker prior); 0 disables the pose prior.
        prior_min_sigma_deg: floor of every pose-prior standard deviation.
        beta_prior_sigma: shape prior sigma in population standard deviations.
        max_iters: Levenberg-Marquardt iterations.
        rel_tol: stop when the cost decreases by less than this fraction.
        cg_max_iters: conjugate-gradient iterations per step.
        cg_rel_tol: conjugate-gradient relative residual tolerance.
    """

    sigma_joint_m: float = 0.03
    joint_huber_k: float = 2.0
    sigma_point_m: float = 0.02
    point_huber_k: float = 1.5
    max_points_per_frame: int = 48
    num_surface_vertices: int = 1000
    sigma_rot_accel_deg_s2: float = 1500.0
    sigma_trans_accel_m_s2: float = 15.0
    prior_sigma_scale: float = 1.0
    prior_min_sigma_deg: float = 4.0
    beta_prior_sigma: float = 1.0
    max_iters: int = 12
    rel_tol: float = 1e-3
    cg_max_iters: int = 40
    cg_rel_tol: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("sigma_joint_m", "sigma_point_m", "joint_huber_k", "point_huber_k",
                     "beta_prior_sigma", "prior_min_sigma_deg"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("max_points_per_frame", "num_surface_vertices", "max_iters",
                     "cg_max_iters"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("sigma_rot_accel_deg_s2", "sigma_trans_accel_m_s2", "prior_sigma_scale",
                     "rel_tol", "cg_rel_tol"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class FitResult:
    """Output of ``fit_smpl``.

    Attributes:
        theta: (F, 24, 3) local axis-angle, radians (joint 0: global orientation, world).
        beta: (10,) shape.
        trans: (F, 3) world translation, metres (SMPL meaning, see module docs).
        joints: (F, 24, 3) fitted world joints, metres.
        residual_joint_m: (F,) mean distance of the fitted to the observed joints (observed
            joints only; NaN for a frame with none).
        cost_history: total cost (0.5 sum of squared whitened residuals) per accepted step,
            the first entry at the initial guess.
        iterations: LM iterations run.
        time_s: wall time of the fit.
    """

    theta: np.ndarray
    beta: np.ndarray
    trans: np.ndarray
    joints: np.ndarray
    residual_joint_m: np.ndarray
    cost_history: tuple[float, ...]
    iterations: int
    time_s: float
