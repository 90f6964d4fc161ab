"""``freecap demo``: the main job. Simulates a humanm3_like scene (6 people, 2 moving
cameras, 20 s), runs the pipeline offline and online, evaluates, and prints a table that
compares LiDAR-only, offline, online and the calibrated oracle. Writes ./demo_out/."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("demo", help="simulate a scene, run offline + online, print a summary")
    p.add_argument("--out", default="demo_out")
    p.add_argument("--persons", type=int, default=6)
    p.add_argument("--cameras", type=int, default=2)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args) -> int:
    from tqdm import tqdm

    from freecap_graph.core.types import JointEstimates
    from freecap_graph.evaluation.session_eval import evaluate_result
    from freecap_graph.io.atomic import atomic_write_text
    from freecap_graph.io.session import read_session, write_session
    from freecap_graph.offline.solve import solve_offline
    from freecap_graph.pipeline.outputs import write_result
    from freecap_graph.pipeline.stages import (
        PipelineParams,
        PipelineResult,
        make_problem,
        run_pipeline,
    )
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    log = logging.getLogger("freecap.demo")
    out = Path(args.out)
    t_all = time.perf_counter()
    quiet = logging.getLogger().level > logging.INFO
    steps = tqdm(total=6, desc="demo", unit="stage", disable=quiet)
    sp = load_scene_params("humanm3_like")
    frames = int(round(args.seconds * sp.lidar.rate_hz)) + 1
    sp = sp.with_overrides(persons=args.persons, cameras=args.cameras, frames=frames)
    t0 = time.perf_counter()
    session = simulate(sp, args.seed)
    write_session(session, out / "session")
    session = read_session(out / "session", load_scans=False)
    sim_s = time.perf_counter() - t0
    steps.update(1)
    params = PipelineParams()
    rows = []
    gt = session.ground_truth

    def add_row(name, joints, cams, seconds):
        rep = evaluate_result(joints, cams, gt, session.lidar_rate_hz)
        rows.append({"method": name, "mpjpe_ps_mm": rep["joints"]["mpjpe_ps_mm"],
                     "mpjpe_pst_mm": rep["joints"]["mpjpe_pst_mm"],
                     "accel_err_mps2": rep["joints"]["accel_err_mps2"],
                     "cam_ate_cm": rep.get("cam_ate_cm"), "cam_rot_deg": rep.get("cam_rot_deg"),
                     "seconds": seconds})
        return rep

    lp = session.lidar_people
    add_row("LiDAR front-end", JointEstimates(lp.timestamps_s, lp.track_ids, lp.keypoints_w), {}, 0.0)
    t0 = time.perf_counter()
    sol0 = solve_offline(make_problem(session, None, params.graph), params.graph)
    add_row("LiDAR-only graph", sol0.joints, {}, time.perf_counter() - t0)
    steps.update(1)
    for mode, oracle, name in (("offline", False, "offline (PCM + graph)"),
                               ("online", False, "online (fixed-lag, 1 s)"),
                               ("offline", True, "oracle (calibrated)")):
        t0 = time.perf_counter()
        res: PipelineResult = run_pipeline(session, mode, params, oracle=oracle)
        dt = time.perf_counter() - t0
        rep = add_row(name, res.joints, res.camera_trajectories, dt)
        write_result(res, session, out / ("oracle" if oracle else mode), rep)
        steps.update(1)
    total = time.perf_counter() - t_all
    summary = {"session": {"persons": args.persons, "cameras": args.cameras,
                           "seconds": args.seconds, "seed": args.seed, "simulate_s": sim_s},
               "rows": rows, "total_s": total}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=float))
    table = format_table(rows)
    atomic_write_text(out / "summary.md", table + f"\nTotal {total:.1f} s (simulation {sim_s:.1f} s).\n")
    steps.update(1)
    steps.close()
    print(table)
    print(f"total {total:.1f} s (simulation {sim_s:.1f} s); results in {out}/")
    log.info("demo done")
    return 0


def format_table(rows: list[dict]) -> str:
    def f(v, fmt):
        return "-" if v is None or v != v else format(v, fmt)
    lines = ["| method | MPJPE PS (mm) | MPJPE PST (mm) | Accel (m/s^2) | cam ATE (cm) | cam rot (deg) | time (s) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['method']} | {f(r['mpjpe_ps_mm'], '.1f')} | {f(r['mpjpe_pst_mm'], '.1f')} | "
                     f"{f(r['accel_err_mps2'], '.2f')} | {f(r['cam_ate_cm'], '.1f')} | "
                     f"{f(r['cam_rot_deg'], '.2f')} | {f(r['seconds'], '.1f')} |")
    return "\n".join(lines)
