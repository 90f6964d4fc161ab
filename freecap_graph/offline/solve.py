"""Offline smoothing of a full session: one GTSAM graph over every camera pose and every
person's joints on the LiDAR state grid, solved with Levenberg-Marquardt.

Structure choices (measured, see BENCHMARKS.md):
- states on the LiDAR grid only (``factors/timing.py``);
- built-in factors only, so no Python callback runs inside the optimiser;
- a weak prior on every camera pose plus a random-walk chain, so the system is always
  determinate and "Indeterminate linear system" cannot reach the user; poses with too few
  observations are *flagged* unobservable instead of reported as confident;
- a post-solve outlier pass drops camera-person associations whose median reprojection
  error is too large (their factors are removed from the built graph, not rebuilt), then
  re-solves from the current estimate.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np

from freecap_graph.core.projection import MIN_DEPTH_M
from freecap_graph.core.skeleton import NUM_JOINTS, SMPL24
from freecap_graph.core.types import CameraTrajectory, JointEstimates
from freecap_graph.factors import builders as F
from freecap_graph.factors import keys
from freecap_graph.factors.params import GraphParams
from freecap_graph.factors.problem import GraphProblem, bone_lengths_m

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BuiltGraph:
    """A graph ready to optimise.

    Attributes:
        graph, values: GTSAM graph and initial values.
        person_states: per person, (n,) state indices that have joint variables.
        camera_states: per camera, (n,) state indices that have pose variables.
        observable: per camera, (K,) bool: enough well-spread reprojections at that state.
        counts: number of factors by kind.
        reproj_spans: (camera, person) -> (first, stop) graph indices of the pair's
            reprojection factors, for ``drop_associations``.
        bone_spans: (person, state) -> (first, stop) graph indices of its LiDAR bone
            vectors (scope ``camera_states`` only).
        obs_points: per camera, (person, state) -> (n, 3) initial 3D points of its valid
            reprojections (what observability was judged on).
    """

    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    person_states: tuple[np.ndarray, ...]
    camera_states: tuple[np.ndarray, ...]
    observable: tuple[np.ndarray, ...]
    counts: dict[str, int]
    reproj_spans: dict[tuple[int, int], tuple[int, int]] = field(default_factory=dict)
    bone_spans: dict[tuple[int, int], tuple[int, int]] = field(default_factory=dict)
    obs_points: tuple[dict[tuple[int, int], np.ndarray], ...] = ()


@dataclass(frozen=True)
class GraphSolution:
    """Result of a solve, on the problem's state grid.

    Attributes:
        joints: refined joints, (P, K, 24, 3) (NaN outside each person's span), with the
            (P, K, 24, 3, 3) marginal covariances (m^2) when they were asked for.
        camera_ids: camera names, aligned with ``cameras`` and ``camera_cov``.
        cameras: per camera, (K, 4, 4) poses (identity where not estimated) and (K,) valid
            (estimated and observable).
        camera_cov: optional per camera (K, 6, 6) marginal covariance [rot; trans].
        dropped_associations: (camera_id, lidar_track) pairs removed by the outlier pass.
        stats: timings (s), iterations, errors, factor counts.
    """

    joints: JointEstimates
    camera_ids: tuple[str, ...]
    cameras: tuple[CameraTrajectory, ...]
    camera_cov: tuple[np.ndarray, ...] | None = None
    dropped_associations: tuple[tuple[str, int], ...] = ()
    stats: dict = field(default_factory=dict)

    @classmethod
    def on_grid(cls, timestamps_s: np.ndarray, track_ids: np.ndarray,
                camera_ids: tuple[str, ...], joints_w: np.ndarray,
                camera_wTc: Sequence[np.ndarray], camera_valid: Sequence[np.ndarray],
                joint_cov: np.ndarray | None = None,
                camera_cov: tuple[np.ndarray, ...] | None = None,
                dropped_associations: tuple[tuple[str, int], ...] = (),
                stats: dict | None = None) -> GraphSolution:
        """From arrays on the grid ``timestamps_s`` (K,): joints_w (P, K, 24, 3), per
        camera wTc (K, 4, 4) and valid (K,)."""
        return cls(JointEstimates(timestamps_s, track_ids, joints_w, joint_cov), camera_ids,
                   tuple(CameraTrajectory(timestamps_s, T, v)
                         for T, v in zip(camera_wTc, camera_valid)),
                   camera_cov, dropped_associations, {} if stats is None else stats)


def _fill_gaps(x: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Linear interpolation over time of (n, 24, 3) where ``present`` (n,) is False."""
    out = x.copy()
    idx = np.flatnonzero(present)
    if idx.size == 0 or idx.size == len(x):
        return out
    t = np.arange(len(x))
    flat = x[idx].reshape(len(idx), -1)
    for d in range(flat.shape[1]):
        out.reshape(len(x), -1)[:, d] = np.interp(t, idx, flat[:, d])
    return out


def initial_joints(problem: GraphProblem) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per person: state indices with variables (first..last LiDAR sighting) and initial
    joints there (gaps interpolated; joints with low confidence use the frame's others)."""
    spans = problem.person_span()
    states, inits = [], []
    for p in range(problem.num_people):
        a, b = spans[p]
        if a < 0 or b - a < 2:
            states.append(np.zeros(0, np.int64))
            inits.append(np.zeros((0, NUM_JOINTS, 3)))
            continue
        k_idx = np.arange(a, b + 1)
        kp = problem.lidar_kp[p, a:b + 1]
        present = np.all(np.isfinite(kp[..., 0]), axis=-1)
        x = _fill_gaps(np.nan_to_num(kp), present)
        # Deterministic 1 mm jitter: RangeFactor3 has a NaN Jacobian on coincident points.
        x = x + 1e-3 * np.sin(np.arange(x.size, dtype=float)).reshape(x.shape)
        states.append(k_idx)
        inits.append(x)
    return states, inits


def _project(wTc: np.ndarray, K: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (..., 3) world points with (4, 4) wTc: returns uv (..., 2), depth (...)."""
    R, t = wTc[:3, :3], wTc[:3, 3]
    Xc = (X - t) @ R
    z = Xc[..., 2]
    uv = np.stack([Xc[..., 0] / z, Xc[..., 1] / z], -1) @ K[:2, :2].T + K[:2, 2]
    return uv, z


def camera_seen_states(problem: GraphProblem, params: GraphParams,
                       drop: frozenset[tuple[int, int]] = frozenset()) -> np.ndarray:
    """(P, K) bool: some camera (association not dropped) has a keypoint of the person at
    the state with confidence at least ``reprojection.min_conf``."""
    seen = np.zeros((problem.num_people, problem.num_states), bool)
    for c, cam in enumerate(problem.cameras):
        kp = cam.kp_px
        ok = ((kp[..., 2] >= params.reprojection.min_conf) & np.isfinite(kp[..., 0])).any(-1)
        ok &= cam.active[None, :]
        for p in range(problem.num_people):
            if (c, p) not in drop:
                seen[p] |= ok[p]
    return seen


@dataclass
class PeopleGraph:
    """The camera-free part of a graph (``build_people``): joint variables, LiDAR priors,
    joint smoothness and bone lengths (LiDAR bone vectors too with scope ``all``). Built
    from the LiDAR alone, so it can be built while PCM runs; ``build_graph`` consumes it
    (extends its graph and values in place).

    Attributes:
        graph, values: the factors and initial joints so far.
        person_states, person_init: per person, (n,) states and (n, 24, 3) initial joints.
        counts: factors by kind.
    """

    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    person_states: list[np.ndarray]
    person_init: list[np.ndarray]
    counts: dict[str, int]


def _lidar_sigmas(problem: GraphProblem, params: GraphParams, p: int, k_idx: np.ndarray):
    range_m = np.linalg.norm(np.nan_to_num(problem.lidar_kp[p, k_idx, :, :2]), axis=-1)
    return F.lidar_sigma_m(problem.lidar_conf[p, k_idx], range_m,
                           problem.num_points[p, k_idx][:, None], params)


def _offset_split(params: GraphParams) -> tuple[float, float]:
    """``LidarNoise.split`` for ``lidar.person_offset``, which needs bone vectors to split."""
    if params.lidar.bone_vector_sigma_m <= 0:
        raise ValueError("lidar.person_offset needs lidar.bone_vector_sigma_m > 0 (the "
                         "relative part of the LiDAR sigma)")
    return params.lidar.split()


def build_people(problem: GraphProblem, params: GraphParams,
                 init_joints: list[np.ndarray] | None = None) -> PeopleGraph:
    """Joint variables and the camera-free factors of every person. Reads only the
    problem's LiDAR fields (a problem with no camera gives the same part)."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    counts = dict(lidar=0, lidar_bone=0, smooth=0, bone=0, reproj=0, landmark=0, cam_chain=0,
                  cam_prior=0)
    p_states, p_init = initial_joints(problem)
    if init_joints is not None:
        p_init = init_joints
    noise = F.NoiseCache(params.reprojection.huber_k)
    t_s = problem.timestamps_s
    lengths = bone_lengths_m(problem)
    bones = SMPL24.bones
    for p in range(problem.num_people):
        k_idx = p_states[p]
        if k_idx.size == 0:
            continue
        for row, X0 in zip(keys.joint_key_table(p, k_idx), p_init[p]):
            for j in range(NUM_JOINTS):
                values.insert(row[j], X0[j])
        sig = _lidar_sigmas(problem, params, p, k_idx)
        if params.lidar.person_offset:
            rel, common = _offset_split(params)
            counts["lidar"] += F.add_lidar_offsets(
                graph, values, p, k_idx, t_s, problem.lidar_kp[p, k_idx], sig * rel, common,
                params.lidar.person_offset_corr_time_s, noise)
        else:
            counts["lidar"] += F.add_lidar_priors(graph, p, k_idx, problem.lidar_kp[p, k_idx],
                                                  sig, noise)
        if params.lidar.bone_vector_scope == "all" and not params.lidar.person_offset:
            counts["lidar_bone"] += F.add_lidar_bone_vectors(
                graph, p, k_idx, problem.lidar_kp[p, k_idx], sig, bones, params, noise)
        counts["smooth"] += F.add_joint_smoothness(graph, p, k_idx, t_s, params, values,
                                                   np.asarray(p_init[p], float))
        if params.bones.enabled:
            counts["bone"] += F.add_bone_lengths(graph, p, k_idx, lengths[p], bones,
                                                 params.bones.sigma_m, noise)
    return PeopleGraph(graph, values, list(p_states), list(p_init), counts)


def build_graph(problem: GraphProblem, params: GraphParams,
                init_joints: list[np.ndarray] | None = None,
                init_wTc: list[np.ndarray] | None = None,
                drop: frozenset[tuple[int, int]] = frozenset(),
                people: PeopleGraph | None = None) -> BuiltGraph:
    """Assemble factors and initial values.

    Args:
        init_joints: optional per-person (n, 24, 3) initial joints on ``person_states``.
        init_wTc: optional per-camera (K, 4, 4) initial poses.
        drop: (camera index, person index) pairs whose reprojections are left out.
        people: the camera-free part, built beforehand by ``build_people`` on this
            problem's LiDAR (consumed); default: built here.

    Order: the camera-free part, then LiDAR bone vectors where a camera sees the person
    (scope ``camera_states``, state by state so the outlier pass can take them out), then
    each camera's pose variables, landmarks, smoothness, priors and reprojections.

    (Building half of the people in a forked child does not pay: GTSAM's text
    serialization of the child's factors took longer than building them, 5.2 s + 4.7 s
    to send 344k factors vs 4.1 s to build them, measured on the 60 s, 10-person session.)
    """
    if people is None:
        people = build_people(problem, params, init_joints)
    elif init_joints is not None:
        raise ValueError("init_joints go to build_people when the people part is prebuilt")
    graph, values, counts = people.graph, people.values, dict(people.counts)
    p_states, p_init = people.person_states, people.person_init
    if len(p_states) != problem.num_people:
        raise ValueError(f"people part has {len(p_states)} people, the problem {problem.num_people}")
    noise = F.NoiseCache(params.reprojection.huber_k)
    t_s = problem.timestamps_s
    seen = camera_seen_states(problem, params, drop)
    bone_spans: dict[tuple[int, int], tuple[int, int]] = {}
    if params.lidar.bone_vector_scope != "all" and not params.lidar.person_offset:
        for p in range(problem.num_people):
            k_idx = p_states[p]
            if k_idx.size:
                counts["lidar_bone"] += F.add_lidar_bone_vectors(
                    graph, p, k_idx, problem.lidar_kp[p, k_idx],
                    _lidar_sigmas(problem, params, p, k_idx), SMPL24.bones, params, noise,
                    at=seen[p, k_idx], spans=bone_spans)
    c_states, observable, obs_points = [], [], []
    reproj_spans: dict[tuple[int, int], tuple[int, int]] = {}
    min_conf = params.reprojection.min_conf
    landmarks_added: set[int] = set()
    for c, cam in enumerate(problem.cameras):
        K = cam.K
        wTc0 = cam.init_wTc if init_wTc is None else init_wTc[c]
        cal = gtsam.Cal3_S2(K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2])
        one_hot = (np.count_nonzero(cam.weights, -1) == 1)
        pts: dict[tuple[int, int], np.ndarray] = {}
        pending = []
        for p in range(problem.num_people):
            k_idx = p_states[p]
            if k_idx.size == 0 or (c, p) in drop:
                continue
            kp = cam.kp_px[p, k_idx]  # (n, M, 3)
            ok = (kp[..., 2] >= min_conf) & np.isfinite(kp[..., 0]) & cam.active[k_idx, None]
            if not ok.any():
                continue
            X = np.einsum("mj,njd->nmd", cam.weights, p_init[p])  # keypoint positions (n, M, 3)
            depth = np.einsum("nmd,nd->nm", X - wTc0[k_idx, None, :3, 3], wTc0[k_idx, :3, 2])
            ok &= depth > MIN_DEPTH_M
            # one-hot keypoints project a joint, their relation's sigma inflating the pixel
            # sigma; the others project a landmark variable tied to joints by a linear factor
            sig = np.where(one_hot[None],
                           F.reprojection_sigma_px(kp[..., 2], cam.offset_m[None], depth, K[0, 0], params),
                           params.reprojection.sigma_px / np.maximum(kp[..., 2], 1e-3))
            sig = np.where(ok, sig, np.inf)
            pk = np.zeros(ok.shape, np.int64)
            table = keys.joint_key_table(p, k_idx)
            ltable = keys.landmark_key_table(p, k_idx, ok.shape[1])
            for i, k in enumerate(k_idx):
                for m in np.flatnonzero(ok[i]):
                    if one_hot[m]:
                        pk[i, m] = table[i][int(cam.smpl_idx[m])]
                        continue
                    lk = ltable[i][m]
                    pk[i, m] = lk
                    if lk not in landmarks_added:
                        landmarks_added.add(lk)
                        js = np.flatnonzero(cam.weights[m])
                        values.insert(lk, X[i, m])
                        sl = max(float(cam.offset_m[m]), params.reprojection.min_landmark_sigma_m)
                        # linearized at the initial values, where the relation holds (the
                        # landmark starts at its joints' combination), so no zeros are kept
                        graph.add(F.landmark_factor(
                            lk, [table[i][int(j)] for j in js], cam.weights[m, js], sl,
                            noise_model=noise.iso(3, sl), linearization_point=values))
                        counts["landmark"] += 1
            pending.append((p, pk, k_idx, kp[..., :2], sig))
            for i in np.flatnonzero(ok.any(-1)):
                pts[(p, int(k_idx[i]))] = X[i][ok[i]]
        obs = observable_states(pts, problem.num_states, params)
        obs_points.append(pts)
        if not obs.any():
            log.info("camera %s: no observable state, left out of the graph", cam.camera_id)
            c_states.append(np.zeros(0, np.int64))
            observable.append(obs)
            continue
        k_cam = np.flatnonzero(cam.active)
        for k in k_cam:
            values.insert(keys.camera_key(c, int(k)), gtsam.Pose3(wTc0[k]))
        if params.camera_smoothness.model == "constant_velocity":
            counts["cam_chain"] += F.add_camera_wnoa(graph, values, c, k_cam, t_s, wTc0, params)
        else:
            counts["cam_chain"] += F.add_camera_chain(graph, c, k_cam, t_s, params)
        counts["cam_prior"] += F.add_camera_priors(graph, c, k_cam, wTc0, params)
        for p, pk, k_idx, uv, sig in pending:
            a = graph.size()
            counts["reproj"] += F.add_reprojections(graph, c, pk, k_idx, uv, sig, cal, noise)
            reproj_spans[(c, p)] = (a, graph.size())
        c_states.append(k_cam)
        observable.append(obs)
    return BuiltGraph(graph, values, tuple(p_states), tuple(c_states), tuple(observable), counts,
                      reproj_spans, bone_spans, tuple(obs_points))


def observable_states(points: dict[tuple[int, int], np.ndarray], num_states: int,
                      params: GraphParams) -> np.ndarray:
    """(K,) bool: the camera's valid reprojections at a state, (person, state) -> (n, 3)
    points, are at least ``min_points`` and spread out (second singular value)."""
    by_k: dict[int, list[np.ndarray]] = {}
    for (_, k), X in points.items():
        by_k.setdefault(k, []).append(X)
    obs = np.zeros(num_states, bool)
    for k, parts in by_k.items():
        P3 = np.concatenate(parts)
        if len(P3) >= params.observability.min_points:
            sv = np.linalg.svd(P3 - P3.mean(0), compute_uv=False)
            obs[k] = len(sv) > 1 and sv[1] / np.sqrt(len(P3)) >= params.observability.min_spread_m / 2
    return obs


def drop_associations(problem: GraphProblem, built: BuiltGraph, params: GraphParams,
                      drop: frozenset[tuple[int, int]]) -> BuiltGraph:
    """``built`` without the reprojections of the (camera, person) pairs in ``drop``: their
    factors are removed from the graph in place (GTSAM skips removed slots), so are the
    LiDAR bone vectors of states no camera sees any more (scope ``camera_states``), and
    each camera's observability is judged again on what it still sees. The same graph as
    ``build_graph(..., drop=drop)`` at the same initial values, without building it again.
    """
    g = built.graph
    for cp in drop:
        a, b = built.reproj_spans.get(cp, (0, 0))
        for i in range(a, b):
            g.remove(i)
    if params.lidar.bone_vector_scope != "all":
        seen = camera_seen_states(problem, params, drop)
        for (p, k), (a, b) in built.bone_spans.items():
            if not seen[p, k]:
                for i in range(a, b):
                    g.remove(i)
    observable = []
    for c, pts in enumerate(built.obs_points):
        kept = {pk: X for pk, X in pts.items() if (c, pk[0]) not in drop}
        obs = observable_states(kept, problem.num_states, params)
        observable.append(obs if len(built.camera_states[c]) else np.zeros_like(obs))
    return dataclasses.replace(built, observable=tuple(observable))


def _lm_params(params: GraphParams, progress: Callable[[int, float], None] | None):
    sp = params.solver
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(sp.max_iterations)
    lm.setRelativeErrorTol(sp.relative_error_tol)
    lm.setAbsoluteErrorTol(sp.absolute_error_tol)
    lm.setlambdaUpperBound(sp.lambda_upper_bound)
    lm.setlambdaLowerBound(sp.lambda_lower_bound)
    if sp.linear_solver == "pcg":
        lm.setLinearSolverType("ITERATIVE")
        pcg = gtsam.PCGSolverParameters()
        pcg.preconditioner = gtsam.BlockJacobiPreconditionerParameters()
        pcg.epsilon_rel = sp.pcg_relative_tol
        lm.setIterativeParams(pcg)
    else:
        lm.setLinearSolverType(sp.linear_solver.upper())
    if progress is not None:
        lm.iterationHook = lambda it, e0, e1: progress(int(it), float(e1))
    return lm


def _extract(problem: GraphProblem, built: BuiltGraph, result: gtsam.Values):
    P, K = problem.num_people, problem.num_states
    joints = np.full((P, K, NUM_JOINTS, 3), np.nan)
    for p, k_idx in enumerate(built.person_states):
        for k in k_idx:
            for j in range(NUM_JOINTS):
                joints[p, k, j] = result.atPoint3(keys.joint_key(p, j, int(k)))
    cams, valid = [], []
    for c, k_idx in enumerate(built.camera_states):
        T = np.tile(np.eye(4), (K, 1, 1))
        v = np.zeros(K, bool)
        for k in k_idx:
            T[k] = result.atPose3(keys.camera_key(c, int(k))).matrix()
        v[k_idx] = built.observable[c][k_idx]
        cams.append(T)
        valid.append(v)
    return joints, cams, valid


def association_residuals_px(problem: GraphProblem, joints: np.ndarray,
                             cams: list[np.ndarray], valid: list[np.ndarray],
                             min_conf: float) -> np.ndarray:
    """(C, P) median reprojection error (px) of each camera-person pair; NaN if unseen."""
    out = np.full((len(problem.cameras), problem.num_people), np.nan)
    for c, cam in enumerate(problem.cameras):
        for p in range(problem.num_people):
            kp = cam.kp_px[p]
            ok = (kp[..., 2] >= min_conf) & valid[c][:, None] & \
                np.isfinite(joints[p][:, cam.smpl_idx, 0])
            if not ok.any():
                continue
            errs = []
            for k in np.flatnonzero(ok.any(-1)):
                uv, z = _project(cams[c][k], cam.K, cam.weights @ joints[p, k])
                e = np.linalg.norm(uv - kp[k, :, :2], axis=-1)
                errs.append(e[ok[k] & (z > 0)])
            e = np.concatenate(errs) if errs else np.zeros(0)
            if e.size:
                out[c, p] = float(np.median(e))
    return out


def solve_offline(problem: GraphProblem, params: GraphParams = GraphParams(), *,
                  marginals: bool = False,
                  progress: Callable[[int, float], None] | None = None,
                  people: PeopleGraph | None = None) -> GraphSolution:
    """Smooth a full session. Never raises on an unobservable camera: it is flagged.
    ``people``: the camera-free part built beforehand (``build_people``), consumed."""
    t0 = time.perf_counter()
    built = build_graph(problem, params, people=people)
    t_build = time.perf_counter() - t0
    stats: dict = {"factors": dict(built.counts), "variables": built.values.size()}
    log.info("graph: %d variables, %s", built.values.size(), built.counts)
    t1 = time.perf_counter()
    opt = gtsam.LevenbergMarquardtOptimizer(built.graph, built.values, _lm_params(params, progress))
    result = opt.optimize()
    iters = opt.iterations()
    joints, cams, valid = _extract(problem, built, result)
    dropped: list[tuple[str, int]] = []
    # Post-solve outlier check on associations.
    res = association_residuals_px(problem, joints, cams, valid, params.reprojection.min_conf)
    bad = np.argwhere(res > params.outliers.association_max_median_px)
    if len(bad):
        drop = frozenset((int(c), int(p)) for c, p in bad)
        dropped = [(problem.cameras[c].camera_id, int(problem.track_ids[p])) for c, p in drop]
        log.info("outlier pass: dropping associations %s", dropped)
        built = drop_associations(problem, built, params, drop)
        opt = gtsam.LevenbergMarquardtOptimizer(built.graph, result, _lm_params(params, progress))
        result = opt.optimize()
        iters += opt.iterations()
        joints, cams, valid = _extract(problem, built, result)
    t_solve = time.perf_counter() - t1
    joint_cov = cam_cov = None
    if marginals:
        joint_cov, cam_cov, valid = _marginals(problem, built, result, valid, params)
    stats.update(build_s=t_build, solve_s=t_solve, iterations=iters,
                 initial_error=float(built.graph.error(built.values)),
                 final_error=float(built.graph.error(result)))
    return GraphSolution.on_grid(problem.timestamps_s, problem.track_ids,
                                 tuple(c.camera_id for c in problem.cameras), joints, cams, valid,
                                 joint_cov, cam_cov, tuple(dropped), stats)


def _marginals(problem, built, result, valid, params):
    m = gtsam.Marginals(built.graph, result)
    P, K = problem.num_people, problem.num_states
    jc = np.full((P, K, NUM_JOINTS, 3, 3), np.nan)
    for p, k_idx in enumerate(built.person_states):
        for k in k_idx:
            for j in range(NUM_JOINTS):
                jc[p, k, j] = m.marginalCovariance(keys.joint_key(p, j, int(k)))
    cc, new_valid = [], []
    for c, k_idx in enumerate(built.camera_states):
        cov = np.full((K, 6, 6), np.nan)
        for k in k_idx:
            cov[k] = m.marginalCovariance(keys.camera_key(c, int(k)))
        # A pose whose marginal is about as wide as the weak prior is not observed.
        rot_sd = np.degrees(np.sqrt(np.nanmax(cov[:, :3, :3].diagonal(axis1=1, axis2=2), -1)))
        v = valid[c] & (rot_sd < 0.5 * params.camera_prior.sigma_rot_deg)
        cc.append(cov)
        new_valid.append(v)
    return jc, tuple(cc), new_valid
