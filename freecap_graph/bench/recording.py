"""``freecap bench recording``: the raw-input path against the simulator's stand-in path.

Per scene and seed, the simulated session is run twice, offline:

- ``standin``: the session as the simulator writes it (its stand-in front-ends);
- ``recording``: the session written as a recording (``simulate --recording``: PCD sweeps,
  videos, calibration files), then ``freecap import`` (multi-person 2D detection and
  tracking on the videos), the learned LiDAR front-end and lifter, PCM and the graph.

Each side reports MPJPE PS/PST and camera ATE against the ground truth, the 2D tracks'
identity switches (``evaluation.identity2d``) and the seconds of each stage; the recording
side also the cameras more than 1 m off and whether the result's path check warned about
them. Writing the recording (rendering the videos) is timed apart and not counted.
The detector must be installed (``make detect-setup``).
"""

from __future__ import annotations

import dataclasses
import logging
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from freecap_graph.core.types import Session

log = logging.getLogger(__name__)

SECONDS = 20.0
SCENES = {"humanm3_like": {"persons": 6, "cameras": 2}, "freemotion_like": {}}
CAMERA_OFF_M = 1.0


def _identity(session: Session) -> dict:
    from freecap_graph.evaluation.identity2d import identity_2d, true_person_boxes

    gt = session.ground_truth
    out, total = {}, 0
    for cam in session.cameras:
        if cam.camera_id not in gt.camera_wTc:
            continue
        centre, height = true_person_boxes(cam, gt, session.lidar_people.timestamps_s
                                           if not session.lidar_people_pending
                                           else session.scans.timestamps_s)
        r = identity_2d(cam.people, centre, height)
        out[cam.camera_id] = dataclasses.asdict(r)
        total += r.id_switches
    return {"id_switches_2d": total, "identity_2d": out}


def _side(session: Session, res, seconds: dict) -> dict:
    from freecap_graph.evaluation.plausibility import cameras_plausibility
    from freecap_graph.evaluation.session_eval import evaluate_result

    gt = session.ground_truth
    rep = evaluate_result(res.joints, res.camera_trajectories, gt, session.lidar_rate_hz)
    j = rep["joints"]
    checks = {c.camera_id: c for c in cameras_plausibility(res.camera_trajectories)}
    cams = {}
    for cid, c in rep["cameras"].items():
        off_m = c["trans_median_cm"] / 100.0
        warned = bool(checks[cid].warnings) if cid in checks else False
        cams[cid] = {"trans_median_cm": c["trans_median_cm"], "rot_median_deg":
                     c["rot_median_deg"], "warned": warned,
                     "off_without_warning": bool(np.isfinite(off_m) and off_m > CAMERA_OFF_M
                                                 and not warned)}
    return {"mpjpe_ps_mm": j["mpjpe_ps_mm"], "mpjpe_pst_mm": j["mpjpe_pst_mm"],
            "coverage": j["coverage"], "cam_ate_cm": rep.get("cam_ate_cm", float("nan")),
            "cameras": cams, **_identity(session), "seconds": seconds}


def run_case(scene: str, seed: int, work_dir: Path, seconds_s: float = SECONDS,
             progress: Callable[[str], None] | None = None) -> dict:
    """Both sides on one simulated scene (module docs)."""
    from freecap_graph.io.recording_manifest import read_recording_manifest
    from freecap_graph.pipeline.frontends import apply_frontend
    from freecap_graph.pipeline.recording import read_cameras, read_scans, recording_session
    from freecap_graph.pipeline.stages import PipelineParams, run_pipeline
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.recording import write_recording
    from freecap_graph.sim.simulate import run_simulation

    def step(msg: str) -> None:
        log.info("%s seed %d: %s", scene, seed, msg)
        if progress:
            progress(msg)

    sp = load_scene_params(scene)
    frames = int(round(seconds_s * sp.lidar.rate_hz))
    sp = sp.with_overrides(frames=frames, **SCENES.get(scene, {}))
    params = PipelineParams(run_smpl=False)
    t0 = time.perf_counter()
    result = run_simulation(sp, seed)
    sim_s = time.perf_counter() - t0
    step("stand-in run")
    t0 = time.perf_counter()
    res = run_pipeline(result.session, "offline", params)
    standin = _side(result.session, res, {"pipeline_s": time.perf_counter() - t0,
                                          **{k: float(v) for k, v in res.timings_s.items()}})
    step("writing the recording")
    rec = work_dir / f"{scene}_{seed}"
    t0 = time.perf_counter()
    write_recording(result, sp, seed, rec)
    write_s = time.perf_counter() - t0
    manifest = read_recording_manifest(rec)
    step("import: sweeps")
    sec = {}
    t0 = time.perf_counter()
    scans, info, rep = read_scans(manifest)
    sec["import_lidar_s"] = time.perf_counter() - t0
    step("import: 2D detection and tracking")
    t0 = time.perf_counter()
    cams, sources, _ = read_cameras(manifest)
    sec["detect_track_2d_s"] = time.perf_counter() - t0
    session = recording_session(manifest, scans, info, rep, cams, sources)
    step("learned front-ends")
    t0 = time.perf_counter()
    session = apply_frontend(session, "learned")
    sec["learned_frontends_s"] = time.perf_counter() - t0
    step("recording run")
    t0 = time.perf_counter()
    res = run_pipeline(session, "offline", params)
    sec["pipeline_s"] = time.perf_counter() - t0
    sec.update({k: float(v) for k, v in res.timings_s.items()})
    sec["total_s"] = sum(sec[k] for k in ("import_lidar_s", "detect_track_2d_s",
                                          "learned_frontends_s", "pipeline_s"))
    recording = _side(session, res, sec)
    return {"standin": standin, "recording": recording,
            "simulate_s": sim_s, "write_recording_s": write_s}


def run_recording_benchmark(scenes: Sequence[str], seeds: Sequence[int],
                            seconds_s: float = SECONDS, work_dir: str | Path | None = None,
                            progress: Callable[[str], None] | None = None) -> dict:
    """Every scene and seed (module docs); the JSON layout of the issue."""
    out: dict = {"scenes": {}, "seconds": seconds_s, "seeds": list(seeds)}
    with tempfile.TemporaryDirectory(prefix="bench_recording_") as tmp:
        work = Path(work_dir) if work_dir is not None else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for scene in scenes:
            out["scenes"][scene] = {str(s): run_case(scene, s, work, seconds_s, progress)
                                    for s in seeds}
    ps, ate, off = [], [], 0
    for per_seed in out["scenes"].values():
        for case in per_seed.values():
            a, b = case["standin"], case["recording"]
            ps.append(b["mpjpe_ps_mm"] / a["mpjpe_ps_mm"])
            ate.append(b["cam_ate_cm"] / a["cam_ate_cm"])
            off += sum(c["off_without_warning"] for c in b["cameras"].values())
    out["summary"] = {"ps_ratio": float(np.nanmean(ps)), "ate_ratio": float(np.nanmean(ate)),
                      "cameras_off_1m_without_warning": int(off),
                      "targets": {"ps_ratio": 1.25, "ate_ratio": 2.0,
                                  "cameras_off_1m_without_warning": 0}}
    return out


def register_bench_recording(bench_subparsers) -> None:
    """Add ``bench recording`` to ``freecap bench``'s sub-parsers."""
    p = bench_subparsers.add_parser("recording", help="raw input (recording: import, 2D "
                                                      "detection, learned front-ends) vs the "
                                                      "stand-in session (needs the detector)")
    p.add_argument("--scenes", nargs="+", default=list(SCENES), help="simulator presets")
    p.add_argument("--seeds", default="0-2")
    p.add_argument("--seconds", type=float, default=SECONDS)
    p.add_argument("--work-dir", help="keep the recordings here (default: a temporary folder)")
    p.add_argument("--json", help="write the results here")
    p.set_defaults(func=run_bench_recording_cmd)


def run_bench_recording_cmd(args) -> int:
    from tqdm import tqdm

    from freecap_graph.bench.common import parse_seeds
    from freecap_graph.io.jsonio import write_json

    seeds = parse_seeds(args.seeds)
    bar = tqdm(total=len(seeds) * len(args.scenes) * 6, desc="bench recording", unit="step")
    out = run_recording_benchmark(args.scenes, seeds, args.seconds, args.work_dir,
                                  progress=lambda msg: (bar.set_postfix_str(msg), bar.update(1)))
    bar.close()
    s = out["summary"]
    print(f"{'scene':16s} {'seed':>4s} {'side':10s} {'PS mm':>7s} {'PST mm':>7s} "
          f"{'ATE cm':>7s} {'ID sw':>6s} {'s':>6s}")
    for scene, per_seed in out["scenes"].items():
        for seed, case in per_seed.items():
            for side in ("standin", "recording"):
                r = case[side]
                secs = r["seconds"].get("total_s", r["seconds"].get("pipeline_s", 0.0))
                print(f"{scene:16s} {seed:>4s} {side:10s} {r['mpjpe_ps_mm']:7.1f} "
                      f"{r['mpjpe_pst_mm']:7.1f} {r['cam_ate_cm']:7.1f} "
                      f"{r['id_switches_2d']:6d} {secs:6.1f}")
    print(f"ps_ratio {s['ps_ratio']:.2f} (target <= 1.25), ate_ratio {s['ate_ratio']:.2f} "
          f"(target <= 2.0), cameras > 1 m off without a warning: "
          f"{s['cameras_off_1m_without_warning']}")
    if args.json:
        write_json(args.json, out)
    return 0
