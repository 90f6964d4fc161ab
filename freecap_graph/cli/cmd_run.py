"""``freecap run SESSION --mode offline|online --out RESULT_DIR``: the whole pipeline.

``--out`` is checked before any work (a folder or a path that can become one, its parent
writable, holding only a result's files) and locked for the whole run (``.RESULT_DIR.lock``:
a second run on it exits 2 at once). The result is written whole or not at all; a rerun
keeps the result it replaces as ``RESULT_DIR.prev`` (``pipeline.outputs``).
"""

from __future__ import annotations

import logging
from contextlib import contextmanager


def register(sub) -> None:
    p = sub.add_parser("run", help="run PCM, the factor graph and write results")
    p.add_argument("session", help="session folder")
    p.add_argument("--mode", choices=("offline", "online"), default="offline")
    p.add_argument("--config", default=None, help="pipeline YAML (default configs/pipeline/default.yaml)")
    p.add_argument("--out", required=True,
                   help="result folder, written whole; a rerun keeps the one it replaces as "
                        "OUT.prev")
    p.add_argument("--uncertainty", action="store_true",
                   help="offline: per-joint marginal sigma (conditional on the cameras; slow, "
                        "about 10 ms per person-frame here)")
    p.add_argument("--oracle", action="store_true",
                   help="use ground-truth camera poses and associations (calibrated upper bound)")
    p.add_argument("--frontend", choices=("standin", "learned"), default=None,
                   help="learned: LiDAR people tracked in the raw scans and posed by the "
                        "learned LiDAR network (the session's lidar_people are ignored); "
                        "default: standin, or learned for a session with raw scans only "
                        "(an imported recording)")
    p.add_argument("--windows", action="store_true",
                   help="SESSION is a folder of window sessions (w000, w001, ...: "
                        "'freecap simulate --window-s'); solve each, stitch by track id "
                        "(offline only; memory flat in session length)")
    p.add_argument("--workers", type=int, default=None,
                   help="offline: processes for PCM's cameras (beside the graph build) and "
                        "for the chunks of a long session (see 'chunking' in the pipeline "
                        "config); forked children, or a local Dask cluster where fork is not "
                        "available (default: the cores this process may use)")
    p.add_argument("--scheduler", default=None,
                   help="offline: solve the chunks on this Dask scheduler (tcp://HOST:PORT)")
    p.add_argument("--allow-outside-paths", action="store_true",
                   help="let the session's manifest name files outside its folder ('..', "
                        "absolute paths, symlinks leaving it); refused by default")
    p.set_defaults(func=run)


@contextmanager
def _chunk_map(args):
    """``map`` for the chunks of a long offline session: in this process, in forked
    children (``--workers``), or on Dask (``--scheduler``, or no fork)."""
    from freecap_graph.core.forked import can_fork, fork_map, usable_cores

    if args.workers is None:
        args.workers = usable_cores()
    if args.workers < 1:
        from freecap_graph.io.errors import InputError
        raise InputError("--workers", str(args.workers), "must be at least 1")

    if args.mode != "offline" or (args.workers == 1 and not args.scheduler):
        yield map
        return
    if not args.scheduler and can_fork():
        yield fork_map(args.workers)
        return
    from freecap_graph.distributed.cluster import batch_client, client_map, quiet_dask_logs

    if logging.getLogger().level > logging.DEBUG:
        quiet_dask_logs()
    with batch_client(args.scheduler, args.workers if not args.scheduler else None) as client:
        yield client_map(client)


def _run_windows(args, params) -> int:
    from freecap_graph.io.errors import InputError
    from freecap_graph.io.session import read_session
    from freecap_graph.pipeline.outputs import write_windows_result
    from freecap_graph.pipeline.windows import run_windows

    if args.mode != "offline" or args.oracle or args.uncertainty:
        raise InputError(args.session, "--windows", "windows run offline only (no --mode "
                         "online, --oracle, --uncertainty)")
    from pathlib import Path

    dirs = sorted(d for d in Path(args.session).glob("w[0-9][0-9][0-9]") if d.is_dir())
    if not dirs:
        raise InputError(args.session, "windows", "no window folders w000, w001, ... inside")
    log = logging.getLogger("freecap.run")
    if args.frontend is None:  # a window without LiDAR people (raw scans only): learned
        first = read_session(dirs[0], load_scans=False, allow_outside=args.allow_outside_paths)
        args.frontend = "learned" if first.lidar_people_pending else "standin"
    raw, outside = args.frontend == "learned", args.allow_outside_paths
    import hashlib

    from freecap_graph.pipeline.outputs import session_content_hash

    with _chunk_map(args) as map_fn:
        stitched, results = run_windows((read_session(d, load_scans=raw, allow_outside=outside)
                                         for d in dirs),
                                        params, map_fn, frontend=args.frontend)
    sha = hashlib.sha256("".join(f"{d.name}:{session_content_hash(d)}\n" for d in dirs)
                         .encode()).hexdigest()
    if results:
        log.info("%d windows, %d tracks; MPJPE PS %.1f mm, PST %.1f mm", len(results),
                 len(stitched.tracks), stitched.mpjpe_ps_mm, stitched.mpjpe_pst_mm)
    log.info("wrote %s", write_windows_result(stitched, results, args.out,
                                              Path(args.session).name, sha))
    return 0


def run(args) -> int:
    from freecap_graph.io.atomic import check_out_folder, folder_lock
    from freecap_graph.pipeline.outputs import RESULT_ENTRIES

    args.out = str(check_out_folder(args.out, RESULT_ENTRIES))  # before any work
    with folder_lock(args.out):
        return _run(args)


def _run(args) -> int:
    from tqdm import tqdm

    from freecap_graph.evaluation.session_eval import evaluate_result
    from freecap_graph.io.session import read_session
    from freecap_graph.pipeline.config import load_pipeline_params
    from freecap_graph.pipeline.outputs import session_content_hash, write_result
    from freecap_graph.pipeline.stages import run_pipeline

    log = logging.getLogger("freecap.run")
    import dataclasses

    params = load_pipeline_params(args.config)
    if args.windows:
        return _run_windows(args, params)
    if args.uncertainty:
        params = dataclasses.replace(params, uncertainty=True)
    from freecap_graph.pipeline.frontends import apply_frontend

    session = read_session(args.session, load_scans=args.frontend == "learned",
                           allow_outside=args.allow_outside_paths)
    sha = session_content_hash(args.session)  # the folder read_session has just checked
    if args.frontend is None:
        args.frontend = "learned" if session.lidar_people_pending else "standin"
        if session.lidar_people_pending:
            log.info("%s has raw LiDAR scans only (a recording): --frontend learned",
                     args.session)
    session = apply_frontend(session, args.frontend)
    if args.oracle and session.ground_truth is None:
        from freecap_graph.io.errors import InputError
        raise InputError(args.session, "ground_truth", "--oracle needs a session with ground truth")
    quiet = logging.getLogger().level > logging.INFO
    bar = tqdm(desc=f"{args.mode} graph", unit="step", disable=quiet)
    with _chunk_map(args) as map_fn:
        result = run_pipeline(session, args.mode, params,
                              progress=lambda stage, n: bar.update(n), oracle=args.oracle,
                              map_fn=map_fn, workers=args.workers if args.mode == "offline" else 1)
    bar.close()
    report = None
    if session.ground_truth is not None:
        report = evaluate_result(result.joints, result.camera_trajectories, session.ground_truth,
                                 session.lidar_rate_hz)
        j = report["joints"]
        log.info("MPJPE PS %.1f mm, PST %.1f mm; camera ATE %.1f cm", j["mpjpe_ps_mm"],
                 j["mpjpe_pst_mm"], report.get("cam_ate_cm", float("nan")))
    out = write_result(result, session, args.out, report, session_sha256=sha,
                       quality=params.quality)
    _log_quality(log, result, session, params.quality)
    log.info("wrote %s", out)
    return 0


def _log_quality(log, result, session, quality) -> None:
    """One line per camera (its status and reasons) and one for the tracks' confidences."""
    from freecap_graph.pipeline.outputs import quality_report

    flags = quality_report(result, [c.camera_id for c in session.cameras], quality)
    for cid, c in flags["camera_status"].items():
        level = logging.INFO if c["status"] == "ok" else logging.WARNING
        log.log(level, "camera %s: %s%s", cid, c["status"],
                f" ({'; '.join(c['reasons'])})" if c["reasons"] else "")
    tracks = flags["track_confidence"]
    if tracks:
        log.info("association confidence per track: %s", "; ".join(
            f"{t} " + ", ".join(f"{cid} {v:.2f}" for cid, v in row.items())
            for t, row in tracks.items()))
