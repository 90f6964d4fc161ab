"""Benchmark the LiDAR person front-end on simulated crowds: CLEAR-MOT counts and speed.

    .venv/bin/python scripts/bench_lidar_tracking.py                  # humanm3_like,
                                                                      # 4/8/12 people,
                                                                      # 100 sweeps, seeds 0-1
    .venv/bin/python scripts/bench_lidar_tracking.py --persons 4 --seeds 0 --json out.json

Every sweep keeps all returns (``save_points: all``: the full ground, as a real sensor
gives it). The front-end is ``configs/frontend/lidar.yaml`` with the sensor origin set to
the simulator's mast. Scores come from ``freecap_graph.frontend.lidar.evaluate`` (a
person is required in a sweep from 15 returns on); the simulator's own tracker stand-in
(the labels the simulator writes, errors drawn from the truth) is scored alike, for
reference. ``time_per_frame_ms`` is the wall time of ``track_scans`` per sweep, one
process. Prints a table and one JSON object (also written to ``--json`` if given).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from freecap_graph.body.model import load_body_model
from freecap_graph.frontend.lidar import load_lidar_frontend_params, track_scans
from freecap_graph.frontend.lidar.evaluate import evaluate_labels
from freecap_graph.sim.params import load_scene_params
from freecap_graph.sim.simulate import run_simulation


def bench_one(scene: str, persons: int, frames: int, seed: int, save_points: str, model,
              config: Path | None) -> dict:
    """Simulate one crowd, run the front-end, score it; returns one JSON-able row."""
    sp = load_scene_params(scene).with_overrides(persons=persons, frames=frames, cameras=0)
    sp = dataclasses.replace(sp, lidar=dataclasses.replace(sp.lidar, save_points=save_points))
    t0 = time.perf_counter()
    session = run_simulation(sp, seed, model=model).session
    sim_s = time.perf_counter() - t0
    params = load_lidar_frontend_params(config) if config else load_lidar_frontend_params()
    params = dataclasses.replace(params, tracker=dataclasses.replace(
        params.tracker, sensor_origin_w=(0.0, 0.0, sp.lidar.mount_height_m)))
    scans, gt = session.scans, session.ground_truth
    t0 = time.perf_counter()
    res = track_scans(scans, params)
    track_s = time.perf_counter() - t0
    ours = evaluate_labels(res.scans.labels, scans.offsets, gt.point_person_ids)
    ref = evaluate_labels(scans.labels, scans.offsets, gt.point_person_ids)
    st = res.stats
    return {
        "persons": persons, "seed": seed, "frames": frames,
        "points_per_frame": len(scans.points_w) / scans.num_frames,
        "mot": ours.as_dict(),
        "merged_clusters": st.num_merged_tracks + st.num_merged_size,
        "merged_by_tracks": st.num_merged_tracks, "merged_by_size": st.num_merged_size,
        "candidate_clusters": st.num_candidates,
        "merged_cluster_frac": st.merged_cluster_frac,
        "split_detection_frac": st.num_split_detections / max(st.num_detections, 1),
        "static_tracks": st.num_static_tracks,
        "tracks_reported": st.num_tracks_reported,
        "time_per_frame_ms": 1000.0 * track_s / scans.num_frames,
        "sim_s": sim_s,
        "sim_standin_mot": ref.as_dict(),
    }


def _fmt(r: dict) -> str:
    m, s = r["mot"], r["sim_standin_mot"]
    return (f"{r['persons']:3d} {r['seed']:4d} {m['num_gt']:6d} {m['id_switches']:5d} "
            f"{m['misses']:6d} {m['false_positives']:5d} {m['num_false_tracks']:6d} "
            f"{m['mota']:7.3f} {r['merged_cluster_frac']:7.3f} {r['time_per_frame_ms']:8.1f}"
            f"   | {s['mota']:6.3f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="humanm3_like")
    ap.add_argument("--persons", type=int, nargs="+", default=[4, 8, 12])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--save-points", default="all", choices=["all", "persons"])
    ap.add_argument("--config", type=Path, help="front-end YAML (default: the shipped one)")
    ap.add_argument("--json", type=Path, help="also write the JSON here")
    args = ap.parse_args(argv)

    model = load_body_model("anny24")
    rows = []
    print("ppl seed  GT-pf  IDSW misses    FP FTrack    MOTA  merged  ms/frame   | stand-in"
          " MOTA")
    for persons in args.persons:
        for seed in args.seeds:
            rows.append(bench_one(args.scene, persons, args.frames, seed, args.save_points,
                                  model, args.config))
            print(_fmt(rows[-1]), flush=True)
    out = {"scene": args.scene, "frames": args.frames, "save_points": args.save_points,
           "columns": {"GT-pf": "required person-frames", "FP": "false-positive "
                       "track-frames", "FTrack": "tracks never on a person", "merged":
                       "share of candidate clusters split as merged"},
           "runs": rows}
    text = json.dumps(out, indent=1, sort_keys=True)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
