"""Recall, precision and track identity of ``freecap detect2d`` (multi-person) on rendered scenes.

Simulates a scene (default humanm3_like, 6 people, 2 cameras), renders every camera frame
of the first ``--lidar-frames`` sweeps (``sim/render.py``, >= 960x540), runs the tiled
PoseLandmarker + merge + plausibility + linker, and scores against the simulator's truth:

- a true person counts in a frame when at least ``--min-visible`` of its 17 COCO keypoints
  are in the image and not hidden by another body;
- a detection matches a true person (Hungarian) when the median distance of its COCO-17
  keypoints (from BlazePose-33) to the true ones is at most ``--match-frac`` of the
  person's image height;
- recall = matched / counted true people (also by distance), precision = matched /
  detections; tracks: ID switches (a true person's matched track changes), and per track
  the mean pixel distance to its majority person;
- ``--guided``: a second pass in crops around the true people projected into the camera
  (the stand-in for LiDAR people through PCM's coarse camera pose), for those the first
  pass missed.

    python scripts/bench_detect2d.py --json bench_out/detect2d.json [--guided]

Needs the [detect] extra (``make detect-setup``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

# BlazePose-33 index of each COCO-17 keypoint.
COCO_FROM_BLAZE = np.array([0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28])
DIST_BINS_M = (0.0, 5.0, 10.0, 20.0, 40.0)


def match_frame(det_kp: np.ndarray, uv: np.ndarray, vis: np.ndarray, height: np.ndarray,
                counted: np.ndarray, frac: float) -> dict[int, int]:
    """{true person: detection} for one frame. det_kp (D, 33, 3); uv (P, 17, 2)."""
    if len(det_kp) == 0 or not counted.any():
        return {}
    d17 = det_kp[:, COCO_FROM_BLAZE, :2]  # (D, 17, 2)
    dist = np.linalg.norm(uv[:, None] - d17[None], axis=-1)  # (P, D, 17)
    dist = np.where(vis[:, None], dist, np.nan)
    with np.errstate(all="ignore"):
        med = np.nanmedian(dist, axis=-1) / np.maximum(height[:, None], 1.0)
    med = np.where(counted[:, None] & np.isfinite(med), med, np.inf)
    big = 1e6
    r, c = linear_sum_assignment(np.where(med <= frac, med, big))
    return {int(p): int(d) for p, d in zip(r, c) if med[p, d] <= frac}


def run(args) -> dict:
    import cv2
    from tqdm import tqdm

    from freecap_graph.body.model import load_body_model
    from freecap_graph.frontend.detect2d import MediaPipePoseLandmarker, accept_poses
    from freecap_graph.frontend.multiperson import (
        MergeParams,
        PlausibilityParams,
        TileParams,
        add_guided_poses,
        detect_frame_poses,
    )
    from freecap_graph.frontend.tracks2d import Tracks2DParams, link_detections
    from freecap_graph.sim.params import RenderParams, load_scene_params
    from freecap_graph.sim.render import render_camera
    from freecap_graph.sim.simulate import run_simulation

    params = load_scene_params(args.scene).with_overrides(
        persons=args.persons, cameras=args.cameras, frames=args.lidar_frames)
    if args.area_m is not None:  # spread the people farther (3-40 m from the cameras)
        w, d = args.area_m
        params = dataclasses.replace(params, people=dataclasses.replace(
            params.people, area_size_m=(w, d), area_center_m=(2.0 + w / 2, 0.0)))
    model = load_body_model("anny24")
    sim = run_simulation(params, args.seed, model=model)
    est = MediaPipePoseLandmarker(args.bundle, args.num_poses, args.conf, args.conf)
    tiles = TileParams(tile_px=args.tile_px, stride_px=args.stride_px,
                       whole_image_px=args.whole_image_px)
    merge, plaus = MergeParams(), PlausibilityParams()
    out: dict = {"scene": args.scene, "persons": args.persons, "seed": args.seed,
                 "area_m": args.area_m, "lidar_frames": args.lidar_frames,
                 "width_px": args.width_px, "tile_px": args.tile_px,
                 "stride_px": args.stride_px, "cameras": {}}
    totals = {k: np.zeros(len(DIST_BINS_M) - 1) for k in ("gt", "hit", "hit_guided")}
    tot_det = tot_match = tot_det_g = tot_match_g = 0
    t_detect = t_guided = 0.0
    n_frames = 0
    for cam in sim.cameras:
        view = sim.camera_truth[cam.camera_id].view
        s = args.width_px / cam.intrinsics.width_px
        rp = RenderParams(width_px=args.width_px, frames=len(cam.times_s))
        images = render_camera(sim.scene, cam, model, rp)
        first, guided = [], []
        for k, bgr in tqdm(images, desc=f"detect {cam.camera_id}", unit="frame",
                           leave=False):
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            t0 = time.perf_counter()
            fp = detect_frame_poses(rgb, est.estimate_all, tiles, merge, plaus)
            t_detect += time.perf_counter() - t0
            first.append(fp)
            if args.guided:
                uv = view.uv_px[:, k] * s
                front = view.depth_m[:, k] > 0.1
                boxes = []
                for p in range(len(uv)):
                    if front[p].sum() >= 8:
                        q = uv[p][front[p]]
                        boxes.append([q[:, 0].min(), q[:, 1].min(), q[:, 0].max(),
                                      q[:, 1].max()])
                t0 = time.perf_counter()
                guided.append(add_guided_poses(rgb, est.estimate_all, fp, np.array(boxes),
                                               merge, plaus))
                t_guided += time.perf_counter() - t0
        n_frames += len(images)
        frames_idx = [k for k, _ in images]
        dets = accept_poses(first, plaus)
        dets_g = accept_poses(guided, plaus) if args.guided else None
        times = cam.times_s[frames_idx]
        linked = link_detections(dets, times - times[0], "blazepose33", Tracks2DParams())
        per = {"gt": np.zeros(len(DIST_BINS_M) - 1), "hit": np.zeros(len(DIST_BINS_M) - 1),
               "hit_guided": np.zeros(len(DIST_BINS_M) - 1)}
        n_det = n_match = n_det_g = n_match_g = 0
        track_of_person: dict[int, list[int]] = {}
        track_err: dict[int, dict[int, list[float]]] = {}
        for i, k in enumerate(frames_idx):
            uv = view.uv_px[:, k] * s
            vis = view.visible[:, k]
            height = view.height_px[:, k] * s
            counted = vis.sum(-1) >= args.min_visible
            depth = np.nanmedian(np.where(view.in_image[:, k], view.depth_m[:, k], np.nan),
                                 axis=-1)
            bins = np.clip(np.digitize(depth, DIST_BINS_M) - 1, 0, len(DIST_BINS_M) - 2)
            kp = np.array([d.keypoints_px for d in dets[i]]).reshape(-1, 33, 3)
            m = match_frame(kp, uv, vis, height, counted, args.match_frac)
            n_det += len(kp)
            n_match += len(m)
            for p in np.flatnonzero(counted):
                per["gt"][bins[p]] += 1
                if p in m:
                    per["hit"][bins[p]] += 1
            for p, d in m.items():
                tid = int(linked.detection_track[i][d])
                track_of_person.setdefault(p, []).append(tid)
                if tid >= 0:
                    err = np.nanmean(np.linalg.norm(kp[d, COCO_FROM_BLAZE, :2] - uv[p], axis=-1)
                                     [vis[p]])
                    track_err.setdefault(tid, {}).setdefault(p, []).append(float(err))
            if args.guided:
                kpg = np.array([d.keypoints_px for d in dets_g[i]]).reshape(-1, 33, 3)
                mg = match_frame(kpg, uv, vis, height, counted, args.match_frac)
                n_det_g += len(kpg)
                n_match_g += len(mg)
                for p in mg:
                    per["hit_guided"][bins[p]] += 1
        switches = 0
        for tids in track_of_person.values():
            seq = [t for t in tids if t >= 0]
            switches += sum(a != b for a, b in zip(seq, seq[1:]))
        tracks = {}
        for tid, by_p in track_err.items():
            n = {p: len(v) for p, v in by_p.items()}
            major = max(n, key=n.get)
            all_err = [e for v in by_p.values() for e in v]
            tracks[str(tid)] = {"person": major, "purity": n[major] / sum(n.values()),
                                "frames": sum(n.values()),
                                "mean_err_px_own": float(np.mean(by_p[major])),
                                "mean_err_px_all": float(np.mean(all_err))}
        cam_out = {"frames": len(images), "detections": n_det, "matched": n_match,
                   "recall": float(per["hit"].sum() / max(per["gt"].sum(), 1)),
                   "precision": n_match / max(n_det, 1),
                   "recall_by_distance_m": {f"{a:g}-{b:g}": (float(h / g) if g else None)
                                            for a, b, h, g in zip(DIST_BINS_M, DIST_BINS_M[1:],
                                                                  per["hit"], per["gt"])},
                   "true_people_by_distance_m": {f"{a:g}-{b:g}": int(g) for a, b, g in
                                                 zip(DIST_BINS_M, DIST_BINS_M[1:], per["gt"])},
                   "tracks": len(linked.people.track_ids), "id_switches": switches,
                   "track_quality": tracks}
        if args.guided:
            cam_out.update(recall_guided=float(per["hit_guided"].sum() / max(per["gt"].sum(), 1)),
                           precision_guided=n_match_g / max(n_det_g, 1))
        out["cameras"][cam.camera_id] = cam_out
        for key in totals:
            totals[key] += per[key]
        tot_det, tot_match = tot_det + n_det, tot_match + n_match
        tot_det_g, tot_match_g = tot_det_g + n_det_g, tot_match_g + n_match_g
    est.close()
    out["summary"] = {
        "frames": n_frames, "true_people": int(totals["gt"].sum()),
        "recall": float(totals["hit"].sum() / max(totals["gt"].sum(), 1)),
        "precision": tot_match / max(tot_det, 1),
        "recall_by_distance_m": {f"{a:g}-{b:g}": (float(h / g) if g else None) for a, b, h, g
                                 in zip(DIST_BINS_M, DIST_BINS_M[1:], totals["hit"],
                                        totals["gt"])},
        "detect_s_per_frame": t_detect / max(n_frames, 1)}
    if args.guided:
        out["summary"].update(
            recall_guided=float(totals["hit_guided"].sum() / max(totals["gt"].sum(), 1)),
            precision_guided=tot_match_g / max(tot_det_g, 1),
            recall_guided_by_distance_m={
                f"{a:g}-{b:g}": (float(h / g) if g else None) for a, b, h, g in
                zip(DIST_BINS_M, DIST_BINS_M[1:], totals["hit_guided"], totals["gt"])},
            guided_s_per_frame=t_guided / max(n_frames, 1))
    return out


def _fmt_bins(d: dict) -> str:
    return ", ".join(f"{k} m {'n/a' if v is None else f'{v:.2f}'}" for k, v in d.items())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="humanm3_like")
    ap.add_argument("--persons", type=int, default=6)
    ap.add_argument("--cameras", type=int, default=2)
    ap.add_argument("--lidar-frames", type=int, default=10, help="sweeps (10 Hz); the camera "
                                                                 "frames of that span are all "
                                                                 "rendered")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--width-px", type=int, default=960)
    ap.add_argument("--tile-px", type=int, default=512)
    ap.add_argument("--stride-px", type=int, default=384)
    ap.add_argument("--whole-image-px", type=int, default=640)
    ap.add_argument("--num-poses", type=int, default=4)
    ap.add_argument("--conf", type=float, default=0.3)
    ap.add_argument("--bundle")
    ap.add_argument("--min-visible", type=int, default=8)
    ap.add_argument("--match-frac", type=float, default=0.2)
    ap.add_argument("--area-m", type=float, nargs=2, metavar=("W", "D"),
                    help="people area (m), from 2 m ahead of the LiDAR (default: the scene's)")
    ap.add_argument("--guided", action="store_true")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices: people out of view
        res = run(args)
    s = res["summary"]
    print(f"{res['scene']} {res['persons']} people, seed {res['seed']}, {s['frames']} frames "
          f"at {args.width_px} px, tiles {args.tile_px}/{args.stride_px}: recall "
          f"{s['recall']:.3f}, precision {s['precision']:.3f} ({s['true_people']} true "
          f"people), {s['detect_s_per_frame']:.2f} s/frame")
    print("  recall by distance: " + _fmt_bins(s["recall_by_distance_m"]))
    if args.guided:
        print(f"  LiDAR-guided second pass (true poses as PCM's): recall "
              f"{s['recall_guided']:.3f}, precision {s['precision_guided']:.3f}, "
              f"+{s['guided_s_per_frame']:.2f} s/frame")
        print("  guided recall by distance: " + _fmt_bins(s["recall_guided_by_distance_m"]))
    for cid, c in res["cameras"].items():
        bad = [t for t in c["track_quality"].values() if t["purity"] < 0.9]
        print(f"  {cid}: recall {c['recall']:.3f}, precision {c['precision']:.3f}, "
              f"{c['tracks']} tracks, {c['id_switches']} ID switches, "
              f"{len(bad)} mixed tracks (purity < 0.9)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
