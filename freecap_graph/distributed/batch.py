"""Many sessions through the pipeline, as Dask tasks.

Each session is four tasks, chained; each is one of the pipeline's own functions (or a
one-line wrapper of it), so the distributed run computes exactly what ``freecap run``
does::

    load_session(dir) -> run_pipeline(session, mode, params) -> evaluate_session(session,
    result) -> write_session_result(result, session, out, report)

``eager_session`` makes the same four calls in this process: the reference the
distributed result is tested against.

Results go to OUT/<session folder name>/ through ``pipeline.outputs.write_result`` (the
folder whole or not at all, under its lock, with the session's content hash; a redone
session's old folder is kept as OUT/<name>.prev). A session whose result is complete (a valid
``result.json`` for this mode and every file it lists) is skipped; any other is (re)done.
A session that fails is recorded with its stage and reason, and the batch goes on. A
worker that dies mid-task loses nothing: the scheduler reruns the tasks it held on other
workers (up to ``distributed.scheduler.allowed-failures`` deaths per task, then
``KilledWorker``), and a task that raises is retried ``retries`` times.
OUT/batch_report.json is rewritten, atomically, each time a session finishes.
"""

from __future__ import annotations

import glob
import json
import logging
import os
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

from freecap_graph.core.types import Session
from freecap_graph.io.atomic import atomic_write_text
from freecap_graph.io.errors import InputError
from freecap_graph.io.jsonio import to_jsonable
from freecap_graph.pipeline.stages import PipelineParams, PipelineResult, run_pipeline

log = logging.getLogger(__name__)

STAGES = ("read", "run", "evaluate", "write")
_DEFAULT_PARAMS = PipelineParams()
BATCH_REPORT = "batch_report.json"
Status = Literal["done", "skipped", "failed"]


@dataclass(frozen=True)
class SessionJob:
    """One session of a batch: its folder and the folder its results go to."""

    name: str
    session_dir: Path
    result_dir: Path


@dataclass(frozen=True)
class WriteSummary:
    """What the write task hands back (small: the results themselves stay on disk).

    Attributes:
        result_dir: where the results are.
        timings_s: the pipeline's stage -> wall time (s).
        metrics: headline metrics when the session has ground truth: mpjpe_ps_mm,
            mpjpe_pst_mm, cam_ate_cm.
    """

    result_dir: str
    timings_s: dict
    metrics: dict | None


@dataclass(frozen=True)
class SessionOutcome:
    """How one session of a batch ended.

    Attributes:
        status: done (computed now), skipped (complete result found), failed.
        stage: failed only, the stage that raised (read, run, evaluate, write).
        reason: failed only, ``ExceptionType: message`` (first line).
        timings_s, metrics: done only, from ``WriteSummary``.
    """

    name: str
    session_dir: str
    result_dir: str
    status: Status
    stage: str | None = None
    reason: str | None = None
    timings_s: dict | None = None
    metrics: dict | None = None


@dataclass(frozen=True)
class BatchReport:
    """A batch's outcome, one entry per session in job order; ``wall_s`` in seconds."""

    mode: str
    wall_s: float
    outcomes: tuple[SessionOutcome, ...]

    def count(self, status: Status) -> int:
        return sum(o.status == status for o in self.outcomes)

    def to_json(self) -> dict:
        return {"mode": self.mode, "wall_s": self.wall_s,
                "counts": {s: self.count(s) for s in ("done", "skipped", "failed")},
                "sessions": [asdict(o) for o in self.outcomes]}


# --- the stage functions (each one Dask task) --------------------------------------------

def load_session(session_dir: str | os.PathLike) -> Session:
    """Read a session folder (raw scans are not needed by the pipeline)."""
    from freecap_graph.io.session import read_session

    return read_session(session_dir, load_scans=False)


def evaluate_session(session: Session, result: PipelineResult) -> dict | None:
    """Every metric against ground truth, or None when the session has none."""
    from freecap_graph.evaluation.session_eval import evaluate_result

    if session.ground_truth is None:
        return None
    return evaluate_result(result.joints, result.camera_trajectories, session.ground_truth,
                           session.lidar_rate_hz)


def write_session_result(result: PipelineResult, session: Session,
                         result_dir: str | os.PathLike, report: dict | None,
                         session_dir: str | os.PathLike | None = None) -> WriteSummary:
    """``write_result`` (the folder whole, with ``session_dir``'s content hash when given)
    and a summary for the batch report."""
    from freecap_graph.pipeline.outputs import session_content_hash, write_result

    sha = session_content_hash(session_dir) if session_dir is not None else None
    out = write_result(result, session, result_dir, report, session_sha256=sha)
    metrics = None
    if report is not None:
        j = report["joints"]
        metrics = {"mpjpe_ps_mm": j["mpjpe_ps_mm"], "mpjpe_pst_mm": j["mpjpe_pst_mm"],
                   "cam_ate_cm": report.get("cam_ate_cm", float("nan"))}
    return WriteSummary(str(out), dict(result.timings_s), metrics)


def eager_session(job: SessionJob, mode: str = "offline",
                  params: PipelineParams = _DEFAULT_PARAMS, oracle: bool = False
                  ) -> WriteSummary:
    """The four stages of one session, called directly in this process."""
    session = load_session(job.session_dir)
    result = run_pipeline(session, mode, params, oracle=oracle)
    report = evaluate_session(session, result)
    return write_session_result(result, session, job.result_dir, report, job.session_dir)


def session_graph(job: SessionJob, mode: str = "offline",
                  params: PipelineParams = _DEFAULT_PARAMS, oracle: bool = False,
                  token: str | None = None) -> dict:
    """The four stages of one session as ``dask.delayed`` objects, by stage name.

    Keys are ``<stage>-<session>-<token>`` (``token`` keeps two batches on one scheduler
    apart; random if None).
    """
    from dask import delayed

    k = f"{job.name}-{token or uuid.uuid4().hex[:8]}"
    session = delayed(load_session)(str(job.session_dir), dask_key_name=f"read-{k}")
    result = delayed(run_pipeline)(session, mode, params, oracle=oracle,
                                   dask_key_name=f"run-{k}")
    report = delayed(evaluate_session)(session, result, dask_key_name=f"evaluate-{k}")
    written = delayed(write_session_result)(result, session, str(job.result_dir), report,
                                            str(job.session_dir), dask_key_name=f"write-{k}")
    return {"read": session, "run": result, "evaluate": report, "write": written}


# --- planning ------------------------------------------------------------------------------

def find_sessions(patterns: str | Sequence[str]) -> list[Path]:
    """Folders matched by one or more glob patterns (or plain paths), sorted, deduplicated.

    Raises:
        InputError: a pattern matches no folder.
    """
    if isinstance(patterns, str):
        patterns = [patterns]
    found: dict[Path, None] = {}
    for pat in patterns:
        hits = sorted(Path(p) for p in glob.glob(os.path.expanduser(pat)) if Path(p).is_dir())
        if not hits:
            raise InputError(pat, "SESSIONS_GLOB", "matches no folder")
        for h in hits:
            found.setdefault(h.resolve(), None)
    return list(found)


def plan_jobs(session_dirs: Sequence[Path], out_root: str | os.PathLike) -> tuple[SessionJob, ...]:
    """One job per session folder; results in ``out_root/<folder name>``.

    Raises:
        InputError: two sessions share a folder name (their results would collide).
    """
    out = Path(out_root)
    seen: dict[str, Path] = {}
    jobs = []
    for d in session_dirs:
        d = Path(d)
        if d.name in seen:
            raise InputError(d, "SESSIONS_GLOB", f"folder name {d.name!r} also used by "
                                                 f"{seen[d.name]}; results would collide")
        seen[d.name] = d
        jobs.append(SessionJob(d.name, d, out / d.name))
    return tuple(jobs)


def result_is_complete(result_dir: str | os.PathLike, mode: str | None = None) -> bool:
    """True if ``result_dir`` holds a finished result (of ``mode``, when given): its
    ``result.json`` parses, has the expected format and version, and lists only files that
    exist."""
    from freecap_graph.pipeline.outputs import RESULT_FORMAT, RESULT_MANIFEST, RESULT_VERSION

    root = Path(result_dir)
    try:
        manifest = json.loads((root / RESULT_MANIFEST).read_text())
    except (OSError, ValueError):
        return False
    if not isinstance(manifest, dict) or manifest.get("format") != RESULT_FORMAT \
            or manifest.get("version") != RESULT_VERSION:
        return False
    if mode is not None and manifest.get("mode") != mode:
        return False
    files = manifest.get("files")
    if not isinstance(files, list) or not files:
        return False
    return all(isinstance(f, str) and (root / f).is_file() for f in files)


# --- running -------------------------------------------------------------------------------

def write_batch_report(report: BatchReport, path: str | os.PathLike) -> None:
    atomic_write_text(path, json.dumps(to_jsonable(report.to_json()), indent=2) + "\n")




def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def run_batch(client, jobs: Sequence[SessionJob], mode: str = "offline",
              params: PipelineParams = _DEFAULT_PARAMS, *, oracle: bool = False,
              retries: int = 1, report_path: str | os.PathLike | None = None,
              on_stage: Callable[[str, str], None] | None = None,
              on_session: Callable[[SessionOutcome], None] | None = None) -> BatchReport:
    """Run every job that has no complete result on ``client``'s cluster.

    Args:
        client: a ``distributed.Client``.
        jobs: from ``plan_jobs``.
        mode, params, oracle: as for ``run_pipeline``.
        retries: reruns of a task that raised (a lost worker's tasks are rerun anyway).
        report_path: where the batch report is (re)written after each session.
        on_stage: ``on_stage(session, stage)`` as each stage of a session finishes.
        on_session: ``on_session(outcome)`` as each session ends (skipped ones first).
    """
    from distributed import as_completed

    t0 = time.perf_counter()
    outcomes: dict[str, SessionOutcome] = {}

    def finish(outcome: SessionOutcome) -> None:
        outcomes[outcome.name] = outcome
        if on_session is not None:
            on_session(outcome)
        if report_path is not None:
            write_batch_report(report(), report_path)

    def report() -> BatchReport:
        return BatchReport(mode, time.perf_counter() - t0,
                           tuple(outcomes[j.name] for j in jobs if j.name in outcomes))

    todo = []
    for job in jobs:
        if result_is_complete(job.result_dir, mode):
            log.debug("%s: complete result in %s, skipped", job.name, job.result_dir)
            finish(SessionOutcome(job.name, str(job.session_dir), str(job.result_dir), "skipped"))
        else:
            todo.append(job)
    token = uuid.uuid4().hex[:8]
    by_key: dict[str, tuple[SessionJob, str]] = {}
    pending: dict[str, dict] = {}  # session -> stage -> future, until the session ends
    all_futures = []
    for job in todo:
        graph = session_graph(job, mode, params, oracle, token)
        futures = client.compute([graph[s] for s in STAGES], retries=retries)
        pending[job.name] = dict(zip(STAGES, futures))
        for stage, f in zip(STAGES, futures):
            by_key[f.key] = (job, stage)
        all_futures += futures
    completed = as_completed(all_futures, loop=client.loop)
    all_futures = futures = None  # the futures live in ``pending`` and ``completed`` only
    for f in completed:
        job, stage = by_key[f.key]
        if job.name in outcomes:
            continue
        base = (job.name, str(job.session_dir), str(job.result_dir))
        if f.status == "finished":
            if on_stage is not None:
                on_stage(job.name, stage)
            if stage == "write":
                s: WriteSummary = f.result()
                finish(SessionOutcome(*base, "done", timings_s=s.timings_s, metrics=s.metrics))
                del pending[job.name]
        else:
            # An error reaches every later stage too: blame the first stage that erred.
            # (the scheduler reports an error to the erring task before its dependents)
            futs = pending.pop(job.name)
            first = next((s for s in STAGES if futs[s].status == "error"), stage)
            if futs[first].status == "error":
                reason = _reason(futs[first].exception())
            else:
                reason = f"task {f.status}"
            log.info("%s: failed in %s: %s", job.name, first, reason)
            finish(SessionOutcome(*base, "failed", stage=first, reason=reason))
            del futs
        del f
    final = report()
    if report_path is not None:
        write_batch_report(final, report_path)
    return final
