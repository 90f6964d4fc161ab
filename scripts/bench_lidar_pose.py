"""Benchmark the learned LiDAR pose front-end against the simulator's stand-in.

    .venv/bin/python scripts/bench_lidar_pose.py                     # shipped checkpoint
    .venv/bin/python scripts/bench_lidar_pose.py --checkpoint X.safetensors --json out.json

Held-out sessions (seeds 1000.., the training data uses seeds from 100000), no cameras:
``--near`` sessions of ``humanm3_like`` (10 people, 2-22 m) and ``--far`` sessions of the
same scene moved out to 18-42 m, ``--frames`` sweeps each. On every (true person track,
sweep) where both the stand-in (``session.lidar_people``) and the network give keypoints,
it reports J Err (PS) (``freecap_graph.evaluation.metrics.j_err_ps_m``: both skeletons
minus their own pelvis joint), J Err (PST) (world frame), and the body-pose error (mean
geodesic angle of the 23 local rotations), overall and by range of the true pelvis from
the LiDAR (0-10, 10-20, 20-30, 30+ m). Also:

- ``mean_pose``: the network's own starting point, the training data's mean pose (in the
  view frame) placed at the centroid: a trivial baseline.
- ``tracker``: the network on the labels of the project's LiDAR tracker
  (``freecap_graph.frontend.lidar.track_scans``) instead of the simulator's; a track-sweep
  is scored against the person owning most of its points.
- speed: sweeps per second and ms per person-frame of ``LidarPoseEstimator.predict``
  (one torch thread; wall time incl. point extraction), and of the network alone.

Prints a table and writes JSON (``--json``, default ``bench_out/lidar_pose.json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from freecap_graph.body.model import load_body_model
from freecap_graph.core.rotations import axis_angle_to_matrix, geodesic_angle
from freecap_graph.evaluation.metrics import j_err_ps_m, j_err_pst_m
from freecap_graph.frontend.lidar import load_lidar_frontend_params, track_scans
from freecap_graph.frontend.lidar.learned import default_checkpoint_path
from freecap_graph.sim.params import load_scene_params
from freecap_graph.sim.simulate import simulate

BUCKETS_M = ((0.0, 10.0), (10.0, 20.0), (20.0, 30.0), (30.0, np.inf))


def scene(kind: str, frames: int):
    sp = load_scene_params("humanm3_like").with_overrides(persons=10, cameras=0, frames=frames)
    if kind == "far":
        sp = dataclasses.replace(sp, people=dataclasses.replace(
            sp.people, area_center_m=(30.0, 0.0), area_size_m=(24.0, 18.0)))
    return sp


def bucket_name(lo: float, hi: float) -> str:
    return f"{lo:.0f}-{hi:.0f} m" if np.isfinite(hi) else f"{lo:.0f}+ m"


def body_pose_err_deg(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean geodesic angle (deg) of (M, 23, 3) axis-angle local rotations."""
    if not len(pred) or not np.all(np.isfinite(pred)):
        return float("nan")
    return float(np.degrees(geodesic_angle(axis_angle_to_matrix(pred),
                                           axis_angle_to_matrix(gt)).mean()))


def summarise(pred_kp, gt_kp, pred_bp, gt_bp, rng_m) -> dict:
    out = {"n": len(gt_kp)}

    def one(m):
        if not m.any():
            return {"n": 0}
        return {"n": int(m.sum()), "ps_mm": 1000 * j_err_ps_m(pred_kp[m], gt_kp[m]),
                "pst_mm": 1000 * j_err_pst_m(pred_kp[m], gt_kp[m]),
                "body_pose_deg": body_pose_err_deg(pred_bp[m], gt_bp[m])}
    out.update(one(np.ones(len(gt_kp), bool)))
    out["by_range"] = {bucket_name(lo, hi): one((rng_m >= lo) & (rng_m < hi))
                       for lo, hi in BUCKETS_M}
    return out


def mean_pose_view(est) -> np.ndarray:
    """(24, 3) the trivial baseline: the net's starting point, the training data's mean
    pose in the view frame (relative to the centroid)."""
    rel = est.net.rel_bias.reshape(23, 3).double().numpy()
    root = est.net.root_bias.double().numpy()
    return np.concatenate([root[None], root[None] + rel])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", type=Path, default=None)
    ap.add_argument("--near", type=int, default=2, help="humanm3_like sessions")
    ap.add_argument("--far", type=int, default=2, help="sessions moved to 18-42 m")
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--seed", type=int, default=1000, help="first seed")
    ap.add_argument("--no-tracker", action="store_true")
    ap.add_argument("--json", type=Path, default=Path("bench_out/lidar_pose.json"))
    a = ap.parse_args(argv)

    import torch

    from learned.lidar_pose.data import extract_tracks, world_from_view
    from learned.lidar_pose.infer import LidarPoseEstimator

    torch.set_num_threads(1)
    ckpt = a.checkpoint or default_checkpoint_path("anny24")
    est = LidarPoseEstimator.load(ckpt, "anny24")
    model = load_body_model("anny24")
    mean_jv = mean_pose_view(est)
    rows = {k: {"pred": [], "gt": [], "pbp": [], "gbp": [], "rng": []}
            for k in ("network", "stand_in", "mean_pose", "tracker")}
    timing = {"frames": 0, "person_frames": 0, "total_s": 0.0, "net_s": 0.0}
    coverage = {"truth_frames_5pts": 0, "network": 0, "stand_in": 0}
    sessions = [("near", a.seed + i) for i in range(a.near)] + \
               [("far", a.seed + 100 + i) for i in range(a.far)]
    sim_s = 0.0
    for kind, seed in sessions:
        sp = scene(kind, a.frames)
        t0 = time.perf_counter()
        s = simulate(sp, seed, model=model)
        sim_s += time.perf_counter() - t0
        gt = s.ground_truth
        F = s.scans.num_frames
        sp_people = s.lidar_people
        net_people = est.predict(s.scans)
        tm = est.last_timing
        timing["frames"] += tm.frames
        timing["person_frames"] += tm.person_frames
        timing["total_s"] += tm.total_s
        timing["net_s"] += tm.net_s
        pos = {int(t): i for i, t in enumerate(net_people.track_ids)}
        cen = extract_tracks(s.scans).centroids()
        for i, tid in enumerate(sp_people.track_ids):
            p = int(gt.lidar_track_person[i])
            if p < 0 or int(tid) not in pos:
                continue
            j = pos[int(tid)]
            both = sp_people.present[i] & net_people.present[j]
            coverage["stand_in"] += int(sp_people.present[i].sum())
            coverage["network"] += int(net_people.present[j].sum())
            f = np.flatnonzero(both)
            g_kp = gt.joints_w[p, f]
            g_bp = gt.smpl[p].theta[f, 1:]
            rng_m = np.linalg.norm(g_kp[:, 0, :2], axis=-1)
            for key, kp, bp in (("network", net_people.keypoints_w[j, f],
                                 net_people.body_pose[j, f]),
                                ("stand_in", sp_people.keypoints_w[i, f],
                                 sp_people.body_pose[i, f]),
                                ("mean_pose", world_from_view(
                                    np.broadcast_to(mean_jv, (len(f), 24, 3)), cen[j, f]),
                                 np.full((len(f), 23, 3), np.nan))):
                r = rows[key]
                r["pred"].append(kp)
                r["gt"].append(g_kp)
                r["pbp"].append(bp)
                r["gbp"].append(g_bp)
                r["rng"].append(rng_m)
        pid = gt.point_person_ids
        owner_counts = extract_tracks(s.scans, pid).count
        coverage["truth_frames_5pts"] += int((owner_counts >= est.min_points).sum())
        if not a.no_tracker:
            params = load_lidar_frontend_params()
            params = dataclasses.replace(params, tracker=dataclasses.replace(
                params.tracker, sensor_origin_w=(0.0, 0.0, sp.lidar.mount_height_m)))
            res = track_scans(s.scans, params)
            tp = est.predict(s.scans, res.scans.labels)
            # the person owning most points of each (track, sweep)
            lab = res.scans.labels.astype(np.int64)
            frame = np.repeat(np.arange(F), np.diff(s.scans.offsets))
            ok = (lab >= 0) & (pid >= 0)
            kk = np.searchsorted(tp.track_ids, lab[ok])
            P = len(gt.person_ids)
            votes = np.zeros((len(tp.track_ids), F, P), np.int64)
            np.add.at(votes, (kk, frame[ok], pid[ok]), 1)
            owner = votes.argmax(-1)
            has = votes.max(-1) > 0
            k, f = np.nonzero(tp.present & has)
            p = owner[k, f]
            g_kp = gt.joints_w[p, f]
            r = rows["tracker"]
            r["pred"].append(tp.keypoints_w[k, f])
            r["gt"].append(g_kp)
            r["pbp"].append(tp.body_pose[k, f])
            r["gbp"].append(np.stack([gt.smpl[pp].theta[ff, 1:] for pp, ff in zip(p, f)])
                            if len(p) else np.zeros((0, 23, 3)))
            r["rng"].append(np.linalg.norm(g_kp[:, 0, :2], axis=-1))
        print(f"session {kind} seed {seed}: {len(gt.person_ids)} people, {F} sweeps, "
              f"inference {tm.total_s:.2f} s", flush=True)

    results = {}
    for key, r in rows.items():
        if not r["pred"]:
            continue
        cat = {k: np.concatenate(v) for k, v in r.items()}
        results[key] = summarise(cat["pred"], cat["gt"], cat["pbp"], cat["gbp"], cat["rng"])
    speed = {
        "frames_per_s": timing["frames"] / max(timing["total_s"], 1e-9),
        "ms_per_person_frame": 1000 * timing["total_s"] / max(timing["person_frames"], 1),
        "net_ms_per_person_frame": 1000 * timing["net_s"] / max(timing["person_frames"], 1),
        "threads": 1, **timing,
    }
    meta = est.meta
    out = {"checkpoint": str(ckpt), "training": meta.get("training", {}),
           "sessions": [{"kind": k, "seed": s} for k, s in sessions], "frames": a.frames,
           "results": results, "coverage_person_frames": coverage, "speed": speed,
           "sim_s": round(sim_s, 1)}
    hdr = f"{'range':>10} | " + " | ".join(f"{k:>22}" for k in results)
    print("\nJ Err PS mm (n) / body pose deg, on (track, sweep) pairs both give")
    print(hdr)
    print("-" * len(hdr))
    for name in ["all"] + [bucket_name(lo, hi) for lo, hi in BUCKETS_M]:
        cells = []
        for res in results.values():
            d = res if name == "all" else res["by_range"][name]
            cells.append(f"{d['ps_mm']:7.1f} ({d['n']:5d}) {d['body_pose_deg']:5.1f}"
                         if d["n"] else f"{'-':>22}")
        print(f"{name:>10} | " + " | ".join(f"{c:>22}" for c in cells))
    print("\nJ Err PST mm: " + ", ".join(f"{k} {results[k]['pst_mm']:.1f}" for k in results))
    print(f"coverage (true-person track-sweeps with keypoints): {coverage}")
    print(f"speed (1 thread): {speed['frames_per_s']:.1f} sweeps/s, "
          f"{speed['ms_per_person_frame']:.2f} ms per person-frame "
          f"(network alone {speed['net_ms_per_person_frame']:.2f} ms)")
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(out, indent=1, default=float))
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
