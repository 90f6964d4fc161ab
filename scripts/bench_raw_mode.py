"""Raw mode against stand-in mode: MPJPE of the LiDAR front-end alone and of the offline
pipeline, with the simulator's stand-in LiDAR outputs (``--frontend standin``) and with the
raw-scan path (tracking + learned LiDAR pose network, ``--frontend learned``, with the
session's camera body poses, and with the learned lifter's: ``learned+lifter``, what
``freecap run --frontend learned`` does), on the same
simulated sessions (6 people, or the preset's count if fewer, 2 cameras, 100 LiDAR frames, seed 0).

    python scripts/bench_raw_mode.py [--scenes humanm3_like,freemotion_like] [--json OUT]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time

from freecap_graph.bench.graph import _cam_metrics, _joint_metrics
from freecap_graph.pipeline.frontends import apply_frontend
from freecap_graph.pipeline.stages import PipelineParams, run_pipeline
from freecap_graph.sim.params import load_scene_params
from freecap_graph.sim.simulate import simulate


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="humanm3_like,freemotion_like")
    ap.add_argument("--persons", type=int, default=6)
    ap.add_argument("--cameras", type=int, default=2)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default="bench_out/raw_mode.json")
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    out = {}
    for scene in a.scenes.split(","):
        base = load_scene_params(scene)
        persons = min(a.persons, base.people.count)   # freemotion_like holds 1-3 people
        sp = base.with_overrides(persons=persons, cameras=a.cameras, frames=a.frames)
        s0 = simulate(sp, a.seed)
        for fe, lift in (("standin", False), ("learned", False), ("learned", True)):
            t = time.time()
            s = apply_frontend(s0, fe, lift_cameras=lift)
            lp = s.lidar_people
            r = run_pipeline(s, "offline", dataclasses.replace(PipelineParams(), run_smpl=False))
            row = {"frontend_only": _joint_metrics(s, lp.keypoints_w, lp.track_ids),
                   "offline": _joint_metrics(s, r.joints.joints_w, r.joints.track_ids),
                   **_cam_metrics(s, r.camera_trajectories), "seconds": time.time() - t}
            name = f"{scene}/{fe}" + ("+lifter" if lift else "")
            out[name] = row
            print(name, json.dumps(row), flush=True)
    with open(a.json, "w") as f:
        json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
