"""The pipeline's stages as pure functions over typed data (no files, no printing).

session -> PCM (per camera) -> graph problem -> offline smoothing or online estimation ->
camera trajectories at camera frames (-> SMPL solver, where available).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from freecap_graph.body.solver import SmplSolverParams
from freecap_graph.core.types import Association, CameraTrajectory, JointEstimates, Session
from freecap_graph.evaluation.quality import QualityParams, drop_reasons
from freecap_graph.factors.params import CameraPrior, GraphParams
from freecap_graph.factors.problem import GraphProblem, build_problem
from freecap_graph.factors.timing import interpolate_poses
from freecap_graph.io.errors import InputError
from freecap_graph.matching.params import PcmParams
from freecap_graph.offline.chunked import ChunkParams, MapFn, plan_chunks, solve_chunked
from freecap_graph.offline.solve import GraphSolution, PeopleGraph, build_people, solve_offline
from freecap_graph.online.estimator import frames_from_problem, run_online
from freecap_graph.online.inputs import OnlineParams

log = logging.getLogger(__name__)

Mode = Literal["offline", "online"]


@dataclass(frozen=True)
class PipelineParams:
    """Typed parameters of every stage (each loaded from its own YAML at the edge)."""

    graph: GraphParams = field(default_factory=GraphParams)
    online: OnlineParams = field(default_factory=OnlineParams)
    pcm: PcmParams | None = None  # None: its defaults (configs/matching/pcm.yaml)
    smpl: SmplSolverParams | None = None  # None: its defaults
    run_smpl: bool = True
    body_model: str = "anny24"
    uncertainty: bool = False  # offline per-joint marginal sigmas (offline/uncertainty.py; slow)
    # offline: sessions longer than chunking.chunk_s are solved as overlapping chunks and
    # stitched (offline/chunked.py), so memory stays flat in session length; None: one solve
    chunking: ChunkParams | None = field(default_factory=ChunkParams)
    # camera statuses, and offline PCM's cameras dropped before the graph
    # (evaluation/quality.py; quality.drop_cameras: false keeps every camera)
    quality: QualityParams = field(default_factory=QualityParams)


@dataclass(frozen=True)
class PipelineResult:
    """Everything a run produces.

    Attributes:
        mode: offline or online.
        joints: refined joints at LiDAR times (online: at the end of the lag).
        joints_newest: online only, the newest-frame estimates.
        camera_trajectories: camera id -> poses at the camera's own frames (camera clock).
        camera_states: camera id -> poses on the LiDAR state grid.
        associations: camera id -> LiDAR/camera track pairs used.
        time_offsets_s: camera id -> clock offset added to camera stamps (from PCM).
        latency_ms: online only, (K,) update time per LiDAR frame.
        timings_s: stage -> wall time.
        graph_stats: solver statistics.
        smpl: LiDAR track id -> its SMPL fit, when the SMPL solver ran.
        uncertainty: LiDAR track id -> (K, 24) per-joint marginal sigma (m), when asked.
        dropped_cameras: camera id -> why it was left out of the graph (offline PCM's
            cameras, ``drop_cameras``); such a camera has no trajectory here.
    """

    mode: str
    joints: JointEstimates
    joints_newest: JointEstimates | None
    camera_trajectories: dict[str, CameraTrajectory]
    camera_states: dict[str, CameraTrajectory]
    associations: dict[str, tuple[Association, ...]]
    time_offsets_s: dict[str, float]
    latency_ms: np.ndarray | None
    timings_s: dict[str, float]
    graph_stats: dict
    smpl: dict[int, SmplTrackFit] | None = None
    uncertainty: dict[int, np.ndarray] | None = None
    dropped_cameras: dict[str, tuple[str, ...]] = field(default_factory=dict)


@dataclass(frozen=True)
class SmplTrackFit:
    """The SMPL solver's fit of one LiDAR track over its estimated span.

    Attributes:
        theta: (T, 24, 3) axis-angle (rad); beta: (10,) shape; trans: (T, 3) m, world.
        rate_hz: frame rate; model_name: body model; gender: ``neutral``.
        frame_index: (T,) index of each frame into the LiDAR grid; timestamps_s: (T,).
        residual_joint_mm: (T,) mean joint residual of the fit per frame.
    """

    theta: np.ndarray
    beta: np.ndarray
    trans: np.ndarray
    rate_hz: float
    model_name: str
    frame_index: np.ndarray
    timestamps_s: np.ndarray
    residual_joint_mm: np.ndarray
    gender: str = "neutral"

    def amass_arrays(self) -> dict[str, np.ndarray]:
        """The AMASS ``.npz`` layout (poses (T, 72), betas, trans, mocap_framerate,
        gender, model) plus frame_index, timestamps_s and residual_joint_mm."""
        return {"poses": self.theta.reshape(len(self.theta), 72), "betas": self.beta,
                "trans": self.trans, "mocap_framerate": np.float64(self.rate_hz),
                "gender": np.array(self.gender), "model": np.array(self.model_name),
                "frame_index": self.frame_index, "timestamps_s": self.timestamps_s,
                "residual_joint_mm": self.residual_joint_mm}


@dataclass(frozen=True)
class MatchOutputs:
    """What cross-sensor matching (or the ground-truth oracle) gives the graph.

    Attributes:
        associations: camera id -> LiDAR/camera track pairs.
        coarse: camera id -> coarse poses at the camera's own frames.
        time_offsets_s: camera id -> clock offset added to the camera's stamps.
    """

    associations: dict[str, tuple[Association, ...]]
    coarse: dict[str, CameraTrajectory]
    time_offsets_s: dict[str, float]


@dataclass(frozen=True)
class SolveOutputs:
    """``solve``'s result: joints at LiDAR times, camera poses, statistics.

    Attributes:
        joints: refined joints (online: at the end of the lag).
        joints_newest: online only, the newest-frame estimates.
        camera_trajectories: camera id -> poses at the camera's own frames.
        camera_states: camera id -> poses on the LiDAR state grid.
        latency_ms: online only, (K,) update time per LiDAR frame.
        stats: solver statistics.
        joint_sigma_m: offline with ``uncertainty``: track id -> (K, 24) marginal sigma (m).
    """

    joints: JointEstimates
    joints_newest: JointEstimates | None
    camera_trajectories: dict[str, CameraTrajectory]
    camera_states: dict[str, CameraTrajectory]
    latency_ms: np.ndarray | None
    stats: dict
    joint_sigma_m: dict[int, np.ndarray] | None = None


def fit_smpl(joints: JointEstimates, rate_hz: float, params: PipelineParams,
             progress: Callable[[int], None] | None = None) -> dict[int, SmplTrackFit]:
    """SMPL solver per LiDAR track over its estimated span (gaps bridged by the solver).

    In this process: fitting the tracks in two forked children was slower (35.1 s vs
    15.1 s for 10 people x 60 s, BENCHMARKS.md), the solver's BLAS already uses both cores.
    """
    from freecap_graph.body.model import load_body_model
    from freecap_graph.body.solver import solve_smpl

    model = load_body_model(params.body_model)
    out = {}
    for p, tid in enumerate(joints.track_ids):
        ok = np.isfinite(joints.joints_w[p]).all((-1, -2))
        idx = np.flatnonzero(ok)
        if idx.size < 3:
            continue
        a, b = idx[0], idx[-1] + 1
        fit = solve_smpl(joints.joints_w[p, a:b], None, model, params.smpl, regressor="auto",
                         rate_hz=rate_hz)
        out[int(tid)] = SmplTrackFit(fit.theta, fit.beta, fit.trans, float(rate_hz), model.name,
                                     np.arange(a, b), joints.timestamps_s[a:b],
                                     fit.residual_joint_mm)
        if progress:
            progress(1)
    return out


def run_matching(session: Session, pcm_params: PcmParams | None = None,
                 map_fn: MapFn = map) -> MatchOutputs:
    """PCM for every camera. ``map_fn`` maps over the cameras (a local ``fork_map`` runs
    them in parallel)."""
    from freecap_graph.matching.pcm import run_pcm_session

    res = run_pcm_session(session, pcm_params, map_fn=map_fn)
    return MatchOutputs({cid: r.associations for cid, r in res.items()},
                        {cid: _nan_safe(r.trajectory) for cid, r in res.items()},
                        {cid: float(r.time_offset_s) for cid, r in res.items()})


def drop_cameras(match: MatchOutputs, params: QualityParams
                 ) -> tuple[MatchOutputs, dict[str, tuple[str, ...]]]:
    """PCM's output without the cameras :func:`~freecap_graph.evaluation.quality.
    drop_reasons` rejects (all associations low-confidence, or an implausible coarse path),
    and camera id -> the reasons of each one dropped (empty: ``match`` itself)."""
    dropped = {cid: r for cid in match.coarse
               if (r := drop_reasons(match.coarse[cid], match.associations.get(cid, ()),
                                     params))}
    if not dropped:
        return match, {}
    for cid, reasons in dropped.items():
        log.warning("camera %s dropped before the graph: %s", cid, "; ".join(reasons))

    def keep(d: dict) -> dict:
        return {k: v for k, v in d.items() if k not in dropped}
    return (MatchOutputs(keep(match.associations), keep(match.coarse),
                         keep(match.time_offsets_s)), dropped)


def _nan_safe(traj: CameraTrajectory) -> CameraTrajectory:
    bad = ~np.isfinite(traj.wTc).all((-1, -2))
    if not bad.any():
        return traj
    wTc = traj.wTc.copy()
    wTc[bad] = np.eye(4)
    return CameraTrajectory(traj.timestamps_s, wTc, traj.valid & ~bad)


def oracle_inputs(session: Session) -> MatchOutputs:
    """Ground-truth associations and camera poses: the calibrated upper bound's inputs."""
    gt = session.ground_truth
    if gt is None:
        raise ValueError("oracle inputs need a session with ground truth")
    assoc, traj, offs = {}, {}, {}
    lt = {int(t): int(gt.lidar_track_person[i]) for i, t in enumerate(session.lidar_people.track_ids)}
    for cam in session.cameras:
        cid = cam.camera_id
        ct = gt.camera_track_person.get(cid, np.zeros(0, np.int64))
        pairs = []
        for m, tc in enumerate(cam.people.track_ids):
            pid = int(ct[m]) if m < len(ct) else -1
            if pid < 0:
                continue
            for tl, pl in lt.items():
                if pl == pid:
                    pairs.append(Association(tl, int(tc), 0.0, 1.0))
        assoc[cid] = tuple(pairs)
        t_true = gt.camera_times_s[cid]
        offs[cid] = float(np.mean(t_true - cam.people.timestamps_s))
        traj[cid] = CameraTrajectory(cam.people.timestamps_s.copy(), gt.camera_wTc[cid].copy(),
                                     np.ones(len(t_true), bool))
    return MatchOutputs(assoc, traj, offs)


def make_problem(session: Session, match: MatchOutputs | None, params: GraphParams,
                 cameras: tuple[str, ...] | None = None) -> GraphProblem:
    """The graph problem of ``session`` with ``match``'s cameras (``None``: LiDAR only)."""
    if match is None:
        match, cameras = MatchOutputs({}, {}, {}), ()
    cams = tuple(c for c in session.cameras if cameras is None or c.camera_id in cameras)
    return build_problem(session.lidar_people, cams, match.associations, match.coarse,
                         params.reprojection.max_interp_gap_s, match.time_offsets_s)


def oracle_params(params: GraphParams) -> GraphParams:
    """Camera poses pinned to ground truth (a calibrated rig)."""
    return dataclasses.replace(params, camera_prior=CameraPrior(sigma_rot_deg=1e-3, sigma_trans_m=1e-4))


def camera_trajectories_from_states(session: Session, camera_ids: tuple[str, ...],
                                    states: tuple[CameraTrajectory, ...],
                                    offs: dict[str, float]) -> dict[str, CameraTrajectory]:
    """Camera poses on the LiDAR state grid (``states``, aligned with ``camera_ids``)
    interpolated to each camera's own frames (camera clock; ``offs`` maps it to LiDAR's)."""
    at_cam = {}
    for cid, st in zip(camera_ids, states):
        t_grid = st.timestamps_s
        dt = float(np.median(np.diff(t_grid))) if len(t_grid) > 1 else 0.1
        cam = session.camera(cid)
        t_cam = cam.people.timestamps_s + offs.get(cid, 0.0)
        T, v = interpolate_poses(t_grid, st.wTc, st.valid, t_cam, max_gap_s=0.6 * dt)
        at_cam[cid] = CameraTrajectory(cam.people.timestamps_s.copy(), T, v)
    return at_cam


def _on_grid(camera_ids: tuple[str, ...], states: tuple[CameraTrajectory, ...]
             ) -> dict[str, CameraTrajectory]:
    return {cid: CameraTrajectory(st.timestamps_s.copy(), st.wTc, st.valid)
            for cid, st in zip(camera_ids, states)}


def _ticking(map_fn: MapFn, progress: Callable[[int], None] | None) -> MapFn:
    """``map_fn`` that calls ``progress(1)`` as each result arrives."""
    if progress is None:
        return map_fn

    def run(fn, items):
        for r in map_fn(fn, items):
            progress(1)
            yield r

    return run


def solve(session: Session, problem: GraphProblem, mode: Mode, params: PipelineParams,
          offs: dict[str, float], progress: Callable[[int], None] | None = None,
          map_fn: MapFn = map, people: PeopleGraph | None = None) -> SolveOutputs:
    """Run the graph in ``mode`` on an assembled problem. ``map_fn`` solves the chunks of a
    long offline session (``map``: one after another in this process; an executor's
    ``map`` in parallel). ``people``: a session solved whole may come with its
    camera-free graph part built already (``offline.solve.build_people``)."""
    cids = tuple(c.camera_id for c in problem.cameras)
    if mode == "offline":
        chunks = plan_chunks(problem.timestamps_s, params.chunking) if params.chunking else ()
        if len(chunks) > 1:
            if params.uncertainty:
                raise InputError("--uncertainty", f"{problem.timestamps_s[-1] - problem.timestamps_s[0]:.0f} s session",
                                 f"marginals need one solve, and sessions longer than "
                                 f"{params.chunking.chunk_s:g} s are chunked: set 'chunking: "
                                 f"false' in the pipeline config to solve it whole")
            log.info("offline: %d chunks of at most %g s (overlap %g s)", len(chunks),
                     params.chunking.chunk_s, params.chunking.overlap_s)
            sol = solve_chunked(problem, params.graph, params.chunking,
                                map_fn=_ticking(map_fn, progress))
        else:
            sol: GraphSolution = solve_offline(
                problem, params.graph, progress=(lambda it, e: progress(1)) if progress else None,
                people=people)
        at_cam = camera_trajectories_from_states(session, cids, sol.cameras, offs)
        stats = dict(sol.stats)
        sigma = None
        if params.uncertainty:
            from freecap_graph.offline.uncertainty import joint_sigmas_m

            t0 = time.perf_counter()
            sigma = joint_sigmas_m(problem, sol, params.graph)
            stats["uncertainty_s"] = time.perf_counter() - t0
        return SolveOutputs(sol.joints, None, at_cam, _on_grid(cids, sol.cameras), None, stats,
                            sigma)
    online = dataclasses.replace(params.online, rate_hz=session.lidar_rate_hz)
    res = run_online(frames_from_problem(problem), problem.timestamps_s, problem.track_ids, cids,
                     params.graph, online, progress=progress)
    at_cam = camera_trajectories_from_states(session, cids, res.cameras, offs)
    return SolveOutputs(res.joints, res.joints_newest, at_cam, _on_grid(cids, res.cameras),
                        res.latency_ms, dict(res.stats))


def run_pipeline(session: Session, mode: Mode = "offline", params: PipelineParams = PipelineParams(),
                 progress: Callable[[str, int], None] | None = None,
                 oracle: bool = False, map_fn: MapFn = map,
                 workers: int = 1) -> PipelineResult:
    """The whole backend on one session. ``oracle`` replaces PCM by ground truth;
    ``map_fn`` runs the chunks of a long offline session (see ``solve``); ``workers``
    local processes run offline PCM's cameras (forked children, so the session is not
    copied; ``core.forked``)."""
    if session.lidar_people_pending:
        raise InputError(session.name, "lidar.people", "no LiDAR people yet (a raw recording): "
                         "run the learned front-end first (pipeline.frontends.apply_frontend, "
                         "or 'freecap run --frontend learned')")
    timings = {}
    t0 = time.perf_counter()
    if mode == "online" and not oracle:
        from freecap_graph.pipeline.streaming import run_streaming

        run = run_streaming(session, params.graph, params.online, params.pcm,
                            (lambda n: progress("stream", n)) if progress else None)
        timings["stream_s"] = time.perf_counter() - t0
        res, st = run.result, run.stats
        offs = {cid: float(r.time_offset_s) for cid, r in run.matchers.items()}
        assoc = {cid: r.associations for cid, r in run.matchers.items()}
        at_cam = camera_trajectories_from_states(session, res.camera_ids, res.cameras, offs)
        stats = dict(res.stats, camera_join_frame=st.camera_join_frame,
                     association_changes=st.association_changes)
        smpl = None
        if params.run_smpl:
            t2 = time.perf_counter()
            smpl = fit_smpl(res.joints, session.lidar_rate_hz, params)
            timings["smpl_s"] = time.perf_counter() - t2
        return PipelineResult(mode, res.joints, res.joints_newest, at_cam,
                              _on_grid(res.camera_ids, res.cameras), assoc, offs,
                              res.latency_ms, timings, stats, smpl)
    people = None
    if oracle:
        match = oracle_inputs(session)
        gparams = oracle_params(params.graph)
    else:
        from freecap_graph.core.forked import Forked, can_fork, fork_map

        gparams = params.graph
        lidar_t = session.lidar_people.timestamps_s
        whole = mode == "offline" and (not params.chunking
                                       or len(plan_chunks(lidar_t, params.chunking)) <= 1)
        if workers > 1 and whole and can_fork():
            # PCM's cameras in forked children while this process builds the camera-free
            # part of the graph, which needs the LiDAR only (BENCHMARKS.md: offline time)
            pending = Forked(lambda: run_matching(session, params.pcm, fork_map(workers)),
                             nice=0)
            t2 = time.perf_counter()
            people = build_people(make_problem(session, None, gparams), gparams)
            timings["people_graph_s"] = time.perf_counter() - t2
            match = pending.result(raise_errors=True)
        else:
            match = run_matching(session, params.pcm, fork_map(workers))
    timings["matching_s"] = time.perf_counter() - t0
    dropped: dict[str, tuple[str, ...]] = {}
    if not oracle:  # (the camera-free part built beside PCM, ``people``, stays valid)
        match, dropped = drop_cameras(match, params.quality)
    t1 = time.perf_counter()
    problem = make_problem(session, match, gparams, tuple(match.coarse) if dropped else None)
    p = dataclasses.replace(params, graph=gparams)
    out = solve(session, problem, mode, p, match.time_offsets_s,
                (lambda n: progress("graph", n)) if progress else None, map_fn, people)
    timings["graph_s"] = time.perf_counter() - t1
    smpl = None
    if params.run_smpl:
        t2 = time.perf_counter()
        smpl = fit_smpl(out.joints, session.lidar_rate_hz, params)
        timings["smpl_s"] = time.perf_counter() - t2
    return PipelineResult(mode, out.joints, out.joints_newest, out.camera_trajectories,
                          out.camera_states, match.associations, match.time_offsets_s,
                          out.latency_ms, timings, out.stats, smpl, out.joint_sigma_m,
                          dropped)
