"""Long sessions as a stream of overlapping windows: solve each, stitch by track id.

A session whose (track x frame) arrays do not fit in memory (hours, or minutes of a crowd
with many track ids) is handled as consecutive windows, each a ``Session`` of its own
(``sim.simulate.simulate_windows`` yields them; their timestamps are session times and
their track ids global). ``solve_window`` runs the offline pipeline (PCM, graph) on one
window; any order-preserving ``map`` runs it over the windows (``map``, an executor's, or
``distributed.cluster.client_map``); ``stitch_windows`` joins the results: each LiDAR
track's joints and each camera's poses on the LiDAR state grid, crossfaded over the
overlaps as ``offline.chunked`` does (the outer quarter of each overlap dropped, a linear
ramp over its middle half). Memory per window is bounded by the window length; the
stitched result holds each track over its own span only.

Accuracy (``WindowResult.errors``): each window scores its own solution on the frames it
owns (from the middle of its overlap with the previous window to the middle of the next),
so every frame is scored once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from freecap_graph.core.types import CameraTrajectory, JointEstimates, Session
from freecap_graph.offline.chunked import Chunk, blend_poses, chunk_weights


@dataclass(frozen=True, eq=False)
class WindowResult:
    """One window's offline solution, on its LiDAR state grid.

    Attributes:
        name: the window session's name.
        joints: refined joints on its LiDAR grid (NaN where not estimated).
        cameras: camera id -> poses on the same grid.
        errors: sums over owned frames: ``ps_m``, ``pst_m`` (summed per-frame errors),
            ``frames`` (scored person-frames), ``gt_frames``; empty without ground truth.
        timings_s: stage -> wall time.
    """

    name: str
    joints: JointEstimates
    cameras: dict[str, CameraTrajectory]
    errors: dict
    timings_s: dict


@dataclass(frozen=True, eq=False)
class TrackSpan:
    """One track of a stitched session: joints_w (n, 24, 3) from state ``first_index``."""

    first_index: int
    joints_w: np.ndarray


@dataclass(frozen=True, eq=False)
class StitchedResult:
    """A long session's stitched solution.

    Attributes:
        timestamps_s: (K,) the session's LiDAR grid.
        tracks: track id -> its joints over the track's span.
        cameras: camera id -> poses on the grid.
        mpjpe_ps_mm / mpjpe_pst_mm: over every window's owned frames (NaN without truth).
        coverage: scored / ground-truth person-frames.
    """

    timestamps_s: np.ndarray
    tracks: dict[int, TrackSpan]
    cameras: dict[str, CameraTrajectory]
    mpjpe_ps_mm: float
    mpjpe_pst_mm: float
    coverage: float


def owned_range(index: int, starts: Sequence[int], stops: Sequence[int]) -> tuple[int, int]:
    """Global frames [a, b) that window ``index`` scores (overlaps split in the middle)."""
    a = starts[index] if index == 0 else (starts[index] + stops[index - 1]) // 2
    b = stops[index] if index + 1 == len(starts) else (starts[index + 1] + stops[index]) // 2
    return a, b


def solve_window(session: Session, params=None, own_s: tuple[float, float] | None = None,
                 frontend: str = "standin") -> WindowResult:
    """The offline pipeline (PCM + graph, no SMPL, no further chunking) on one window,
    after the LiDAR front-end ``frontend`` (``pipeline.frontends``); with ground truth,
    errors are summed over LiDAR times in ``own_s`` = [t0, t1)."""
    from freecap_graph.pipeline.frontends import apply_frontend
    from freecap_graph.pipeline.stages import PipelineParams, run_pipeline

    session = apply_frontend(session, frontend)
    params = dataclasses.replace(params or PipelineParams(), run_smpl=False, chunking=None,
                                 uncertainty=False)
    res = run_pipeline(session, "offline", params)
    J = res.joints
    errors: dict = {}
    gt = session.ground_truth
    if gt is not None:
        t = J.timestamps_s
        own = np.ones(len(t), bool) if own_s is None else (t >= own_s[0] - 1e-9) & (t < own_s[1] - 1e-9)
        errors = _owned_errors(J.joints_w, J.track_ids, gt, own)
    return WindowResult(session.name, J, dict(res.camera_states), errors, dict(res.timings_s))


def _owned_errors(joints, track_ids, gt, own: np.ndarray) -> dict:
    """Summed PS/PST errors (metres) over owned frames, as ``evaluate_joints`` scores them."""
    pid_index = {int(p): i for i, p in enumerate(gt.person_ids)}
    ps = pst = 0.0
    n = n_gt = 0
    tp = gt.lidar_track_person
    for p, tid in enumerate(track_ids):
        pid = int(tp[p]) if len(tp) == len(track_ids) else -1
        if pid not in pid_index:
            continue
        e, g = joints[p][own], gt.joints_w[pid_index[pid]][own]
        okg = np.isfinite(g).all((-1, -2))
        ok = okg & np.isfinite(e).all((-1, -2))
        n_gt += int(okg.sum())
        if ok.any():
            e, g = e[ok], g[ok]
            pst += float(np.linalg.norm(e - g, axis=-1).mean(-1).sum())
            ps += float(np.linalg.norm((e - e[:, :1]) - (g - g[:, :1]), axis=-1).mean(-1).sum())
            n += int(ok.sum())
    return {"ps_m": ps, "pst_m": pst, "frames": n, "gt_frames": n_gt}


def window_jobs(windows: Iterable[Session]) -> Iterable[tuple[Session, tuple[float, float]]]:
    """(window, owned time range) pairs; needs the next window's start, so it looks one
    window ahead (at most two windows are held)."""
    it = iter(windows)
    prev = next(it, None)
    prev_own0 = -np.inf
    for cur in it:
        t_prev, t_cur = prev.lidar_people.timestamps_s, cur.lidar_people.timestamps_s
        mid = 0.5 * (t_cur[0] + t_prev[-1])
        yield prev, (prev_own0, mid)
        prev, prev_own0 = cur, mid
    if prev is not None:
        yield prev, (prev_own0, np.inf)


def stitch_windows(results: Sequence[WindowResult], rate_hz: float) -> StitchedResult:
    """Join window solutions (in time order) on the session's LiDAR grid (module docs)."""
    if not results:
        return StitchedResult(np.zeros(0), {}, {}, float("nan"), float("nan"), 0.0)
    t0 = float(results[0].joints.timestamps_s[0])
    starts = [round((float(r.joints.timestamps_s[0]) - t0) * rate_hz) for r in results]
    stops = [s + len(r.joints.timestamps_s) for s, r in zip(starts, results)]
    K = max(stops)
    times = t0 + np.arange(K) / rate_hz
    W = chunk_weights([Chunk(a, b) for a, b in zip(starts, stops)], K)
    # spans of every track
    span: dict[int, list[int]] = {}
    for r, a in zip(results, starts):
        ok = np.isfinite(r.joints.joints_w).all((-1, -2))
        for p, tid in enumerate(r.joints.track_ids):
            f = np.flatnonzero(ok[p])
            if len(f):
                lo, hi = a + int(f[0]), a + int(f[-1]) + 1
                s = span.setdefault(int(tid), [lo, hi])
                s[0], s[1] = min(s[0], lo), max(s[1], hi)
    num = {t: np.zeros((b - a, 24, 3)) for t, (a, b) in span.items()}
    den = {t: np.zeros(b - a) for t, (a, b) in span.items()}
    cams_T: dict[str, np.ndarray] = {}
    cams_w: dict[str, np.ndarray] = {}
    for i, (r, a) in enumerate(zip(results, starts)):
        w = W[i, a:a + len(r.joints.timestamps_s)]
        ok = np.isfinite(r.joints.joints_w).all((-1, -2))
        for p, tid in enumerate(r.joints.track_ids):
            if int(tid) not in span:
                continue
            s0 = span[int(tid)][0]
            f = np.flatnonzero(ok[p] & (w > 0))
            if len(f):
                num[int(tid)][a + f - s0] += r.joints.joints_w[p, f] * w[f, None, None]
                den[int(tid)][a + f - s0] += w[f]
        for cid, traj in r.cameras.items():
            T, v = traj.wTc, traj.valid
            if cid not in cams_T:
                cams_T[cid] = np.tile(np.eye(4), (K, 1, 1))
                cams_w[cid] = np.zeros(K)
            use = np.flatnonzero(v & (w > 0))
            g = a + use
            acc = cams_w[cid][g]
            first = acc == 0
            cams_T[cid][g[first]] = T[use[first]]
            more = ~first
            if more.any():
                alpha = w[use[more]] / (acc[more] + w[use[more]])
                cams_T[cid][g[more]] = blend_poses(cams_T[cid][g[more]], T[use[more]], alpha)
            cams_w[cid][g] += w[use]
    tracks = {}
    for t, (a, b) in span.items():
        with np.errstate(invalid="ignore", divide="ignore"):
            tracks[t] = TrackSpan(a, np.where(den[t][:, None, None] > 0,
                                              num[t] / den[t][:, None, None], np.nan))
    e = [r.errors for r in results if r.errors]
    n = sum(x["frames"] for x in e)
    n_gt = sum(x["gt_frames"] for x in e)
    ps = 1e3 * sum(x["ps_m"] for x in e) / n if n else float("nan")
    pst = 1e3 * sum(x["pst_m"] for x in e) / n if n else float("nan")
    cams = {c: CameraTrajectory(times, T, cams_w[c] > 0) for c, T in cams_T.items()}
    return StitchedResult(times, tracks, cams, ps, pst, n / n_gt if n_gt else 0.0)


def link_window_tracks(results: Sequence[WindowResult], max_dist_m: float = 0.3,
                       min_shared_frames: int = 3) -> list[WindowResult]:
    """Give each window's tracks the ids of the same people in the window before.

    Windows whose LiDAR people were tracked each on its own (the learned front-end) number
    their tracks from scratch, so the same id in two windows is not the same person. Over
    the frames two consecutive windows share, each pair of tracks is scored by its mean
    joint distance; a Hungarian assignment keeps the pairs under ``max_dist_m`` (seen
    together on at least ``min_shared_frames`` frames), and those tracks take the earlier
    window's id. Every other track gets a new id, unused in any window before.
    """
    from scipy.optimize import linear_sum_assignment

    out: list[WindowResult] = []
    next_id = 0
    for r in results:
        J = r.joints
        new_ids = np.full(len(J.track_ids), -1, np.int64)
        if out:
            P = out[-1].joints
            shared, ia, ib = np.intersect1d(np.round(P.timestamps_s, 6),
                                            np.round(J.timestamps_s, 6), return_indices=True)
            if len(shared):
                a, b = P.joints_w[:, ia], J.joints_w[:, ib]            # (Pa, S, 24, 3), (Pb, ...)
                d = np.linalg.norm(a[:, None] - b[None], axis=-1).mean(-1)   # (Pa, Pb, S)
                ok = np.isfinite(d)
                n = ok.sum(-1)
                cost = np.where(n >= min_shared_frames,
                                np.where(ok, d, 0.0).sum(-1) / np.maximum(n, 1), np.inf)
                big = 1e6
                rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, big))
                for i, j in zip(rows, cols):
                    if cost[i, j] <= max_dist_m:
                        new_ids[j] = P.track_ids[i]
        for j in np.flatnonzero(new_ids < 0):
            new_ids[j] = next_id
            next_id += 1
        next_id = max(next_id, int(new_ids.max()) + 1 if len(new_ids) else next_id)
        out.append(dataclasses.replace(r, joints=dataclasses.replace(J, track_ids=new_ids)))
    return out


def run_windows(windows: Iterable[Session], params=None,
                map_fn: Callable[[Callable, Sequence], Iterable] = map,
                batch: int = 4, frontend: str = "standin"
                ) -> tuple[StitchedResult, list[WindowResult]]:
    """``solve_window`` over ``windows`` through ``map_fn``, ``batch`` windows at a time (so
    that only that many window sessions are held), then ``stitch_windows``. With the
    learned front-end each window's tracks are re-identified across windows first
    (``link_window_tracks``); stand-in sessions carry global track ids already."""
    import functools

    results: list[WindowResult] = []
    pending: list[tuple[Session, tuple[float, float]]] = []
    rate = None

    def flush():
        fn = functools.partial(_solve_job, params=params, frontend=frontend)
        results.extend(map_fn(fn, list(pending)))
        pending.clear()

    for job in window_jobs(windows):
        rate = rate or job[0].lidar_rate_hz
        pending.append(job)
        if len(pending) >= batch:
            flush()
    if pending:
        flush()
    if frontend != "standin":
        results = link_window_tracks(results)
    return stitch_windows(results, rate or 10.0), results


def _solve_job(job: tuple[Session, tuple[float, float]], params=None,
               frontend: str = "standin") -> WindowResult:
    return solve_window(job[0], params, job[1], frontend)
