"""``freecap batch SESSIONS_GLOB --out DIR``: ``freecap run`` on many sessions, in parallel.

    freecap batch 'data/*' --out results [--scheduler tcp://HOST:PORT] [--workers N]
                  [--mode offline|online] [--config pipeline.yaml] [--oracle]
                  [--uncertainty] [--retries R] [--connect-timeout-s S]

Results of session S go to DIR/S (as ``freecap run`` writes them); DIR/batch_report.json
records every session's outcome (done, skipped, failed with its reason). A rerun skips the
sessions whose results are complete; a redone session's old folder is kept as DIR/S.prev.
DIR is checked before any work and locked for the whole batch (``.DIR.lock``: a second
batch on it exits 2); each session's folder is written whole, under its own lock. Exit code 0 when no session failed, 1 otherwise, 2 on
bad input (no session folder matched, bad config, unreachable scheduler).

Workers read the sessions and write the results themselves: with ``--scheduler``, they must
see the same paths as this machine (a shared file system).
"""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("batch", help="run the pipeline on many sessions (Dask; local or a "
                                     "given scheduler)")
    p.add_argument("sessions", nargs="+", metavar="SESSIONS_GLOB",
                   help="session folders or glob patterns (quote them: 'data/*')")
    p.add_argument("--out", required=True,
                   help="results folder: one sub-folder per session (a redone one's old "
                        "folder is kept as NAME.prev)")
    p.add_argument("--scheduler", help="Dask scheduler address (tcp://HOST:PORT); default: a "
                                       "local cluster")
    p.add_argument("--workers", type=int,
                   help="local cluster: worker processes (default: one per core)")
    p.add_argument("--mode", choices=("offline", "online"), default="offline")
    p.add_argument("--config", default=None,
                   help="pipeline YAML (default configs/pipeline/default.yaml)")
    p.add_argument("--oracle", action="store_true",
                   help="ground-truth camera poses and associations (calibrated upper bound)")
    p.add_argument("--uncertainty", action="store_true",
                   help="offline: per-joint marginal sigma (slow), as in freecap run")
    p.add_argument("--retries", type=int, default=1,
                   help="reruns of a stage that raised (lost workers are handled anyway)")
    p.add_argument("--connect-timeout-s", type=float, default=5.0,
                   help="how long to wait for --scheduler to answer")
    p.set_defaults(func=run)


def run(args) -> int:
    from freecap_graph.io.atomic import check_out_folder, folder_lock

    args.out = str(check_out_folder(args.out))  # before any work
    with folder_lock(args.out):
        return _run(args)


def _run(args) -> int:
    import dataclasses

    from tqdm import tqdm

    from freecap_graph.distributed.batch import (
        BATCH_REPORT,
        STAGES,
        find_sessions,
        plan_jobs,
        run_batch,
    )
    from freecap_graph.distributed.cluster import batch_client, quiet_dask_logs
    from freecap_graph.pipeline.config import load_pipeline_params

    log = logging.getLogger("freecap.batch")
    params = load_pipeline_params(args.config)
    if args.uncertainty:
        params = dataclasses.replace(params, uncertainty=True)
    jobs = plan_jobs(find_sessions(args.sessions), args.out)
    out = Path(args.out)
    if args.scheduler and args.workers is not None:
        log.warning("--workers is ignored with --scheduler (the scheduler's workers are used)")
    quiet = logging.getLogger().level > logging.INFO
    if logging.getLogger().level > logging.DEBUG:  # Dask's own INFO lines drown the bar
        quiet_dask_logs()
    with batch_client(args.scheduler, args.workers, args.connect_timeout_s) as client:
        out.mkdir(parents=True, exist_ok=True)
        n_workers = len(client.scheduler_info().get("workers", {}))
        bar = tqdm(total=len(jobs), desc=f"batch ({n_workers} workers)", unit="session",
                   disable=quiet)
        last_stage: dict[str, str] = {}

        def on_stage(name: str, stage: str) -> None:
            last_stage[name] = stage
            # sessions by what they are doing now: the stage after the last finished one
            doing = Counter(STAGES[STAGES.index(s) + 1] for s in last_stage.values()
                            if s != STAGES[-1])
            bar.set_postfix({s: doing[s] for s in STAGES[1:] if doing[s]}, refresh=True)

        def on_session(o) -> None:
            last_stage.pop(o.name, None)
            if o.status == "failed":
                line = f"{o.name}: failed in {o.stage}: {o.reason}"
            elif o.status == "skipped":
                line = f"{o.name}: skipped (complete result in {o.result_dir})"
            else:
                t = sum((o.timings_s or {}).values())
                m = o.metrics or {}
                extra = (f", MPJPE PS {m['mpjpe_ps_mm']:.1f} mm, camera ATE "
                         f"{m['cam_ate_cm']:.1f} cm") if m.get("mpjpe_ps_mm") is not None \
                    else ""
                line = f"{o.name}: done ({t:.1f} s of pipeline{extra})"
            if quiet:
                if o.status == "failed":
                    log.warning(line)
            else:
                bar.write(line)
            bar.update(1)

        report = run_batch(client, jobs, args.mode, params, oracle=args.oracle,
                           retries=args.retries, report_path=out / BATCH_REPORT,
                           on_stage=on_stage, on_session=on_session)
        bar.close()
    msg = (f"{len(jobs)} sessions: {report.count('done')} done, {report.count('skipped')} "
           f"skipped, {report.count('failed')} failed in {report.wall_s:.1f} s; report "
           f"{out / BATCH_REPORT}")
    (log.warning if report.count("failed") else log.info)(msg)
    return 1 if report.count("failed") else 0
