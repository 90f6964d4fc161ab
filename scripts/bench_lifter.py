"""Benchmark the learned camera-side lifter against the simulator's stand-in body pose.

    .venv/bin/python scripts/bench_lifter.py                      # shipped checkpoint
    .venv/bin/python scripts/bench_lifter.py --checkpoint X.safetensors --json out.json

Held-out scenes (seeds 1000.., the training data uses seeds from 200000): ``--seeds`` of
``humanm3_like`` (10 people, 4 cameras) and of ``freemotion_like`` (3 people, 4 cameras),
each preset's own length (``--duration-s``), camera stages of the simulator only. On every (true person camera
track, frame) where the stand-in, the lifter and the truth all give a body pose, it
reports the J Err (PS) of the mean-shape skeleton posed by each (the measure of the
stand-in's published ~73 mm), and the mean geodesic angle of the 23 local rotations,
overall and by how much of the body is visible (keypoints with confidence > 0). Also the
mean training pose as a trivial baseline, and the lifter's speed (frames per second, one
torch thread). Prints a table and writes JSON (``--json``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from freecap_graph.body.model import load_body_model
from freecap_graph.core.rotations import axis_angle_to_matrix, geodesic_angle, matrix_to_axis_angle
from freecap_graph.sim.params import load_scene_params


def fk_mean_shape(model, bp: np.ndarray) -> np.ndarray:
    theta = np.zeros((len(bp), 24, 3))
    theta[:, 1:] = bp
    return model.forward(theta, np.zeros(model.num_betas), np.zeros((len(bp), 3)),
                         return_vertices=False).joints


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001])
    ap.add_argument("--duration-s", type=float, default=None,
                    help="scene length (default: each preset's own, 30 s / 20 s)")
    ap.add_argument("--cmu", default=None,
                    help="folder of CMU .bvh clips: also score scenes whose people perform "
                         "them (motions the procedural training data does not contain)")
    ap.add_argument("--json", default="bench_out/lifter.json")
    args = ap.parse_args(argv)

    import torch

    from learned.lifter.data import simulate_camera_tracks
    from learned.lifter.infer import DEFAULT_CHECKPOINT, BodyPoseLifter

    torch.set_num_threads(1)
    model = load_body_model("anny24")
    lifter = BodyPoseLifter.load(args.checkpoint or DEFAULT_CHECKPOINT)
    mean_R = lifter.net.mean_pose_6d.detach()
    from learned.lifter.net import rot6d_to_matrix

    mean_bp = matrix_to_axis_angle(rot6d_to_matrix(mean_R.reshape(23, 6)).double().numpy())
    rows = {"lifter": [], "standin": [], "mean_pose": []}
    ang = {"lifter": [], "standin": [], "mean_pose": []}
    nvis_all, scene_of = [], []
    lift_s, lift_frames = 0.0, 0
    runs = [(scene, seed, ()) for scene in ("humanm3_like", "freemotion_like")
            for seed in args.seeds]
    if args.cmu:
        import dataclasses

        from freecap_graph.body.retarget import retarget_bvh_folder

        clips = retarget_bvh_folder(args.cmu, model, 30.0)
        runs += [("cmu", seed, clips) for seed in args.seeds]
    for scene, seed, clips in runs:
        base = load_scene_params("humanm3_like" if scene == "cmu" else scene)
        params = base if args.duration_s is None else base.with_overrides(
            frames=round(args.duration_s * base.lidar.rate_hz))
        if clips:  # every person performs a CMU clip (no sync groups)
            params = dataclasses.replace(params, people=dataclasses.replace(
                params.people, sync_groups=()))
        tracks = simulate_camera_tracks(params, seed, clips, model=model)
        for kp, truth, standin in tracks:
            t0 = time.perf_counter()
            est = lifter.lift_track(kp)
            lift_s += time.perf_counter() - t0
            lift_frames += len(kp)
            ok = (np.isfinite(est).all((1, 2)) & np.isfinite(standin).all((1, 2))
                  & np.isfinite(truth).all((1, 2)))
            if not ok.any():
                continue
            J_true = fk_mean_shape(model, truth[ok])
            R_true = axis_angle_to_matrix(truth[ok])
            for name, bp in (("lifter", est[ok]), ("standin", standin[ok]),
                             ("mean_pose", np.broadcast_to(mean_bp, truth[ok].shape))):
                J = fk_mean_shape(model, bp)
                rows[name].append(np.linalg.norm(J - J_true, axis=-1).mean(-1))
                ang[name].append(np.degrees(geodesic_angle(axis_angle_to_matrix(bp),
                                                           R_true)).mean(-1))
            nvis_all.append((kp[ok, :, 2] > 0).sum(-1))
            scene_of += [scene] * int(ok.sum())
        print(f"{scene} seed {seed}: {len(tracks)} tracks", flush=True)
    nvis = np.concatenate(nvis_all)
    scene_of = np.asarray(scene_of)
    err = {k: np.concatenate(v) * 1000 for k, v in rows.items()}
    deg = {k: np.concatenate(v) for k, v in ang.items()}
    preset = scene_of != "cmu"
    buckets = {"all (presets)": preset, "full body (17 kp)": preset & (nvis == 17),
               "13-16 kp": preset & (nvis >= 13) & (nvis < 17),
               "under 13 kp": preset & (nvis < 13),
               "humanm3_like": scene_of == "humanm3_like",
               "freemotion_like": scene_of == "freemotion_like",
               "CMU motions": scene_of == "cmu"}
    out = {"frames": len(nvis), "seeds": args.seeds, "duration_s": args.duration_s,
           "checkpoint": str(args.checkpoint or DEFAULT_CHECKPOINT),
           "lifter_fps": lift_frames / lift_s, "buckets": {}}
    print(f"{len(nvis)} track-frames scored; lifter {lift_frames / lift_s:.0f} frames/s "
          "(one thread)")
    print(f"{'subset':<20} {'frames':>7} {'lifter PS mm':>13} {'stand-in':>9} {'mean pose':>10}"
          f" {'lifter deg':>11} {'stand-in deg':>13}")
    for name, m in buckets.items():
        if not m.any():
            continue
        b = {k: {"j_err_ps_mm": float(err[k][m].mean()),
                 "j_err_ps_median_mm": float(np.median(err[k][m])),
                 "angle_deg": float(deg[k][m].mean())} for k in err}
        b["frames"] = int(m.sum())
        out["buckets"][name] = b
        print(f"{name:<20} {int(m.sum()):>7} {b['lifter']['j_err_ps_mm']:>13.1f} "
              f"{b['standin']['j_err_ps_mm']:>9.1f} {b['mean_pose']['j_err_ps_mm']:>10.1f} "
              f"{b['lifter']['angle_deg']:>11.2f} {b['standin']['angle_deg']:>13.2f}")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
