"""``freecap bench graph`` and ``freecap bench online``: the factor graph against its
baselines on the same simulated sessions (one simulation per seed, with the largest
camera count; fewer cameras use its first C cameras)."""

from __future__ import annotations

import dataclasses
import json
import logging
import resource
import subprocess
import sys
import time
import warnings

import numpy as np

from freecap_graph.core.forked import Forked, can_fork
from freecap_graph.core.memory import TreeMemorySampler, tree_pss_mb
from freecap_graph.core.types import JointEstimates, Session
from freecap_graph.evaluation.coverage import GROUPS, CoverageGroups, truth_coverage
from freecap_graph.evaluation.session_eval import evaluate_camera, evaluate_joints
from freecap_graph.offline.baselines import fuse_per_frame
from freecap_graph.offline.solve import solve_offline
from freecap_graph.pipeline.stages import (
    PipelineParams,
    camera_trajectories_from_states,
    make_problem,
    oracle_inputs,
    oracle_params,
    run_matching,
    run_pipeline,
    solve,
)

log = logging.getLogger(__name__)


def _simulate(scene: str, persons: int, cameras: int, frames: int, seed: int) -> Session:
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    p = load_scene_params(scene).with_overrides(persons=persons, cameras=cameras, frames=frames)
    return simulate(p, seed)


def _joint_metrics(session: Session, joints_w: np.ndarray, track_ids,
                   groups: CoverageGroups | None = None) -> dict:
    """The all-people joint metrics, and with ``groups`` the same errors of each coverage
    group (``{group: {mpjpe_ps_mm, mpjpe_pst_mm, frames, people}}``)."""
    est = JointEstimates(session.lidar_people.timestamps_s, track_ids, joints_w)
    dt = 1.0 / session.lidar_rate_hz
    jr = evaluate_joints(est, session.ground_truth, dt)
    out = {"mpjpe_ps_mm": jr.mpjpe_ps_mm, "mpjpe_pst_mm": jr.mpjpe_pst_mm,
           "accel_err": jr.accel_err_mps2, "coverage": jr.coverage}
    if groups is not None:
        out.update(_group_metrics(est, session, groups))
    return out


def _group_metrics(est: JointEstimates, session: Session, groups: CoverageGroups) -> dict:
    out = {}
    for g in GROUPS:
        m = groups.mask(g)
        jr = evaluate_joints(est, session.ground_truth, 1.0 / session.lidar_rate_hz,
                             person_mask=m)
        out[g] = {"mpjpe_ps_mm": jr.mpjpe_ps_mm, "mpjpe_pst_mm": jr.mpjpe_pst_mm,
                  "frames": jr.frames_evaluated, "people": int(m.sum())}
    return out


def coverage_by_cameras(session: Session, cameras: list[int]) -> dict[int, CoverageGroups]:
    """Camera count C -> the true people's coverage groups for the session's first C
    cameras (``evaluation.coverage.truth_coverage``, true camera poses)."""
    gt = session.ground_truth
    return {C: truth_coverage(gt, {c.camera_id: c.intrinsics for c in session.cameras[:C]},
                              session.lidar_people.timestamps_s) for C in cameras}


def _cam_metrics(session: Session, trajs: dict) -> dict:
    gt = session.ground_truth
    reps = [evaluate_camera(t, gt.camera_wTc[cid], cid) for cid, t in trajs.items()]
    reps = [r for r in reps if np.isfinite(r.trans_median_cm)]
    if not reps:
        return {"cam_ate_cm": float("nan"), "cam_rot_deg": float("nan")}
    return {"cam_ate_cm": float(np.median([r.trans_median_cm for r in reps])),
            "cam_rot_deg": float(np.median([r.rot_median_deg for r in reps]))}


def bench_graph_session(session: Session, cameras: list[int], params: PipelineParams,
                        online: bool = True) -> dict:
    """All methods on one session. Returns method name -> metrics.

    Each method's metrics hold ``seen``, ``seen2`` and ``unseen`` (``_group_metrics``): the
    true people's coverage groups for the cameras it uses; the camera-less methods
    (``lidar_frontend``, ``lidar_graph``) for the most cameras, and for each camera count
    under ``by_cameras.c<C>``, so every method of a camera count is scored on the same
    people.
    """
    out: dict[str, dict] = {}
    K = len(session.lidar_people.timestamps_s)
    lp = session.lidar_people
    cov = coverage_by_cameras(session, cameras)
    top = cov[max(cameras)]

    def no_camera(joints_w, track_ids) -> dict:
        est = JointEstimates(lp.timestamps_s, track_ids, joints_w)
        return {**_joint_metrics(session, joints_w, track_ids, top),
                "by_cameras": {f"c{C}": _group_metrics(est, session, g)
                               for C, g in cov.items()}}

    out["lidar_frontend"] = {**no_camera(lp.keypoints_w, lp.track_ids),
                             "cam_ate_cm": float("nan"), "cam_rot_deg": float("nan"), "ms_per_frame": 0.0}
    match = run_matching(session, params.pcm)
    # (a') the same graph with no camera
    prob0 = make_problem(session, None, params.graph)
    t0 = time.perf_counter()
    sol0 = solve_offline(prob0, params.graph)
    ms0 = (time.perf_counter() - t0) / K * 1e3
    out["lidar_graph"] = {**no_camera(sol0.joints.joints_w, prob0.track_ids),
                          "cam_ate_cm": float("nan"), "cam_rot_deg": float("nan"),
                          "ms_per_frame": ms0}
    all_ids = [c.camera_id for c in session.cameras]
    oracle = oracle_inputs(session)
    for C in cameras:
        ids = tuple(all_ids[:C])
        prob = make_problem(session, match, params.graph, cameras=ids)
        t0 = time.perf_counter()
        fused = fuse_per_frame(prob, params.graph)
        ms = (time.perf_counter() - t0) / K * 1e3
        pcm_traj = {cid: match.coarse[cid] for cid in ids}
        out[f"pcm_c{C}"] = {**_joint_metrics(session, fused, prob.track_ids, cov[C]),
                            **_cam_metrics(session, pcm_traj), "ms_per_frame": ms}
        t0 = time.perf_counter()
        so = solve(session, prob, "offline", params, match.time_offsets_s)
        ms = (time.perf_counter() - t0) / K * 1e3
        out[f"offline_c{C}"] = {**_joint_metrics(session, so.joints.joints_w, so.joints.track_ids,
                                                 cov[C]),
                                **_cam_metrics(session, so.camera_trajectories), "ms_per_frame": ms}
        if online:
            sub = dataclasses.replace(session, cameras=session.cameras[:C])
            t0 = time.perf_counter()
            r = run_pipeline(sub, "online", params)
            ms = (time.perf_counter() - t0) / K * 1e3
            out[f"online_c{C}"] = {**_joint_metrics(session, r.joints.joints_w, r.joints.track_ids,
                                                    cov[C]),
                                   **_cam_metrics(session, r.camera_trajectories), "ms_per_frame": ms,
                                   "p50_ms": float(np.percentile(r.latency_ms, 50)),
                                   "p99_ms": float(np.percentile(r.latency_ms, 99))}
        oprob = make_problem(session, oracle, oracle_params(params.graph), cameras=ids)
        t0 = time.perf_counter()
        osol = solve_offline(oprob, oracle_params(params.graph))
        ms = (time.perf_counter() - t0) / K * 1e3
        o_cam = camera_trajectories_from_states(session, ids, osol.cameras, oracle.time_offsets_s)
        out[f"oracle_c{C}"] = {**_joint_metrics(session, osol.joints.joints_w, oprob.track_ids,
                                                cov[C]),
                               **_cam_metrics(session, o_cam), "ms_per_frame": ms}
    return out


def _mean_dicts(ds: list[dict]) -> dict:
    """Key-wise NaN-mean of dicts of floats (nested dicts key-wise, recursively)."""
    keys = sorted({k for d in ds for k in d})
    out = {}
    for k in keys:
        vals = [d[k] for d in ds if k in d]
        if vals and all(isinstance(v, dict) for v in vals):
            out[k] = _mean_dicts(vals)
        else:
            with warnings.catch_warnings():   # a group empty in every seed: NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                out[k] = float(np.nanmean([d.get(k, np.nan) for d in ds]))
    return out


def run_graph_benchmark(scene: str, persons: int, cameras: list[int], frames: int,
                        seeds: list[int], params: PipelineParams = PipelineParams(),
                        online: bool = True, scaling: bool = True, progress=None) -> dict:
    per_seed, groups = [], []
    for s in seeds:
        t0 = time.perf_counter()
        session = _simulate(scene, persons, max(cameras), frames, s)
        sim_s = time.perf_counter() - t0
        r = bench_graph_session(session, cameras, params, online)
        per_seed.append(r)
        groups.append({"seed": s, **{f"c{C}": g.members()
                                     for C, g in coverage_by_cameras(session, cameras).items()}})
        log.info("seed %d done (sim %.1f s)", s, sim_s)
        if progress:
            progress(1)
    methods = {m: _mean_dicts([r[m] for r in per_seed if m in r]) for m in per_seed[0]}
    out = {"scene": scene, "persons": persons, "cameras": cameras, "frames": frames,
           "seeds": seeds, "methods": methods, "per_seed": per_seed,
           "coverage_groups": groups}
    if scaling:
        out["scaling"] = offline_scaling(scene, persons, max(cameras), frames, seeds[0])
    return out


def offline_scaling(scene: str, persons: int, cameras: int, frames: int, seed: int,
                    factors=(1, 2, 4)) -> list[dict]:
    """Offline solve time and peak memory at 1x, 2x, 4x session length, each measured in
    a fresh subprocess (peak RSS of that process, ``scaling_row``)."""
    rows = []
    for f in factors:
        code = ("import json\n"
                "from freecap_graph.bench.graph import scaling_row\n"
                f"print(json.dumps(scaling_row({scene!r}, {persons}, {cameras}, {frames * f}, "
                f"{seed})))\n")
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        if r.returncode != 0:
            rows.append({"frames": frames * f, "error": r.stderr.strip().splitlines()[-1][:300]})
        else:
            rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
    return rows


def scaling_row(scene: str, persons: int, cameras: int, frames: int, seed: int) -> dict:
    """One ``offline_scaling`` measurement, in this process: PCM + problem, then the timed
    offline solve; peak RSS of the process before and after the solve."""
    import resource

    s = _simulate(scene, persons, cameras, frames, seed)
    p = PipelineParams()
    pr = make_problem(s, run_matching(s, p.pcm), p.graph)
    r0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    sol = solve_offline(pr, p.graph)
    dt = time.perf_counter() - t0
    return {"frames": frames, "offline_s": dt,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "rss_before_solve_mb": r0 / 1024, "variables": sol.stats["variables"]}


def time_offline(scene: str, persons: int, cameras: int, frames: int, seed: int,
                 workers: list[int], params: PipelineParams = PipelineParams(),
                 smpl: bool = False) -> dict:
    """Wall time of the offline pipeline (PCM + graph, and the SMPL fit with ``smpl``) on
    one simulated session, once per entry of ``workers``, in this process one after the
    other (the simulation is not timed). Returns ``{"runs": [...]}`` with each run's stage
    timings, solver statistics and accuracy."""
    session = _simulate(scene, persons, cameras, frames, seed)
    p = dataclasses.replace(params, run_smpl=smpl)
    runs = []
    for w in workers:
        t0 = time.perf_counter()
        r = run_pipeline(session, "offline", p, workers=w)
        total = time.perf_counter() - t0
        gs = r.graph_stats
        runs.append({"workers": w, "total_s": total, **r.timings_s,
                     "graph_build_s": gs.get("build_s"), "graph_solve_s": gs.get("solve_s"),
                     "lm_iterations": gs.get("iterations"), "variables": gs.get("variables"),
                     **_joint_metrics(session, r.joints.joints_w, r.joints.track_ids),
                     **_cam_metrics(session, r.camera_trajectories)})
        log.info("workers %d: %.1f s", w, total)
    return {"scene": scene, "persons": persons, "cameras": cameras, "frames": frames,
            "seed": seed, "duration_s": session.duration_s, "smpl": smpl, "runs": runs,
            "peak_rss_mb": peak_rss_mb()}


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _peak_memory(session: Session, params: PipelineParams) -> tuple[float, int]:
    """Peak PSS (MB) of this process tree during an online run, and the most processes."""
    with TreeMemorySampler() as mem:
        run_pipeline(session, "online", params)
    return mem.peak_mb, mem.max_processes


def _online_row(session: Session, C: int, seed: int, params: PipelineParams) -> dict:
    """One (session, camera count) row of the online benchmark."""
    sub = dataclasses.replace(session, cameras=session.cameras[:C])
    rss0 = peak_rss_mb()
    pss0 = tree_pss_mb()
    fast = dataclasses.replace(params, online=dataclasses.replace(params.online,
                                                                  replay_speed=0.0))
    t0 = time.perf_counter()
    on = run_pipeline(sub, "online", fast)
    wall = time.perf_counter() - t0
    rss_on = peak_rss_mb()
    # peak memory in a run of its own, after the timed one: the matchers run in forked
    # children, and the tree's PSS counts them once, but reading it costs ~0.1 s of CPU
    # per sample (every page table of every process is walked): 40 % of a core at 4
    # samples/s, which slowed the timed run by 6 % (BENCHMARKS.md, session 7). (Not in a
    # forked child: PSS would charge it only a share of the pages it inherits.)
    mem = _peak_memory(sub, fast)
    # latency as a live capture sees it: frames arrive at their timestamps
    live = run_pipeline(sub, "online", dataclasses.replace(
        fast, run_smpl=False, online=dataclasses.replace(fast.online, replay_speed=1.0)))
    off = run_pipeline(sub, "offline", params)
    lat, lat_fast = live.latency_ms, on.latency_ms
    m_on = _joint_metrics(session, on.joints.joints_w, on.joints.track_ids)
    m_new = _joint_metrics(session, on.joints_newest.joints_w, on.joints.track_ids)
    return {
        "seed": seed, "cameras": C,
        "online": {"realtime_factor": session.duration_s / on.timings_s["stream_s"],
                   "realtime_factor_with_smpl": session.duration_s / wall,
                   "p50_ms": float(np.percentile(lat, 50)),
                   "p95_ms": float(np.percentile(lat, 95)),
                   "p99_ms": float(np.percentile(lat, 99)),
                   "max_ms": float(np.max(lat)),
                   "asap_p50_ms": float(np.percentile(lat_fast, 50)),
                   "asap_p99_ms": float(np.percentile(lat_fast, 99)),
                   "peak_rss_mb": rss_on, "rss_before_mb": rss0,
                   "peak_tree_pss_mb": mem[0], "tree_pss_before_mb": pss0,
                   "processes": mem[1],
                   **m_on,
                   "mpjpe_ps_newest_mm": m_new["mpjpe_ps_mm"],
                   "mpjpe_pst_newest_mm": m_new["mpjpe_pst_mm"],
                   **_cam_metrics(session, on.camera_trajectories),
                   "late_camera_frames": on.graph_stats.get("late_camera_frames", 0)},
        "offline": {**_joint_metrics(session, off.joints.joints_w, off.joints.track_ids),
                    **_cam_metrics(session, off.camera_trajectories),
                    "seconds": off.timings_s.get("graph_s", float("nan"))},
    }


def run_online_benchmark(scene: str, persons: int, cameras: list[int], frames: int,
                         seeds: list[int], params: PipelineParams = PipelineParams()) -> dict:
    """Online (streaming PCM + fixed-lag estimator) vs offline smoothing, same sessions.
    Each (session, camera count) runs in a forked child where it can (so each starts from
    the same process, not from one holding the memory of the runs before it: the 4-camera
    stream ran 2.49x instead of 2.72x real time after the 1- and 2-camera runs)."""
    rows = []
    for s in seeds:
        session = _simulate(scene, persons, max(cameras), frames, s)
        for C in cameras:
            if can_fork():
                rows.append(Forked(lambda C=C, ses=session, s=s: _online_row(ses, C, s, params),
                                   nice=0).result(raise_errors=True))
            else:
                rows.append(_online_row(session, C, s, params))
    by_c = {}
    for C in cameras:
        rs = [r for r in rows if r["cameras"] == C]
        by_c[f"c{C}"] = {"online": _mean_dicts([r["online"] for r in rs]),
                         "offline": _mean_dicts([r["offline"] for r in rs])}
    top = by_c[f"c{max(cameras)}"]
    return {"scene": scene, "persons": persons, "frames": frames, "seeds": seeds,
            "online": top["online"], "offline": top["offline"], "by_cameras": by_c, "rows": rows}
