"""The SMPL solver: one person's world joints (+ LiDAR points) -> SMPL parameters.

    fit = solve_smpl(joints_w, points=None, model="anny24", params=load_smpl_solver_params())

Two stages:

1. Initial guess. With a regressor (``regressor="auto"``: the shipped checkpoint of the
   body model in use, if there is one and torch is installed), the temporal-attention
   network of ``learned.smpl_solver`` predicts rotations, shape and the offset from the
   point-cloud centroid (or, without points, the joint centroid) to the root. Without one
   (``regressor=None``, no checkpoint for this model, e.g. a user's own SMPL file), the
   T-pose is turned onto the observed bone directions and the shape is fitted to the bone
   lengths (``fit.init_from_joints``).
2. Refinement by model fitting (``fit.fit_smpl``): robust joints, optional point-to-surface
   terms, temporal smoothness, a Gaussian pose prior (by default centred on the regressor's
   pose of each frame, with the learned covariance) and a shape prior.

The regressor is reached through ``load_regressor``, which imports ``learned`` (and so
torch) only when it is called: importing this module never imports torch.

Frames: everything is in the world (LiDAR) frame, z up; ``theta[:, 0]`` is the global
orientation (it absorbs the body model's y-up canonical frame); ``trans`` has SMPL meaning
(pelvis = ``J_0(beta) + trans``).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from freecap_graph.body.fit import fit_smpl
from freecap_graph.body.fit_init import fill_missing_joints, init_from_joints
from freecap_graph.body.fit_types import FitInputError, FitParams
from freecap_graph.body.pose_prior import PosePrior, load_pose_prior
from freecap_graph.core.plugins import CheckpointError, default_checkpoint, learned_component
from freecap_graph.core.skeleton import SMPL24
from freecap_graph.core.types import SmplParams
from freecap_graph.io.config import CONFIG_DIR, check_non_negative, load_params

if TYPE_CHECKING:
    from freecap_graph.body.model import BodyModel

logger = logging.getLogger(__name__)

DEFAULT_CONFIG = CONFIG_DIR / "smpl" / "default.yaml"


# --- parameters -------------------------------------------------------------------------

@dataclass(frozen=True)
class RegressorParams:
    """How the learned regressor is used.

    Attributes:
        checkpoint: ``auto`` (the shipped ``learned/checkpoints/smpl_solver_<model>.
            safetensors``), or a path.
        window_stride: frames between window starts; 0 = half the checkpoint's window.
        use_point_centroid: give the regressor the points' centroid when points exist
            (otherwise it always uses the joint centroid).
    """

    checkpoint: str = "auto"
    window_stride: int = 0
    use_point_centroid: bool = True

    def __post_init__(self) -> None:
        check_non_negative(self, "window_stride")


@dataclass(frozen=True)
class SmplSolverParams:
    """Parameters of ``solve_smpl`` (``configs/smpl/default.yaml``).

    Attributes:
        refine: run the model fit after the initial guess.
        pose_prior: ``builtin`` (``body/assets/smpl_pose_prior.npz``), ``none``, or a path.
        prior_mean: ``regressor``: centre the pose prior on the regressor's rotations of each
            frame (its covariance is kept; twist and other directions the joints do not see
            then follow the network), or ``learned``: on the prior's own mean pose. Without a
            regressor it is always ``learned``.
        regressor: see ``RegressorParams``.
        fit: see ``freecap_graph.body.fit.FitParams``.
    """

    refine: bool = True
    pose_prior: str = "builtin"
    prior_mean: Literal["regressor", "learned"] = "regressor"
    regressor: RegressorParams = field(default_factory=RegressorParams)
    fit: FitParams = field(default_factory=FitParams)


def load_smpl_solver_params(source: str | Path | dict | None = DEFAULT_CONFIG
                            ) -> SmplSolverParams:
    """Load ``SmplSolverParams`` from YAML (default ``configs/smpl/default.yaml``)."""
    return load_params(SmplSolverParams, source)


# --- result -----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SmplFit:
    """SMPL parameters of one person and how well they explain the joints.

    Attributes:
        theta: (F, 24, 3) local axis-angle, radians (joint 0: world orientation).
        beta: (10,) shape.
        trans: (F, 3) world translation, metres (pelvis = J_0(beta) + trans).
        joints: (F, 24, 3) model joints, world, metres.
        residual_joint_mm: (F,) mean distance model joint - observed joint per frame (over
            observed joints), mm; NaN for a frame without observations.
        model: the body model (for ``vertices``).
        init: ``regressor`` or ``tpose``: where the refinement started.
        regress_time_s: wall time of the initial guess.
        refine_time_s: wall time of the model fit (0 if not refined).
        iterations: Levenberg-Marquardt iterations.
        regress_cpu_s, refine_cpu_s: the same as process CPU time (less sensitive to other
            jobs on a shared machine; equal to wall time for single-threaded work).
    """

    theta: np.ndarray
    beta: np.ndarray
    trans: np.ndarray
    joints: np.ndarray
    residual_joint_mm: np.ndarray
    model: Any
    init: str
    regress_time_s: float
    refine_time_s: float
    iterations: int
    regress_cpu_s: float = 0.0
    refine_cpu_s: float = 0.0

    @functools.cached_property
    def vertices(self) -> np.ndarray:
        """(F, V, 3) posed mesh, world, metres (computed on first access)."""
        return self.model.forward(self.theta, self.beta, self.trans,
                                  return_vertices=True).vertices

    def to_smpl_params(self) -> SmplParams:
        return SmplParams(self.theta, self.beta, self.trans, self.model.name)


# --- the regressor bridge (lazy import of learned/torch) --------------------------------

def default_checkpoint_path(model_name: str) -> Path | None:
    """Where the shipped checkpoint for ``model_name`` would be (None if no plug-in
    provides ``smpl_regressor``). Locating it does not import torch."""
    return default_checkpoint("smpl_regressor", model_name)


# loaded regressors per body model (weak: a model that goes away takes its entries along)
_REGRESSORS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def load_regressor(checkpoint: str | Path, model: BodyModel) -> Any:
    """Load a regressor checkpoint for ``model`` (imports the plug-in and torch).

    Returns:
        an object with ``predict(joints (F, 24, 3), points=None, stride=None) -> SmplParams``.
    Raises:
        CheckpointError: unreadable, or trained for another body model / joint convention.
        ImportError: no plug-in provides ``smpl_regressor``, or torch is not installed.
    """
    per_model = _REGRESSORS.setdefault(model, {})
    key = str(Path(checkpoint).resolve())
    if key not in per_model:
        per_model[key] = learned_component("smpl_regressor").load(checkpoint, model)
    return per_model[key]


def set_regressor_threads(n: int) -> None:
    """torch intra-op threads for the regressor (imports torch)."""
    learned_component("smpl_regressor").set_num_threads(n)


def resolve_regressor(regressor: Any, params: RegressorParams, model: BodyModel) -> Any:
    """None, or an object with ``predict``. ``auto`` falls back to None with a log line."""
    if regressor is None:
        return None
    if hasattr(regressor, "predict"):
        return regressor
    if regressor == "auto" and params.checkpoint == "auto":
        path = default_checkpoint_path(model.name)
        if path is None or not path.is_file():
            logger.info("no SMPL regressor checkpoint for body model %r; starting from the "
                        "T-pose", model.name)
            return None
        try:
            return load_regressor(path, model)
        except ImportError as e:
            logger.info("SMPL regressor unavailable (%s); starting from the T-pose", e)
            return None
        except CheckpointError as e:
            logger.warning("%s; starting from the T-pose", e)
            return None
    path = Path(params.checkpoint if regressor == "auto" else regressor)
    return load_regressor(path, model)


# --- input checks -----------------------------------------------------------------------

def _check_model(model: BodyModel) -> None:
    if model.num_joints != SMPL24.num_joints or \
            tuple(int(p) for p in model.parents) != SMPL24.parents:
        raise FitInputError(f"body model {model.name!r}: the SMPL solver needs the SMPL-24 "
                            f"kinematic tree, got {model.num_joints} joints with parents "
                            f"{[int(p) for p in model.parents]}")
    if model.num_betas < 10:
        raise FitInputError(f"body model {model.name!r}: needs 10 shape coefficients, has "
                            f"{model.num_betas}")


def _check_joints(joints: np.ndarray) -> np.ndarray:
    y = np.asarray(joints, dtype=np.float64)
    if y.ndim != 3 or y.shape[1:] != (SMPL24.num_joints, 3):
        hint = ""
        if y.ndim == 3 and y.shape[2] == 3 and y.shape[1] != 24:
            hint = (f" ({y.shape[1]} joints per frame: convert to SMPL-24 first; "
                    "the solver takes world-frame SMPL-24 joints in metres)")
        raise FitInputError(f"joints: expected (F, 24, 3) SMPL-24 world joints, got shape "
                            f"{y.shape}{hint}")
    if y.shape[0] < 1:
        raise FitInputError("joints: no frames")
    ok = np.all(np.isfinite(y), axis=-1)
    if not ok[:, 0].any() or ok.sum() < 3:
        raise FitInputError("joints: (almost) every joint is NaN; nothing to fit")
    return y


def _resolve_model(model: BodyModel | str) -> BodyModel:
    if isinstance(model, (str, Path)):
        from freecap_graph.body.model import load_body_model

        return load_body_model(model)
    return model


@functools.lru_cache(maxsize=4)
def _cached_prior(path: str) -> PosePrior:
    return load_pose_prior(None if path == "builtin" else path)


# --- the solver -------------------------------------------------------------------------

def solve_smpl(joints: np.ndarray, points: Sequence[np.ndarray | None] | None = None,
               model: BodyModel | str = "anny24", params: SmplSolverParams | None = None,
               regressor: Any = None, *, rate_hz: float = 10.0) -> SmplFit:
    """SMPL parameters of one person from world-frame SMPL-24 joints.

    Args:
        joints: (F, 24, 3) world joints, metres; NaN for missing joints/frames.
        points: optional list of F arrays (N_f, 3) of the person's LiDAR points (world);
            None entries for frames without points.
        model: a ``BodyModel`` or a name/path for ``load_body_model``.
        params: solver parameters (default ``SmplSolverParams()``; the YAML defaults are
            ``load_smpl_solver_params()``).
        regressor: None (T-pose start), ``"auto"`` (the configured or shipped checkpoint if
            it fits the model, else T-pose), a checkpoint path, or a loaded regressor.
        rate_hz: frame rate of the joints (temporal terms), e.g. the LiDAR's 10 Hz.
    Returns:
        SmplFit.
    Raises:
        FitInputError: joints not (F, 24, 3), a model without the SMPL-24 tree, bad points.
        CheckpointError: an explicitly given checkpoint does not fit the model.
    """
    params = params or SmplSolverParams()
    model = _resolve_model(model)
    _check_model(model)
    y = _check_joints(joints)
    F = y.shape[0]
    if points is not None and len(points) != F:
        raise FitInputError(f"points: expected {F} entries (one per frame), got {len(points)}")
    prior = None if params.pose_prior == "none" else _cached_prior(params.pose_prior)
    reg = resolve_regressor(regressor, params.regressor, model)

    t0, c0 = time.perf_counter(), time.process_time()
    if reg is not None:
        filled = fill_missing_joints(y)
        pts = points if params.regressor.use_point_centroid else None
        est = reg.predict(filled, pts, params.regressor.window_stride or None)
        theta0, beta0, trans0, init = est.theta, est.beta, est.trans, "regressor"
    else:
        leaf = None
        if prior is not None:
            leaf = np.concatenate([np.zeros((1, 3)), prior.mean])
        theta0, beta0, trans0 = init_from_joints(model, y, leaf_theta=leaf)
        init = "tpose"
    t_reg, c_reg = time.perf_counter() - t0, time.process_time() - c0
    if not params.refine:
        out = model.forward(theta0, beta0, trans0, return_vertices=False).joints
        res = _residual_mm(out, y)
        return SmplFit(theta0, beta0, trans0, out, res, model, init, t_reg, 0.0, 0, c_reg, 0.0)
    c1 = time.process_time()
    mean = theta0 if (init == "regressor" and params.prior_mean == "regressor") else None
    fit = fit_smpl(model, y, theta0, beta0, trans0, points=points, rate_hz=rate_hz,
                   params=params.fit, prior=prior, prior_mean_theta=mean)
    return SmplFit(fit.theta, fit.beta, fit.trans, fit.joints, 1000.0 * fit.residual_joint_m,
                   model, init, t_reg, fit.time_s, fit.iterations, c_reg,
                   time.process_time() - c1)


def _residual_mm(pred: np.ndarray, obs: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(pred - obs, axis=-1)
    ok = np.isfinite(d)
    cnt = ok.sum(axis=1)
    return np.where(cnt > 0, 1000.0 * np.where(ok, d, 0.0).sum(axis=1) / np.maximum(cnt, 1),
                    np.nan)


def with_fit_overrides(params: SmplSolverParams, **fit_overrides: Any) -> SmplSolverParams:
    """Copy of ``params`` with some ``FitParams`` fields replaced."""
    return dataclasses.replace(params, fit=dataclasses.replace(params.fit, **fit_overrides))
