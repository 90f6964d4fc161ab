"""Benchmark the scene simulator: time per stage, visibility figures, stand-in errors.

    .venv/bin/python scripts/bench_sim.py                     # humanm3_like, 10 people,
                                                              # 300 sweeps, 4 cameras
    .venv/bin/python scripts/bench_sim.py --scene tiny --json bench_sim.json

Prints a table and one JSON object (also written to ``--json`` if given).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from freecap_graph.body.model import load_body_model
from freecap_graph.sim.params import load_scene_params
from freecap_graph.sim.report import measure_frontend_errors
from freecap_graph.sim.simulate import run_simulation


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="humanm3_like")
    ap.add_argument("--persons", type=int, default=10)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--cameras", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="also write the JSON here")
    args = ap.parse_args(argv)

    params = load_scene_params(args.scene).with_overrides(
        persons=args.persons, cameras=args.cameras, frames=args.frames)
    t0 = time.perf_counter()
    model = load_body_model("anny24")
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = run_simulation(params, args.seed, model=model)
    total_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    report = measure_frontend_errors(result, model)
    report_s = time.perf_counter() - t0

    s = result.session
    print(f"scene {args.scene}: {args.persons} people, {args.frames} sweeps, "
          f"{args.cameras} cameras, seed {args.seed}")
    print(f"  body model load {load_s:6.2f} s")
    for k, v in result.stage_times_s.items():
        print(f"  {k:15s} {v:6.2f} s")
    print(f"  {'total':15s} {total_s:6.2f} s   (error report {report_s:.2f} s)")
    st = result.stats
    print(f"LiDAR: {st.lidar_points_per_frame:.0f} returns on people per sweep, "
          f"{len(s.lidar_people.track_ids)} tracks "
          f"({int((s.ground_truth.lidar_track_person < 0).sum())} false)")
    for cam in result.cameras:
        cid = cam.camera_id
        tp = s.ground_truth.camera_track_person[cid]
        print(f"camera {cid} ({cam.pattern}): sees {st.people_seen_frac[cid]:.0%} of the "
              f"people over the session, {st.people_per_frame_frac[cid]:.0%} per frame; "
              f"{len(tp)} tracks ({int((tp < 0).sum())} false); "
              f"{st.camera_only_detections[cid]} person-frames the LiDAR does not track")
    print(report.format())
    out = {
        "scene": args.scene, "persons": args.persons, "frames": args.frames,
        "cameras": args.cameras, "seed": args.seed,
        "stage_times_s": result.stage_times_s, "total_s": total_s,
        "model_load_s": load_s, "report_s": report_s,
        "stats": {"lidar_points_per_frame": st.lidar_points_per_frame,
                  "people_seen_frac": st.people_seen_frac,
                  "people_per_frame_frac": st.people_per_frame_frac,
                  "camera_only_detections": st.camera_only_detections},
        "frontend_errors": report.to_dict(),
    }
    text = json.dumps(out, indent=1, sort_keys=True)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
