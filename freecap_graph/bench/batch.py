"""``freecap bench batch``: what distributing buys, on simulated data.

Two measurements:

- **Batch throughput.** ``sessions`` simulated sessions through the whole default pipeline
  (``run_batch``) on a fresh local cluster of 1, then 2, ... worker processes; sessions per
  minute for each. Before the clock starts, every worker has run the pipeline once (so
  imports and model loading are not timed) and the sessions are simulated and written.
  The workers' CPU time is reported too: cores used = CPU time / wall time, which shows
  when the machine, not the batch, is the limit.
- **Long session.** For each length, one simulated session (default: 10 people, 2
  cameras); PCM and the graph problem are built once, then the offline graph is solved
  (a) in one ``solve_offline`` call in a fresh process and (b) by ``solve_chunked`` on a
  fresh local cluster. Wall time and peak resident memory (``VmHWM``) of the solving
  processes are reported for both, with the baseline each process had before solving, and
  how far the stitched result is from the single one.

    freecap bench batch [--sessions 8] [--scene tiny] [--frames 60] [--workers 1 2] [--repeats 2]
                        [--long-seconds 10 20] [--long-persons 10] [--long-cameras 2]
                        [--chunk-s 30] [--overlap-s 5] [--chunk-workers 2]
                        [--single-max-s S] [--skip-throughput] [--skip-long]
                        [--work-dir DIR] [--json OUT.json]
"""

from __future__ import annotations

import dataclasses
import logging
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from freecap_graph.offline.chunked import DEFAULT_CHUNKS, ChunkParams

log = logging.getLogger(__name__)

Progress = Callable[[str], None]


# --- measured in the solving processes ------------------------------------------------

def _peak_rss_mb() -> float:
    """Peak resident memory of this process's address space (MiB).

    ``VmHWM`` from /proc, not ``ru_maxrss``: a spawned process (Dask's workers, the
    single-solve process) keeps its parent's ``ru_maxrss`` across exec, so that would
    report the benchmark driver's own memory, which holds the whole simulated session.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    import resource  # not Linux: the best there is

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _cpu_s() -> float:
    """CPU time (user + system, s) this process has used."""
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _warm_worker() -> float:
    """Import what the pipeline needs (so imports are not timed); peak RSS afterwards."""
    import gtsam  # noqa: F401

    import freecap_graph.distributed.batch
    import freecap_graph.offline.solve
    import freecap_graph.pipeline.stages  # noqa: F401

    return _peak_rss_mb()


def _warm_pipeline(session_dir: str, params) -> float:
    """The whole pipeline once on a session (loads what the first run loads: the body model,
    the SMPL regressor, ...); peak RSS afterwards."""
    from freecap_graph.distributed.batch import load_session
    from freecap_graph.pipeline.stages import run_pipeline

    run_pipeline(load_session(session_dir), "offline", params)
    return _peak_rss_mb()


def _solve_measured(problem, params) -> tuple:
    """In a fresh process: (solution, wall_s, cpu_s, peak RSS before solving, after)."""
    from freecap_graph.offline.solve import solve_offline

    base = _warm_worker()
    t0, c0 = time.perf_counter(), _cpu_s()
    sol = solve_offline(problem, params)
    return sol, time.perf_counter() - t0, _cpu_s() - c0, base, _peak_rss_mb()


# --- helpers ----------------------------------------------------------------------------

def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _cores() -> int:
    from freecap_graph.distributed.cluster import default_workers

    return default_workers()


def _simulate_sessions(root: Path, n: int, scene: str, frames: int | None, seed: int,
                       progress: Progress | None) -> list[Path]:
    from freecap_graph.io.session import write_session
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    params = load_scene_params(scene).with_overrides(frames=frames)
    dirs = []
    for i in range(n):
        d = root / f"{params.name}_{seed + i:03d}"
        if not (d / "session.yaml").is_file():
            write_session(simulate(params, seed + i), d)
        dirs.append(d)
        if progress:
            progress(f"simulated {d.name} ({i + 1}/{n})")
    return dirs


def _agreement(full, other) -> dict:
    """How far ``other`` is from ``full`` (both ``GraphSolution``)."""
    Jf, Jo = full.joints.joints_w, other.joints.joints_w
    fin_f = np.isfinite(Jf).all((-1, -2))
    both = fin_f & np.isfinite(Jo).all((-1, -2))
    d = 1e3 * np.linalg.norm(Jf - Jo, axis=-1)[both]
    cams = {}
    for c, cid in enumerate(full.camera_ids):
        cf, co = full.cameras[c], other.cameras[c]
        v = cf.valid & co.valid
        dt = 100 * np.linalg.norm(cf.wTc[v, :3, 3] - co.wTc[v, :3, 3], axis=-1)
        cams[cid] = {"trans_median_cm": float(np.median(dt)) if dt.size else float("nan"),
                     "trans_p95_cm": float(np.percentile(dt, 95)) if dt.size else float("nan"),
                     "valid_agreement": float(np.mean(cf.valid == co.valid))}
    return {"person_states_both": int(both.sum()), "person_states_single": int(fin_f.sum()),
            "joint_median_mm": float(np.median(d)) if d.size else float("nan"),
            "joint_p95_mm": float(np.percentile(d, 95)) if d.size else float("nan"),
            "joint_max_mm": float(d.max()) if d.size else float("nan"),
            "cameras": cams}


def _mpjpe(session, problem, sol) -> dict:
    from freecap_graph.evaluation.session_eval import evaluate_joints

    r = evaluate_joints(sol.joints, session.ground_truth, 1.0 / session.lidar_rate_hz)
    return {"mpjpe_ps_mm": r.mpjpe_ps_mm, "mpjpe_pst_mm": r.mpjpe_pst_mm}


# --- the two measurements ---------------------------------------------------------------

def bench_throughput(session_dirs: Sequence[Path], params, workers: Sequence[int],
                     out_root: Path, repeats: int = 2, progress: Progress | None = None) -> dict:
    """``run_batch`` of every session on fresh local clusters of each size in ``workers``,
    ``repeats`` rounds with the sizes alternating (so that a change in the machine's other
    load hits every size alike); the best round of each size is its figure."""
    from freecap_graph.distributed.batch import plan_jobs, run_batch
    from freecap_graph.distributed.cluster import batch_client

    runs = []
    for rnd, n in ((r, n) for r in range(repeats) for n in workers):
        jobs = plan_jobs(session_dirs, out_root / f"round_{rnd}_workers_{n}")
        with batch_client(workers=n) as client:
            addrs = list(client.scheduler_info()["workers"])
            client.gather([client.submit(_warm_pipeline, str(session_dirs[0]), params,
                                         workers=[a], allow_other_workers=False, pure=False)
                           for a in addrs])
            load0 = _loadavg()
            cpu0 = client.run(_cpu_s)
            t0 = time.perf_counter()
            report = run_batch(client, jobs, "offline", params)
            wall = time.perf_counter() - t0
            cpu1 = client.run(_cpu_s)
        failed = report.count("failed")
        cpu = sum(cpu1[a] - cpu0[a] for a in cpu0 if a in cpu1)
        runs.append({"round": rnd, "workers": n, "wall_s": wall,
                     "sessions_done": report.count("done"),
                     "sessions_failed": failed, "sessions_per_min": 60.0 * len(jobs) / wall,
                     "worker_cpu_s": cpu, "cores_used": cpu / wall,
                     "loadavg_before": load0, "loadavg_after": _loadavg()})
        if progress:
            progress(f"throughput, {n} worker(s): {len(jobs)} sessions in {wall:.1f} s "
                     f"({60.0 * len(jobs) / wall:.2f} sessions/min, {failed} failed, workers "
                     f"used {cpu:.1f} CPU-s = {cpu / wall:.2f} cores)")
    by_n = {n: max(r["sessions_per_min"] for r in runs if r["workers"] == n) for n in workers}
    speedup = {f"{n}_vs_{min(by_n)}": by_n[n] / by_n[min(by_n)] for n in by_n if n != min(by_n)}
    return {"sessions": len(session_dirs), "repeats": repeats, "runs": runs,
            "best_sessions_per_min": by_n, "speedup": speedup}


def bench_long_session(length_s: float, *, scene: str = "humanm3_like", persons: int = 10,
                       cameras: int = 2, seed: int = 0, chunking: ChunkParams = DEFAULT_CHUNKS,
                       chunk_workers: int = 2, run_single: bool = True, params=None,
                       progress: Progress | None = None) -> dict:
    """Single vs chunked-parallel offline solve of one simulated session of ``length_s``."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from freecap_graph.distributed.cluster import batch_client, client_map
    from freecap_graph.offline.chunked import plan_chunks, solve_chunked
    from freecap_graph.pipeline.config import load_pipeline_params
    from freecap_graph.pipeline.stages import make_problem, run_matching
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    params = params or load_pipeline_params(None)
    scene_params = load_scene_params(scene)
    frames = round(length_s * scene_params.lidar.rate_hz)
    scene_params = scene_params.with_overrides(persons=persons, cameras=cameras, frames=frames)
    # the offline graph reads the LiDAR front-end's people, not raw points: keeping every
    # sweep's points would need ~7 GB for a 10-minute session
    scene_params = dataclasses.replace(scene_params, lidar=dataclasses.replace(
        scene_params.lidar, save_points="none"))
    t0 = time.perf_counter()
    session = simulate(scene_params, seed)
    sim_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    problem = make_problem(session, run_matching(session, params.pcm), params.graph)
    pcm_s = time.perf_counter() - t0
    chunks = plan_chunks(problem.timestamps_s, chunking)
    out = {"length_s": length_s, "scene": scene, "persons": persons, "cameras": cameras,
           "states": problem.num_states, "tracks": problem.num_people, "simulate_s": sim_s,
           "pcm_and_problem_s": pcm_s, "chunk_s": chunking.chunk_s,
           "overlap_s": chunking.overlap_s, "chunks": len(chunks),
           "chunk_states": [c.size for c in chunks]}
    if progress:
        progress(f"long {length_s:g} s: {problem.num_states} states, {problem.num_people} "
                 f"tracks, {len(chunks)} chunks (simulated in {sim_s:.0f} s, PCM {pcm_s:.0f} s)")

    with batch_client(workers=chunk_workers) as client:
        base = client.run(_warm_worker)
        cpu0 = client.run(_cpu_s)
        t0 = time.perf_counter()
        chunked = solve_chunked(problem, params.graph, chunking, map_fn=client_map(client))
        wall = time.perf_counter() - t0
        cpu1 = client.run(_cpu_s)
        peak = client.run(_peak_rss_mb)
    cpu = sum(cpu1[a] - cpu0[a] for a in cpu0 if a in cpu1)
    out["chunked"] = {"workers": chunk_workers, "wall_s": wall, "worker_cpu_s": cpu,
                      "cores_used": cpu / wall,
                      "worker_peak_rss_mb": max(peak.values()),
                      "worker_baseline_rss_mb": max(base.values()),
                      "solve_s_sum": chunked.stats["solve_s"],
                      "iterations_sum": chunked.stats["iterations"],
                      **_mpjpe(session, problem, chunked)}
    if progress:
        progress(f"long {length_s:g} s: chunked on {chunk_workers} workers {wall:.1f} s, worker "
                 f"peak {max(peak.values()):.0f} MB")
    if run_single:
        ctx = multiprocessing.get_context("spawn")
        from concurrent.futures.process import BrokenProcessPool

        t_start = time.perf_counter()
        try:
            with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
                job = pool.submit(_solve_measured, problem, params.graph)
                single, wall, cpu1, base1, peak1 = job.result()
        except (BrokenProcessPool, MemoryError) as e:
            # e.g. the kernel's OOM killer ended the solve: record it, keep the chunked result
            out["single"] = {"failed": f"{type(e).__name__}: {e}",
                             "after_s": time.perf_counter() - t_start}
            out["agreement"] = None
            if progress:
                progress(f"long {length_s:g} s: single solve failed ({out['single']['failed']})")
            return out
        out["single"] = {"wall_s": wall, "cpu_s": cpu1, "peak_rss_mb": peak1,
                         "baseline_rss_mb": base1,
                         "iterations": single.stats["iterations"],
                         "variables": single.stats["variables"],
                         **_mpjpe(session, problem, single)}
        out["agreement"] = _agreement(single, chunked)
        if progress:
            progress(f"long {length_s:g} s: single solve {wall:.1f} s, peak {peak1:.0f} MB")
    else:
        out["single"] = None
    return out


def _single_pipeline(scene_params, seed: int, params) -> dict:
    """In a fresh process: simulate the whole session and run the offline pipeline on it in
    one piece (no windows, no chunks), as for a session loaded whole."""
    from freecap_graph.evaluation.session_eval import evaluate_joints
    from freecap_graph.pipeline.stages import run_pipeline
    from freecap_graph.sim.simulate import simulate

    base = _warm_worker()
    t0 = time.perf_counter()
    session = simulate(scene_params, seed)
    sim_s = time.perf_counter() - t0
    sim_peak = _peak_rss_mb()
    t0 = time.perf_counter()
    res = run_pipeline(session, "offline", dataclasses.replace(params, run_smpl=False,
                                                               chunking=None))
    wall = time.perf_counter() - t0
    rep = evaluate_joints(res.joints, session.ground_truth, 1.0 / session.lidar_rate_hz)
    return {"simulate_s": sim_s, "pipeline_s": wall, "baseline_rss_mb": base,
            "peak_rss_after_simulation_mb": sim_peak, "peak_rss_mb": _peak_rss_mb(),
            "mpjpe_ps_mm": rep.mpjpe_ps_mm, "mpjpe_pst_mm": rep.mpjpe_pst_mm}


def bench_windowed_session(length_s: float, *, scene: str = "humanm3_like", persons: int = 10,
                           cameras: int = 2, seed: int = 0, window_s: float = 30.0,
                           overlap_s: float = 5.0, workers: int = 2, run_single: bool = True,
                           params=None, progress: Progress | None = None) -> dict:
    """A long session as windows (``sim.simulate_windows`` -> ``pipeline.windows``), the
    windows solved on a local Dask cluster, against the whole session in one process.

    The driver simulates the scene, LiDAR, cameras and stand-ins once (arrays linear in the
    length) and lays out one window at a time; the workers hold one window each."""
    from freecap_graph.distributed.cluster import batch_client, client_map
    from freecap_graph.pipeline.config import load_pipeline_params
    from freecap_graph.pipeline.windows import run_windows
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate_windows

    params = params or load_pipeline_params(None)
    sp = load_scene_params(scene)
    sp = sp.with_overrides(persons=persons, cameras=cameras,
                           frames=round(length_s * sp.lidar.rate_hz))
    sp = dataclasses.replace(sp, lidar=dataclasses.replace(sp.lidar, save_points="none"))
    out = {"length_s": length_s, "scene": scene, "persons": persons, "cameras": cameras,
           "window_s": window_s, "overlap_s": overlap_s, "workers": workers}
    import resource

    with batch_client(workers=workers) as client:
        base = client.run(_warm_worker)
        t0 = time.perf_counter()
        t_sim = [0.0]

        def windows():
            it = simulate_windows(sp, seed, window_s, overlap_s)
            while True:
                a = time.perf_counter()
                w = next(it, None)
                t_sim[0] += time.perf_counter() - a
                if w is None:
                    return
                yield w

        stitched, results = run_windows(windows(), params, client_map(client),
                                        batch=2 * workers)
        wall = time.perf_counter() - t0
        peak = client.run(_peak_rss_mb)
    out["windowed"] = {
        "windows": len(results), "wall_s": wall, "simulate_s": t_sim[0],
        "solve_wall_s": wall - t_sim[0],
        "window_pipeline_s_sum": float(sum(sum(r.timings_s.values()) for r in results)),
        "worker_peak_rss_mb": max(peak.values()), "worker_baseline_rss_mb": max(base.values()),
        "driver_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "tracks": len(stitched.tracks), "mpjpe_ps_mm": stitched.mpjpe_ps_mm,
        "mpjpe_pst_mm": stitched.mpjpe_pst_mm, "coverage": stitched.coverage}
    if progress:
        w = out["windowed"]
        progress(f"windowed {length_s:g} s: {w['windows']} windows, {wall:.0f} s "
                 f"(simulation {t_sim[0]:.0f} s), worker peak {w['worker_peak_rss_mb']:.0f} MB, "
                 f"driver peak {w['driver_peak_rss_mb']:.0f} MB, PS {w['mpjpe_ps_mm']:.1f} mm")
    out["single"] = None
    if run_single:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures.process import BrokenProcessPool

        ctx = multiprocessing.get_context("spawn")
        t0 = time.perf_counter()
        try:
            with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
                out["single"] = pool.submit(_single_pipeline, sp, seed, params).result()
        except (BrokenProcessPool, MemoryError) as e:
            out["single"] = {"failed": f"{type(e).__name__}: {e}",
                             "after_s": time.perf_counter() - t0}
        if progress:
            progress(f"single {length_s:g} s: {out['single']}")
    return out


def run_batch_benchmark(*, sessions: int = 8, scene: str = "tiny", frames: int | None = 60,
                        workers: Sequence[int] = (1, 2), repeats: int = 2,
                        long_seconds: Sequence[float] = (10.0,),
                        long_scene: str = "humanm3_like", long_persons: int = 10,
                        long_cameras: int = 2, chunking: ChunkParams = DEFAULT_CHUNKS,
                        chunk_workers: int = 2, single_max_s: float | None = None,
                        throughput: bool = True, long: bool = True, seed: int = 0,
                        work_dir: str | os.PathLike | None = None, windowed: bool = False,
                        progress: Progress | None = None) -> dict:
    """Both measurements; a JSON-ready dict.

    Args:
        sessions, scene, frames: the throughput sessions (simulated with seeds
            ``seed``.. ``seed + sessions - 1``).
        workers, repeats: local cluster sizes to time the batch on, and rounds of them.
        long_seconds: lengths of the long sessions.
        long_scene, long_persons, long_cameras: their scene.
        chunking, chunk_workers: how they are chunked, on how many workers.
        single_max_s: no single solve for sessions longer than this (None: always).
        work_dir: where sessions and results go (a temporary folder if None).
    """
    from freecap_graph.pipeline.config import load_pipeline_params

    params = load_pipeline_params(None)
    result: dict = {"machine": {"cores": _cores(), "cpu_count": os.cpu_count(),
                                "loadavg_start": _loadavg()},
                    "pipeline_config": "configs/pipeline/default.yaml"}
    with tempfile.TemporaryDirectory(prefix="freecap_bench_batch_") as tmp:
        root = Path(work_dir) if work_dir else Path(tmp)
        if throughput:
            dirs = _simulate_sessions(root / "sessions", sessions, scene, frames, seed, progress)
            result["throughput"] = {"scene": scene, "frames": frames,
                                    **bench_throughput(dirs, params, workers, root / "results",
                                                       repeats, progress)}
        if long and windowed:
            result["windowed"] = [
                bench_windowed_session(L, scene=long_scene, persons=long_persons,
                                       cameras=long_cameras, seed=seed,
                                       window_s=chunking.chunk_s, overlap_s=chunking.overlap_s,
                                       workers=chunk_workers, params=params,
                                       run_single=single_max_s is None or L <= single_max_s,
                                       progress=progress)
                for L in long_seconds]
        elif long:
            result["long"] = [
                bench_long_session(L, scene=long_scene, persons=long_persons,
                                   cameras=long_cameras, seed=seed, chunking=chunking,
                                   chunk_workers=chunk_workers, params=params,
                                   run_single=single_max_s is None or L <= single_max_s,
                                   progress=progress)
                for L in long_seconds]
    result["machine"]["loadavg_end"] = _loadavg()
    return result


# --- CLI ----------------------------------------------------------------------------------

def register_bench_batch(bench_sub) -> None:
    """Add ``batch`` to ``freecap bench``'s sub-commands."""
    p = bench_sub.add_parser("batch", help="batch throughput on 1..N workers; chunked vs "
                                           "single offline solve of a long session")
    p.add_argument("--sessions", type=int, default=8)
    p.add_argument("--scene", default="tiny", help="throughput sessions: preset or YAML")
    p.add_argument("--frames", type=int, default=60, help="throughput sessions: LiDAR frames")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeats", type=int, default=2, help="rounds over --workers (best kept)")
    p.add_argument("--long-seconds", type=float, nargs="+", default=[10.0])
    p.add_argument("--long-scene", default="humanm3_like")
    p.add_argument("--long-persons", type=int, default=10)
    p.add_argument("--long-cameras", type=int, default=2)
    p.add_argument("--windowed", action="store_true",
                   help="long sessions as windows (simulate_windows + pipeline.windows: "
                        "memory flat in length) instead of one simulated session chunked "
                        "in the graph; --chunk-s/--overlap-s are the window lengths")
    p.add_argument("--chunk-s", type=float, default=30.0)
    p.add_argument("--overlap-s", type=float, default=5.0)
    p.add_argument("--chunk-workers", type=int, default=2)
    p.add_argument("--single-max-s", type=float,
                   help="skip the single solve for sessions longer than this")
    p.add_argument("--skip-throughput", action="store_true")
    p.add_argument("--skip-long", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--work-dir", help="keep sessions and results here (default: temporary)")
    p.add_argument("--json", help="write the figures here")
    p.set_defaults(func=run_bench_batch_cmd)


def _f(x, nd: int = 1) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def _not_run_line(label: str, single: dict | None) -> str:
    """The report line of a one-process run that was skipped (None) or failed."""
    if single is None:
        return f"  {label:<9}not run (--single-max-s)"
    return f"  {label:<9}failed after {_f(single['after_s'])} s: {single['failed']}"


def run_bench_batch_cmd(args) -> int:

    from freecap_graph.distributed.cluster import quiet_dask_logs
    from freecap_graph.io.errors import InputError

    try:
        chunking = ChunkParams(args.chunk_s, args.overlap_s)
    except ValueError as e:
        raise InputError("--chunk-s/--overlap-s", f"{args.chunk_s}/{args.overlap_s}", str(e)) \
            from None
    if logging.getLogger().level > logging.DEBUG:
        quiet_dask_logs()
    res = run_batch_benchmark(
        sessions=args.sessions, scene=args.scene, frames=args.frames, workers=args.workers,
        repeats=args.repeats,
        long_seconds=args.long_seconds, long_scene=args.long_scene,
        long_persons=args.long_persons, long_cameras=args.long_cameras, chunking=chunking,
        chunk_workers=args.chunk_workers, single_max_s=args.single_max_s,
        throughput=not args.skip_throughput, long=not args.skip_long, seed=args.seed,
        work_dir=args.work_dir, windowed=args.windowed, progress=lambda msg: log.info("%s", msg))
    if args.json:
        from freecap_graph.io.jsonio import write_json

        write_json(args.json, res)
    m = res["machine"]
    print(f"machine: {m['cores']} cores, load average {m['loadavg_start']} -> {m['loadavg_end']}")
    if "throughput" in res:
        t = res["throughput"]
        print(f"batch throughput, {t['sessions']} x {t['scene']} ({t['frames']} frames), "
              "full default pipeline:")
        for r in t["runs"]:
            print(f"  round {r['round']}, {r['workers']} worker(s): "
                  f"{_f(r['sessions_per_min'], 2)} sessions/min ({_f(r['wall_s'])} s, "
                  f"{r['sessions_failed']} failed, {_f(r['cores_used'], 2)} cores used, load "
                  f"average {r['loadavg_before']})")
        print("  best: " + ", ".join(f"{n} worker(s) {_f(v, 2)} sessions/min"
                                     for n, v in t["best_sessions_per_min"].items()))
        for k, v in t["speedup"].items():
            print(f"  speedup {k.replace('_', ' ')}: {_f(v, 2)}x")
    for L in res.get("windowed", []):
        w, s1 = L["windowed"], L["single"]
        print(f"long session {L['length_s']:g} s as {w['windows']} windows of {L['window_s']:g} s "
              f"(overlap {L['overlap_s']:g} s) on {L['workers']} workers: {_f(w['wall_s'])} s "
              f"({_f(w['simulate_s'])} s simulating), worker peak {_f(w['worker_peak_rss_mb'], 0)}"
              f" MB, driver peak {_f(w['driver_peak_rss_mb'], 0)} MB, MPJPE PS "
              f"{_f(w['mpjpe_ps_mm'])} / PST {_f(w['mpjpe_pst_mm'])} mm")
        if s1 is None or "failed" in s1:
            print(_not_run_line("whole", s1))
        else:
            print(f"  whole    1 process: simulate {_f(s1['simulate_s'])} s + pipeline "
                  f"{_f(s1['pipeline_s'])} s, peak {_f(s1['peak_rss_mb'], 0)} MB (after "
                  f"simulating {_f(s1['peak_rss_after_simulation_mb'], 0)} MB), MPJPE PS "
                  f"{_f(s1['mpjpe_ps_mm'])} / PST {_f(s1['mpjpe_pst_mm'])} mm")
    for L in res.get("long", []):
        c, s = L["chunked"], L["single"]
        print(f"long session {L['length_s']:g} s ({L['persons']} people, {L['cameras']} "
              f"cameras, {L['states']} states, {L['tracks']} tracks):")
        print(f"  chunked  {L['chunks']} x <= {L['chunk_s']:g} s (overlap {L['overlap_s']:g} s) "
              f"on {c['workers']} workers: {_f(c['wall_s'])} s ({_f(c['cores_used'], 2)} cores "
              f"used), worker peak "
              f"{_f(c['worker_peak_rss_mb'], 0)} MB (baseline {_f(c['worker_baseline_rss_mb'], 0)}"
              f" MB), MPJPE PS {_f(c['mpjpe_ps_mm'])} mm")
        if s is None or "failed" in s:
            print(_not_run_line("single", s))
        else:
            a = L["agreement"]
            print(f"  single   1 process: {_f(s['wall_s'])} s, peak {_f(s['peak_rss_mb'], 0)} MB "
                  f"(baseline {_f(s['baseline_rss_mb'], 0)} MB), MPJPE PS "
                  f"{_f(s['mpjpe_ps_mm'])} mm")
            print(f"  chunked vs single: joints median {_f(a['joint_median_mm'])} mm, p95 "
                  f"{_f(a['joint_p95_mm'])} mm; cameras median "
                  + ", ".join(f"{k} {_f(v['trans_median_cm'])} cm"
                              for k, v in a["cameras"].items()))
    return 0
