"""PCM benchmark on simulated sessions: the paper's six matching variants, camera poses and
stress scenarios.

:func:`run_pcm_benchmark` simulates ``scene`` with ``persons`` people for every seed and
runs every variant of ``baselines.py`` on every camera of the same sessions.

**Accuracy** is evaluated per camera frame on every ``eval_stride_frames``-th frame and
pooled over frames, cameras and seeds with ``evaluation.metrics.matching_accuracy``. At a
frame the units are: every true pair (a camera track and the LiDAR track of the same person,
both present at that frame), every camera track with no LiDAR counterpart present (it should
stay unmatched), and every LiDAR track the matcher paired although its person has no camera
track there (a LiDAR-only person wrongly matched). LiDAR-only people that are correctly left
alone are *not* counted, since a camera sees only a few of the LiDAR's people and counting
them would reward matching nothing. ``pair_accuracy`` is the share of true pairs recovered.
Presence means at least ``pnp.min_pair_points`` keypoints (camera) or joints at the camera
time (LiDAR). Sequence-level matchers (P&T, P&T&K) are applied to every frame with the
tracks present there. Every variant sees the camera frames on the LiDAR clock through
PCM's clock-offset estimate (``clock.py``; P&T&K pays for it in its time), since the
offset is not part of the ablation.

**FPS** is camera frames processed per second of CPU time (``time.process_time``) of this
process, pinned to one core with OpenCV single-threaded. Sequence matchers process every
frame; per-frame matchers run on every ``frame_stride``-th frame (KPs on
``kps_frames_per_camera`` frames per camera), and their FPS counts the frames they ran on
plus their share of the alignment time.

**Camera pose** errors are those of P&T&K's valid coarse ``wTc`` against the simulator's
truth: rotation angle (degrees) and camera-centre distance (cm), medians over all valid
frames.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from freecap_graph.body.model import load_body_model
from freecap_graph.core.types import Session
from freecap_graph.evaluation.metrics import matching_accuracy
from freecap_graph.matching import baselines as B
from freecap_graph.matching.alignment import align_camera_frames
from freecap_graph.matching.clock import estimate_time_offset, shift_camera
from freecap_graph.matching.params import PcmParams, params_to_dict
from freecap_graph.matching.pcm import PcmCore, run_pcm
from freecap_graph.matching.pnp import rotation_error_deg

logger = logging.getLogger(__name__)

Pair = tuple[int, int]


@dataclass(frozen=True)
class BenchSettings:
    """How much of each session the benchmark evaluates.

    Attributes:
        eval_stride_frames: accuracy is evaluated on every n-th camera frame.
        frame_stride: per-frame variants (KP, Pose, P&K) run on every n-th camera frame
            (a multiple of ``eval_stride_frames`` keeps them on evaluated frames).
        kps_frames_per_camera: frames per camera on which KPs runs (it is slow).
        kps_max_assignments: KPs evaluates at most this many assignments per frame.
    """

    eval_stride_frames: int = 3
    frame_stride: int = 15
    kps_frames_per_camera: int = 2
    kps_max_assignments: int = 2000


@contextlib.contextmanager
def single_core():
    """Pin this process to one CPU and OpenCV to one thread for the duration."""
    import cv2

    old_threads = cv2.getNumThreads()
    old_aff = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    try:
        cv2.setNumThreads(1)
        if old_aff:
            os.sched_setaffinity(0, {min(old_aff)})
        yield
    finally:
        cv2.setNumThreads(old_threads)
        if old_aff:
            os.sched_setaffinity(0, old_aff)


class _Tally:
    """Pooled accuracy and CPU time of one variant."""

    def __init__(self) -> None:
        self.correct = self.total = self.pairs_ok = self.pairs = 0
        self.frames = 0
        self.cpu_s = 0.0

    def add_acc(self, acc) -> None:
        self.correct += acc.num_correct
        self.total += acc.num_total
        self.pairs_ok += acc.num_pairs_correct
        self.pairs += acc.num_pairs

    def merge(self, other: _Tally) -> None:
        for k in ("correct", "total", "pairs_ok", "pairs", "frames", "cpu_s"):
            setattr(self, k, getattr(self, k) + getattr(other, k))

    def summary(self) -> dict:
        return {
            "accuracy": self.correct / self.total if self.total else float("nan"),
            "pair_accuracy": self.pairs_ok / self.pairs if self.pairs else float("nan"),
            "fps": self.frames / self.cpu_s if self.cpu_s > 0 else float("nan"),
            "units": self.total, "true_pairs": self.pairs, "frames_timed": self.frames,
            "cpu_s": self.cpu_s,
        }


def _one_to_one(pairs: Iterable[Pair]) -> list[Pair]:
    """Drop pairs that reuse an id already taken (keeps the first in sorted order)."""
    out, ls, cs = [], set(), set()
    for a, b in sorted(pairs):
        if a not in ls and b not in cs:
            out.append((a, b))
            ls.add(a)
            cs.add(b)
    return out


class _Truth:
    """Ground-truth pairs of one camera per frame."""

    def __init__(self, session: Session, camera_id: str, core: PcmCore) -> None:
        gt = session.ground_truth
        lp = session.lidar_people
        cam = session.camera(camera_id)
        self.lperson = dict(zip(lp.track_ids.tolist(), gt.lidar_track_person.tolist()))
        self.cperson = dict(zip(cam.people.track_ids.tolist(),
                                gt.camera_track_person[camera_id].tolist()))
        self.core = core

    def frame(self, f: int) -> tuple[list[Pair], set[int], set[int]]:
        lids = self.core.lidar_presence.ids_at(f).tolist()
        cids = self.core.camera_presence.ids_at(f).tolist()
        by_person: dict[int, int] = {}
        for a in sorted(lids):
            p = self.lperson.get(a, -1)
            if p >= 0 and p not in by_person:
                by_person[p] = a
        gt = []
        for c in sorted(cids):
            p = self.cperson.get(c, -1)
            if p >= 0 and p in by_person:
                gt.append((by_person[p], c))
        return _one_to_one(gt), set(lids), set(cids)


def _score(tally: _Tally, truth: _Truth, f: int, pred: Iterable[Pair]) -> None:
    gt, lids, cids = truth.frame(f)
    pred_f = _one_to_one((a, b) for a, b in pred if a in lids and b in cids)
    units_l = {a for a, _ in gt} | {a for a, _ in pred_f}
    tally.add_acc(matching_accuracy(pred_f, gt, units_l, cids))


def _camera_pose_errors(result, session: Session, camera_id: str) -> tuple[np.ndarray, ...]:
    gt = session.ground_truth.camera_wTc.get(camera_id)
    traj = result.trajectory
    if gt is None or len(gt) != len(traj.valid):
        return np.zeros(0), np.zeros(0)
    v = traj.valid
    est, ref = traj.wTc[v], gt[v]
    rot = rotation_error_deg(est[:, :3, :3], ref[:, :3, :3])
    trans_cm = 100.0 * np.linalg.norm(est[:, :3, 3] - ref[:, :3, 3], axis=1)
    return rot, trans_cm


def evaluate_session(session: Session, params: PcmParams, tallies: dict[str, _Tally],
                     variants: Sequence[str], settings: BenchSettings, body_model,
                     rng: np.random.Generator, pose_err: dict | None = None,
                     paths: dict | None = None, kps_info: list | None = None) -> None:
    """Run the variants on every camera of one session and add to ``tallies``."""
    bj = None
    for cam in session.cameras:
        cid = cam.camera_id
        # every variant sees the camera on the LiDAR clock through PCM's offset estimate
        # (its cost is charged to P&T&K, which estimates it itself)
        people = shift_camera(cam.people,
                              estimate_time_offset(session.lidar_people, cam.people,
                                                   params).offset_s)
        t0 = time.process_time()
        cf = align_camera_frames(session.lidar_people, people, cam.intrinsics, params)
        core = PcmCore(cid, cam.intrinsics, params, body_model)
        core.ingest(cf)
        align_s = time.process_time() - t0
        F = core.num_frames
        if F == 0:
            continue
        if bj is None and params.optmatch.lambda0 > 0:
            bj = core.body_joints()
        truth = _Truth(session, cid, core)
        eval_frames = list(range(0, F, settings.eval_stride_frames))
        per_frame_frames = list(range(0, F, settings.frame_stride))
        K = cam.intrinsics.K
        for name in variants:
            tal = tallies[name]
            if name == "P&T&K":
                t0 = time.process_time()
                res = run_pcm(session.lidar_people, cam, params, body_model)
                tal.cpu_s += time.process_time() - t0
                tal.frames += F
                pred = res.pairs()
                for f in eval_frames:
                    _score(tal, truth, f, pred)
                if pose_err is not None:
                    rot, tr = _camera_pose_errors(res, session, cid)
                    pose_err["rot"].append(rot)
                    pose_err["trans"].append(tr)
                    pose_err["valid"].append(res.trajectory.valid)
                if paths is not None:
                    paths[res.diagnostics.path] = paths.get(res.diagnostics.path, 0) + 1
            elif name == "P&T":
                t0 = time.process_time()
                c2 = PcmCore(cid, cam.intrinsics, params, body_model)
                c2.ingest(align_camera_frames(session.lidar_people, people, cam.intrinsics,
                                              params))
                pred = B.pt_sequence(c2)
                tal.cpu_s += time.process_time() - t0
                tal.frames += F
                for f in eval_frames:
                    _score(tal, truth, f, pred)
            else:
                if name == "KPs":
                    n = settings.kps_frames_per_camera
                    frames = [per_frame_frames[i] for i in np.linspace(
                        0, len(per_frame_frames) - 1, min(n, len(per_frame_frames))).astype(int)]
                else:
                    frames = per_frame_frames
                cpu = 0.0
                for f in frames:
                    t0 = time.process_time()
                    fi = core.frame_inputs(f)
                    if name == "Pose":
                        pred = B.pose_frame(fi, params)
                    elif name == "KP":
                        pred = B.kp_frame(fi, K, params, rng)
                    elif name == "P&K":
                        pred = B.pk_frame(fi, K, params, bj)
                    else:
                        pred, info = B.kps_frame(fi, K, params, settings.kps_max_assignments,
                                                 rng)
                        if kps_info is not None:
                            kps_info.append(info)
                    cpu += time.process_time() - t0
                    _score(tal, truth, f, pred)
                tal.cpu_s += cpu + align_s * len(frames) / F
                tal.frames += len(frames)


def run_pcm_benchmark(scene: str = "humanm3_like", persons: int = 10,
                      seeds: Iterable[int] = range(20), *, params: PcmParams | None = None,
                      variants: Sequence[str] = B.VARIANTS, frames: int | None = None,
                      cameras: int | None = None, settings: BenchSettings = BenchSettings(),
                      scene_overrides: Callable | None = None, body_model=None,
                      progress: Callable[[int, int], None] | None = None) -> dict:
    """Benchmark the matching variants on simulated sessions (see module docstring).

    Args:
        scene: simulator preset name or YAML path.
        persons: number of people.
        seeds: simulator seeds.
        params: PCM parameters (default ``configs/matching/pcm.yaml``).
        variants: which of :data:`~freecap_graph.matching.baselines.VARIANTS` to run.
        frames: LiDAR frames per session (default: the preset's).
        cameras: cameras per session (default: the preset's).
        settings: evaluation strides and KPs limits.
        scene_overrides: optional ``f(SceneParams) -> SceneParams`` applied after the
            overrides above (used by the scenarios).
        body_model: body model for the simulator and the body-pose error (default anny24).
        progress: optional ``progress(done, total)`` hook per seed.

    Returns:
        ``{"variants": {name: {accuracy, pair_accuracy, fps, ...}}, "camera_pose":
        {rot_deg_median, trans_cm_median, valid_frac}, ...}``.
    """
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    params = params or PcmParams()
    unknown = set(variants) - set(B.VARIANTS)
    if unknown:
        raise ValueError(f"unknown variants {sorted(unknown)}; known: {B.VARIANTS}")
    model = body_model if body_model is not None else load_body_model("anny24")
    sp = load_scene_params(scene).with_overrides(persons=persons, cameras=cameras,
                                                 frames=frames)
    if scene_overrides is not None:
        sp = scene_overrides(sp)
    seeds = list(seeds)
    load0 = _load_average()
    tallies = {v: _Tally() for v in variants}
    pose_err = {"rot": [], "trans": [], "valid": []}
    paths: dict[str, int] = {}
    kps_info: list = []
    sim_s, stats = 0.0, {"camera_tracks": 0, "false_camera_tracks": 0,
                         "camera_track_frames": 0, "false_camera_track_frames": 0,
                         "lidar_tracks": 0, "false_lidar_tracks": 0, "lidar_id_fragments": 0}
    per_seed: dict[str, dict] = {}
    for k, seed in enumerate(seeds):
        t0 = time.perf_counter()
        session = simulate(sp, seed, model=model)        # not timed, not pinned
        sim_s += time.perf_counter() - t0
        _session_stats(session, stats)
        seed_tallies = {v: _Tally() for v in variants}
        with single_core():
            evaluate_session(session, params, seed_tallies, variants, settings, model,
                             np.random.default_rng([seed, 7]), pose_err, paths, kps_info)
        for v, t in seed_tallies.items():
            tallies[v].merge(t)
        per_seed[str(seed)] = {v: round(t.summary()["accuracy"], 5) for v, t in
                               seed_tallies.items()}
        if progress is not None:
            progress(k + 1, len(seeds))
    rot = np.concatenate(pose_err["rot"]) if pose_err["rot"] else np.zeros(0)
    tr = np.concatenate(pose_err["trans"]) if pose_err["trans"] else np.zeros(0)
    valid = np.concatenate(pose_err["valid"]) if pose_err["valid"] else np.zeros(0, bool)
    out = {
        "scene": scene, "persons": persons, "seeds": seeds,
        "load_average_1min_start_end": [load0, _load_average()],
        "lidar_frames": sp.lidar.frames, "cameras_per_session": sp.cameras.count,
        "variants": {v: tallies[v].summary() for v in variants},
        "accuracy_per_seed": per_seed,
        "sim_wall_s": sim_s,
        "dataset": stats,
        "settings": dataclasses.asdict(settings),
        "pcm_params": params_to_dict(params),
    }
    if "P&T&K" in variants:
        out["camera_pose"] = {
            "rot_deg_median": float(np.median(rot)) if rot.size else float("nan"),
            "trans_cm_median": float(np.median(tr)) if tr.size else float("nan"),
            "rot_deg_p90": float(np.percentile(rot, 90)) if rot.size else float("nan"),
            "trans_cm_p90": float(np.percentile(tr, 90)) if tr.size else float("nan"),
            "valid_frac": float(valid.mean()) if valid.size else float("nan"),
            "frames": int(valid.size),
        }
        out["pcm_paths"] = paths
    if "KPs" in variants:
        out["kps"] = {"frames": len(kps_info),
                      "exhaustive_frames": int(sum(i.exhaustive for i in kps_info)),
                      "max_assignments": settings.kps_max_assignments}
    return out


def _load_average() -> float:
    """1-minute load average of the machine (the FPS figures depend on it), NaN if unknown."""
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return float("nan")


def _session_stats(session: Session, stats: dict) -> None:
    gt = session.ground_truth
    lp = gt.lidar_track_person
    stats["lidar_tracks"] += len(lp)
    stats["false_lidar_tracks"] += int(np.sum(lp < 0))
    real = lp[lp >= 0]
    stats["lidar_id_fragments"] += int(len(real) - len(np.unique(real)))
    for cam in session.cameras:
        cp = gt.camera_track_person[cam.camera_id]
        pres = cam.people.present                                   # (M, F)
        stats["camera_tracks"] += len(cp)
        stats["false_camera_tracks"] += int(np.sum(cp < 0))
        stats["camera_track_frames"] += int(pres.sum())
        stats["false_camera_track_frames"] += int(pres[cp < 0].sum())


# --- scenarios ---------------------------------------------------------------------------

def _replace(obj, path: str, value):
    head, _, rest = path.partition(".")
    if not rest:
        return dataclasses.replace(obj, **{head: value})
    return dataclasses.replace(obj, **{head: _replace(getattr(obj, head), rest, value)})


def scenario_overrides(name: str, persons: int) -> Callable:
    """``SceneParams -> SceneParams`` for a named stress scenario.

    - ``synchronised``: everyone in one group acting in step (same motion and phase).
    - ``false_detections_20pct``: false camera tracks at a rate that makes about a fifth of
      camera track-frames false, and false LiDAR tracks 10x the preset's rate (the achieved
      shares are reported in ``dataset``).
    - ``id_switches``: track fragmentation 10/min per track on both sensors (preset 0.5).
    - ``single_sensor``: the LiDAR misses people with fewer than 120 returns (preset 15) and
      cameras detect people up to 15 m only (preset 40 m), so many people are seen by one
      sensor only.
    """
    from freecap_graph.sim.params import SyncGroupParams

    def sync(sp):
        kinds = [k for k in ("wave", "walk", "jump") if k in sp.people.motion_kinds] or \
            ["wave"]
        g = SyncGroupParams(count=persons, kind=kinds[0], spacing_m=1.2)
        return _replace(sp, "people.sync_groups", (g,))

    def false_det(sp):
        fe = sp.frontends.camera_detection
        mean_dur_s = 0.5 * (fe.false_track_duration_min_s + fe.false_track_duration_max_s)
        # a camera sees ~min(persons, 4) people; 1/4 extra false presence -> 20% false
        true_per_frame = min(persons, 4)
        rate = 0.25 * true_per_frame * 60.0 / mean_dur_s
        sp = _replace(sp, "frontends.camera_detection.false_tracks_per_min", rate)
        return _replace(sp, "frontends.lidar_detection.false_tracks_per_min",
                        10 * sp.frontends.lidar_detection.false_tracks_per_min)

    def id_sw(sp):
        sp = _replace(sp, "frontends.camera_detection.id_switch_rate_per_min", 10.0)
        return _replace(sp, "frontends.lidar_detection.id_switch_rate_per_min", 10.0)

    def single(sp):
        sp = _replace(sp, "frontends.lidar_detection.min_points", 120)
        return _replace(sp, "frontends.camera_detection.max_depth_m", 15.0)

    table = {"synchronised": sync, "false_detections_20pct": false_det, "id_switches": id_sw,
             "single_sensor": single}
    if name not in table:
        raise ValueError(f"unknown scenario {name!r}; known: {sorted(table)}")
    return table[name]


SCENARIOS = ("synchronised", "false_detections_20pct", "id_switches", "single_sensor")


def run_pcm_scenarios(scene: str = "humanm3_like", persons: int = 10,
                      seeds: Iterable[int] = range(5), *, person_counts=(2, 4, 6, 8, 10, 12),
                      variants: Sequence[str] = ("P&T", "P&T&K"), **kw) -> dict:
    """Accuracy of ``variants`` for several people counts and the stress scenarios."""
    seeds = list(seeds)
    out: dict = {"seeds": seeds, "persons": {}, "scenarios": {}}
    for n in person_counts:
        r = run_pcm_benchmark(scene, n, seeds, variants=variants, **kw)
        out["persons"][str(n)] = {"variants": r["variants"], "dataset": r["dataset"],
                                  "camera_pose": r.get("camera_pose")}
    for name in SCENARIOS:
        r = run_pcm_benchmark(scene, persons, seeds, variants=variants,
                              scene_overrides=scenario_overrides(name, persons), **kw)
        out["scenarios"][name] = {"variants": r["variants"], "dataset": r["dataset"],
                                  "camera_pose": r.get("camera_pose")}
    return out
