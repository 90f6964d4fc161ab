"""``freecap bench faults``: what injected faults cost the offline pipeline.

Each fault is a pure, seeded function ``(Session, seed) -> Session`` over a simulated
session; it changes the observations it names, and the ground truth only where the truth
itself changes (frames that no longer exist, new track ids, a person who has left). The
benchmark simulates each seed once, runs the offline pipeline (``run_pipeline``, no SMPL)
on the clean session (the baseline) and on each faulted one, and evaluates every run
against that run's own session's ground truth (``evaluate_tracks``: tracks paired by ids,
or by spatio-temporal overlap where the fault gives a person a new LiDAR track id).

Figures per run: ``mpjpe_ps_mm`` / ``mpjpe_pst_mm`` (root-centred / world joint error),
``cam_ate_cm`` (the median over cameras of each camera's median centre error, no
alignment), joint ``coverage``, and per camera its ``ate_cm``, its quality status
(``evaluation.quality``: ok / degraded / dropped, with reasons) and its path-plausibility
warnings (``evaluation.plausibility``). A fault's ``ratio_ps`` is its mean PS over the
baseline's mean PS over the same seeds. The target (reported, not tuned to): every
``ratio_ps`` <= 1.10, nothing lost (no failed run, no camera dropped that the baseline
kept, joint coverage within 2 points of the baseline's), and no camera more than 1 m off
(median) without a ``degraded`` / ``dropped`` status or a plausibility warning.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Sequence

import numpy as np

from freecap_graph.bench.fault_models import FAULT_NAMES, FAULTS
from freecap_graph.core.types import Session

log = logging.getLogger(__name__)

TARGET_RATIO_PS = 1.10
OFF_CM = 100.0              # a camera further than this (median) must carry a flag
MAX_COVERAGE_LOSS = 0.02    # joint coverage may fall this much below the baseline's


# --- the benchmark ------------------------------------------------------------------------

def evaluate_run(session: Session, result, pairing: str = "ids") -> dict:
    """Figures of one pipeline ``result`` on ``session`` (with ground truth)."""
    from freecap_graph.evaluation.plausibility import cameras_plausibility
    from freecap_graph.evaluation.quality import cameras_quality
    from freecap_graph.evaluation.session_eval import evaluate_tracks

    gt = session.ground_truth
    j = result.joints
    ev, pair = evaluate_tracks(j.track_ids, j.joints_w, result.camera_trajectories, gt,
                               session.lidar_rate_hz, session.lidar_people.track_ids, pairing)
    cids = [c.camera_id for c in session.cameras]
    quality = {q.camera_id: q for q in cameras_quality(
        cids, result.camera_trajectories, result.associations,
        dropped=result.dropped_cameras)}
    plaus = {c.camera_id: c for c in cameras_plausibility(result.camera_trajectories)}
    cams = {}
    for cid in cids:
        rep = ev["cameras"].get(cid, {})
        q, pl = quality[cid], plaus.get(cid)
        warnings = list(pl.warnings) if pl is not None else []
        cams[cid] = {"ate_cm": rep.get("trans_median_cm", float("nan")),
                     "rmse_cm": rep.get("trans_rmse_cm", float("nan")),
                     "rot_deg": rep.get("rot_median_deg", float("nan")),
                     "valid_frac": rep.get("valid_fraction", 0.0),
                     "status": q.status, "reasons": list(q.reasons),
                     "plausibility_warnings": warnings,
                     "warned": q.status != "ok" or bool(warnings)}
    jr = ev["joints"]
    return {"mpjpe_ps_mm": jr["mpjpe_ps_mm"], "mpjpe_pst_mm": jr["mpjpe_pst_mm"],
            "cam_ate_cm": ev.get("cam_ate_cm", float("nan")),
            "coverage": coverage(session, j.track_ids, j.joints_w, pair.track_person()),
            "frames_evaluated": jr["frames_evaluated"], "false_tracks": jr["false_tracks"],
            "pairing": pair.method, "unpaired_tracks": len(pair.unpaired_track_ids),
            "cameras": cams}


def coverage(session: Session, track_ids: np.ndarray, joints_w: np.ndarray,
             track_person: dict[int, int]) -> float:
    """Share of the person-frames the session's LiDAR sees (a true track present, the
    truth finite) where a track paired with that person has an estimate.

    Args:
        session: the (faulted) session, with ground truth.
        track_ids: (T,) the result's tracks; joints_w: (T, F, 24, 3) their joints, metres.
        track_person: track id -> person id (-1: none), from the pairing.
    """
    gt, lp = session.ground_truth, session.lidar_people
    gt_ok = np.isfinite(gt.joints_w).all((-1, -2))                       # (P, F)
    index = {int(p): i for i, p in enumerate(gt.person_ids)}
    seen, done = np.zeros_like(gt_ok), np.zeros_like(gt_ok)
    for i, p in enumerate(gt.lidar_track_person[:len(lp.track_ids)]):
        if int(p) in index:
            seen[index[int(p)]] |= lp.present[i]
    est_ok = np.isfinite(joints_w).all((-1, -2))                         # (T, F)
    for k, t in enumerate(track_ids):
        p = track_person.get(int(t), -1)
        if p in index:
            done[index[p]] |= est_ok[k]
    want = seen & gt_ok
    return float((done & want).sum() / want.sum()) if want.any() else float("nan")


def run_case(session: Session, pairing: str = "ids", params=None) -> dict:
    """The offline pipeline on ``session`` and its figures; ``{"error": ...}`` if it
    fails (a fault that breaks the pipeline is a finding, not a crash of the bench)."""
    from freecap_graph.pipeline.stages import PipelineParams, run_pipeline

    params = params or PipelineParams(run_smpl=False)
    t0 = time.perf_counter()
    try:
        result = run_pipeline(session, "offline", params)
        out = evaluate_run(session, result, pairing)
    except Exception as e:  # noqa: BLE001 - reported per run
        log.warning("run failed: %s: %s", type(e).__name__, e)
        return {"error": f"{type(e).__name__}: {e}", "seconds": time.perf_counter() - t0}
    out["seconds"] = time.perf_counter() - t0
    return out


def _nanmean(xs) -> float:
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.mean(xs)) if xs else float("nan")


def _problems(run: dict, base: dict) -> tuple[list[str], list[str]]:
    """(what a run lost against its baseline, cameras > 1 m off without a flag)."""
    if "error" in run:
        return [run["error"]], []
    lost = []
    if "error" not in base:
        if run["coverage"] < base["coverage"] - MAX_COVERAGE_LOSS:
            lost.append(f"joint coverage {run['coverage']:.3f} < baseline "
                        f"{base['coverage']:.3f}")
        for cid, c in run["cameras"].items():
            if c["status"] == "dropped" and base["cameras"].get(cid, {}).get("status") != \
                    "dropped":
                lost.append(f"{cid} dropped")
    silent = [f"{cid} {c['ate_cm']:.0f} cm" for cid, c in run["cameras"].items()
              if np.isfinite(c["ate_cm"]) and c["ate_cm"] > OFF_CM and not c["warned"]]
    return lost, silent


_RANK = {"ok": 0, "degraded": 1, "dropped": 2}


def aggregate(per_seed: dict[str, dict], base_seeds: dict[str, dict] | None) -> dict:
    """One condition's figures over seeds (``base_seeds``: the baseline's, for the ratio
    and the losses; None for the baseline itself)."""
    ok = {s: r for s, r in per_seed.items() if "error" not in r}
    out = {k: _nanmean(r[k] for r in ok.values())
           for k in ("mpjpe_ps_mm", "mpjpe_pst_mm", "cam_ate_cm", "coverage")}
    cams: dict[str, dict] = {}
    for r in ok.values():
        for cid, c in r["cameras"].items():
            a = cams.setdefault(cid, {"ate": [], "status": "ok", "warned": False})
            a["ate"].append(c["ate_cm"])
            a["status"] = max(a["status"], c["status"], key=_RANK.get)
            a["warned"] |= c["warned"]
    out["cameras"] = {cid: {"ate_cm": _nanmean(a["ate"]), "ate_cm_max": float(np.nanmax(
        a["ate"])) if np.isfinite(a["ate"]).any() else float("nan"),
        "status": a["status"], "warned": a["warned"]} for cid, a in cams.items()}
    out["errors"] = len(per_seed) - len(ok)
    if base_seeds is not None:
        both = [s for s in ok if "error" not in base_seeds.get(s, {"error": 1})]
        b = _nanmean(base_seeds[s]["mpjpe_ps_mm"] for s in both)
        f = _nanmean(ok[s]["mpjpe_ps_mm"] for s in both)
        out["ratio_ps"] = f / b if b > 0 else float("nan")
        lost, silent = [], []
        for s, r in per_seed.items():
            lo, si = _problems(r, base_seeds.get(s, {"error": "no baseline"}))
            lost += [f"seed {s}: {x}" for x in lo]
            silent += [f"seed {s}: {x}" for x in si]
        out["lost"], out["cameras_off_1m_without_flag"] = lost, silent
    out["seeds"] = per_seed
    return out


def run_faults_benchmark(scene: str = "humanm3_like", persons: int = 6, cameras: int = 2,
                         frames: int = 200, seeds: Sequence[int] = (0, 1, 2),
                         faults: Sequence[str] = FAULT_NAMES, params=None,
                         progress: Callable[[str], None] | None = None) -> dict:
    """Every fault of ``faults`` on every seed's simulated session (module docstring).

    Args:
        scene: simulator preset or scene YAML.
        persons, cameras, frames: the session's people, cameras and LiDAR sweeps.
        seeds: simulator seeds (each fault is seeded by the same seed).
        faults: names from :data:`FAULT_NAMES`.
        params: ``PipelineParams`` (default: defaults without SMPL).
        progress: called with a label after each run.

    Returns:
        ``{"faults": {name: {mpjpe_ps_mm, mpjpe_pst_mm, cam_ate_cm, ratio_ps, cameras,
        lost, cameras_off_1m_without_flag, seeds}}, "baseline": {...}, "summary": {...},
        ...}``.
    """
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    table = {f.name: f for f in FAULTS}
    unknown = [f for f in faults if f not in table]
    if unknown:
        raise ValueError(f"unknown faults {unknown}; known: {list(FAULT_NAMES)}")
    sp = load_scene_params(scene).with_overrides(persons=persons, cameras=cameras,
                                                 frames=frames)
    load0, t_start = _load_average(), time.perf_counter()
    base: dict[str, dict] = {}
    per_fault: dict[str, dict[str, dict]] = {f: {} for f in faults}
    for seed in seeds:
        session = simulate(sp, seed)
        base[str(seed)] = run_case(session, params=params)
        if progress:
            progress(f"seed {seed} baseline")
        for name in faults:
            fault = table[name]
            try:
                faulted = fault.apply(session, seed)
            except Exception as e:  # noqa: BLE001 - a fault that cannot apply is reported
                per_fault[name][str(seed)] = {"error": f"fault: {type(e).__name__}: {e}"}
            else:
                per_fault[name][str(seed)] = run_case(faulted, fault.pairing, params)
            if progress:
                progress(f"seed {seed} {name}")
    baseline = aggregate(base, None)
    out_faults = {name: aggregate(per_fault[name], base) for name in faults}
    return {"scene": scene, "persons": persons, "cameras": cameras, "frames": frames,
            "seeds": list(seeds), "baseline": baseline, "faults": out_faults,
            "summary": summarise(out_faults),
            "load_average_1min_start_end": [load0, _load_average()],
            "wall_s": time.perf_counter() - t_start}


def summarise(faults: dict[str, dict]) -> dict:
    """Which faults meet the target, and why the others do not."""
    failures = {}
    for name, f in faults.items():
        why = []
        if not f["ratio_ps"] <= TARGET_RATIO_PS:
            why.append(f"ratio_ps {f['ratio_ps']:.3f} > {TARGET_RATIO_PS:g}")
        why += [f"lost: {x}" for x in f["lost"]]
        why += [f"camera off > 1 m without a flag: {x}" for x in f["cameras_off_1m_without_flag"]]
        if why:
            failures[name] = why
    ratios = [f["ratio_ps"] for f in faults.values() if np.isfinite(f["ratio_ps"])]
    return {"target_ratio_ps": TARGET_RATIO_PS, "all_pass": not failures,
            "passed": [n for n in faults if n not in failures], "failures": failures,
            "worst_ratio_ps": max(ratios) if ratios else float("nan")}


def _load_average() -> float:
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return float("nan")


# --- the command --------------------------------------------------------------------------

def register_bench_faults(bench_subparsers) -> None:
    """Add ``bench faults`` to ``freecap bench``'s sub-parsers."""
    p = bench_subparsers.add_parser("faults", help="fault injection: what false detections, "
                                                   "id switches, dropouts, lost sweeps... cost")
    p.add_argument("--scene", default="humanm3_like", help="simulator preset or scene YAML")
    p.add_argument("--persons", type=int, default=6)
    p.add_argument("--cameras", type=int, default=2)
    p.add_argument("--frames", type=int, default=200, help="LiDAR sweeps")
    p.add_argument("--seeds", default="0-2", help="e.g. 0-2 or 0,3,7")
    p.add_argument("--faults", nargs="+", choices=FAULT_NAMES, default=list(FAULT_NAMES))
    p.add_argument("--json", help="write the results here")
    p.set_defaults(func=run_bench_faults_cmd)


def _f(x: float, nd: int = 1) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def run_bench_faults_cmd(args) -> int:
    from tqdm import tqdm

    from freecap_graph.bench.common import parse_seeds
    from freecap_graph.io.jsonio import write_json

    seeds = parse_seeds(args.seeds)
    bar = tqdm(total=len(seeds) * (1 + len(args.faults)), desc="bench faults", unit="run")
    out = run_faults_benchmark(args.scene, args.persons, args.cameras, args.frames, seeds,
                               args.faults,
                               progress=lambda msg: (bar.set_postfix_str(msg), bar.update(1)))
    bar.close()
    print(f"{'fault':24s} {'PS mm':>7s} {'PST mm':>7s} {'ATE cm':>7s} {'ratio':>6s} "
          f"{'cover':>6s}  cameras (worst status, mean/max ATE cm)  target")
    fails = out["summary"]["failures"]
    for name, r in [("baseline", out["baseline"])] + list(out["faults"].items()):
        cams = ", ".join(f"{cid} {c['status']}{'*' if c['warned'] else ''} "
                         f"{_f(c['ate_cm'], 0)}/{_f(c['ate_cm_max'], 0)}"
                         for cid, c in r["cameras"].items())
        verdict = "" if name == "baseline" else ("ok" if name not in fails else "FAIL")
        print(f"{name:24s} {_f(r['mpjpe_ps_mm']):>7s} {_f(r['mpjpe_pst_mm']):>7s} "
              f"{_f(r['cam_ate_cm']):>7s} {_f(r.get('ratio_ps', 1.0), 3):>6s} "
              f"{_f(r['coverage'], 3):>6s}  {cams}  {verdict}")
    for name, why in fails.items():
        print(f"{name}: " + "; ".join(why))
    print("(* = warned: a degraded/dropped status or a plausibility warning)")
    if args.json:
        write_json(args.json, out)
    return 0
