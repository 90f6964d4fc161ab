"""``freecap demo``: the main job. Simulates a humanm3_like scene (6 people, 2 moving
cameras, 20 s), runs the pipeline offline and online, evaluates, and prints a table that
compares LiDAR-only, offline, online and the calibrated oracle. Writes ./demo_out/::

    summary.md / summary.json        the table (and its timings)
    session/                         the simulated session (with ground truth)
    offline/ online/ oracle/         the three result folders (``freecap run`` layout)
    bvh/track_<id>.bvh               the offline result, one BVH per person
    view/                            the offline result seen: topdown.png (with ground
                                     truth), reprojection_<camera>_<frame>.png, errors.png
                                     and recording.rrd (``rerun demo_out/view/recording.rrd``)

and ends by printing where to look.

The folder is written whole (``io.atomic.replace_folder``: into a sibling temporary folder,
renamed into place when the demo is done, under the lock ``.demo_out.lock``); a rerun keeps
the previous one as ``demo_out.prev``, so no file of an earlier run (a person's BVH, a
figure) is left beside the new ones.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("demo", help="simulate a scene, run offline + online, print a summary")
    p.add_argument("--out", default="demo_out",
                   help="the demo's folder, written whole; a rerun keeps the one it "
                        "replaces as OUT.prev")
    p.add_argument("--persons", type=int, default=6)
    p.add_argument("--cameras", type=int, default=2)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


# what the demo writes in its folder (an existing folder holding anything else is refused)
DEMO_ENTRIES = frozenset({"summary.md", "summary.json", "session", "offline", "online",
                          "oracle", "bvh", "view"})


def run(args) -> int:
    from freecap_graph.io.atomic import check_out_folder, replace_folder

    out = check_out_folder(args.out, DEMO_ENTRIES)  # before any work
    with replace_folder(out, DEMO_ENTRIES) as tmp:
        table, total, sim_s, shown = _demo(args, tmp)
        for name in DEMO_ENTRIES:  # the result folders' own locks, private to this folder
            (tmp / f".{name}.lock").unlink(missing_ok=True)
    print(table)
    print(f"total {total:.1f} s (simulation {sim_s:.1f} s); results in {args.out}/")
    print(where_to_look(_rebased(shown, tmp, Path(args.out)), Path(args.out)))
    logging.getLogger("freecap.demo").info("demo done")
    return 0


def _rebased(shown: "ShownResults", tmp: Path, out: Path) -> "ShownResults":
    """``shown`` with its paths in the temporary folder moved to where they are now."""
    import dataclasses

    def move(p):
        return None if p is None else out / Path(p).relative_to(tmp)

    return dataclasses.replace(
        shown, result_dir=move(shown.result_dir), bvh=tuple(map(move, shown.bvh)),
        topdown=move(shown.topdown), reprojections=tuple(map(move, shown.reprojections)),
        errors=move(shown.errors), rrd=move(shown.rrd))


def _demo(args, out: Path) -> tuple[str, float, float, "ShownResults"]:
    """The demo, written into ``out``: (the table, total and simulation seconds, what
    ``show_results`` wrote)."""
    from tqdm import tqdm

    from freecap_graph.core.types import JointEstimates
    from freecap_graph.evaluation.session_eval import evaluate_result
    from freecap_graph.io.atomic import atomic_write_text
    from freecap_graph.io.session import read_session, write_session
    from freecap_graph.offline.solve import solve_offline
    from freecap_graph.pipeline.outputs import session_content_hash, write_result
    from freecap_graph.pipeline.stages import (
        PipelineParams,
        PipelineResult,
        make_problem,
        run_pipeline,
    )
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    t_all = time.perf_counter()
    quiet = logging.getLogger().level > logging.INFO
    steps = tqdm(total=7, desc="demo", unit="stage", disable=quiet)
    sp = load_scene_params("humanm3_like")
    frames = int(round(args.seconds * sp.lidar.rate_hz)) + 1
    sp = sp.with_overrides(persons=args.persons, cameras=args.cameras, frames=frames)
    t0 = time.perf_counter()
    session = simulate(sp, args.seed)
    write_session(session, out / "session")
    session = read_session(out / "session", load_scans=False)
    sha = session_content_hash(out / "session")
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
        write_result(res, session, out / ("oracle" if oracle else mode), rep,
                     session_sha256=sha)
        steps.update(1)
    total = time.perf_counter() - t_all
    summary = {"session": {"persons": args.persons, "cameras": args.cameras,
                           "seconds": args.seconds, "seed": args.seed, "simulate_s": sim_s},
               "rows": rows, "total_s": total}
    shown = show_results(out / "offline", out / "session", out)
    summary["outputs_s"] = shown.seconds
    steps.update(1)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=float))
    table = format_table(rows)
    atomic_write_text(out / "summary.md", table + f"\nTotal {total:.1f} s (simulation {sim_s:.1f} s).\n")
    steps.update(1)
    steps.close()
    return table, total, sim_s, shown


@dataclass(frozen=True)
class ShownResults:
    """What ``show_results`` wrote for one result folder.

    Attributes:
        result_dir: the result shown.
        bvh: one BVH per person (empty when the run has no SMPL fit).
        topdown: the top-down figure.
        reprojections: the reprojection figures.
        errors: the errors-over-time figure, or None without ground truth.
        rrd: the rerun recording, or None (no rerun-sdk).
        camera_lines: each camera's path check line.
        notes: what was left out, and why.
        seconds: wall-clock seconds of each output: ``bvh``, ``figures``, ``recording``.
    """

    result_dir: Path
    bvh: tuple[Path, ...]
    topdown: Path
    reprojections: tuple[Path, ...]
    errors: Path | None
    rrd: Path | None
    camera_lines: tuple[str, ...]
    notes: tuple[str, ...]
    seconds: dict[str, float]


def show_results(result_dir: Path, session_dir: Path, out: Path) -> ShownResults:
    """Write ``out/bvh/`` (every person's BVH) and ``out/view/`` (figures and the rerun
    recording, with the session's scans and ground truth) for one result folder."""
    from freecap_graph.export.exporter import export_result
    from freecap_graph.export.result import read_result
    from freecap_graph.io.errors import InputError
    from freecap_graph.io.session import read_session
    from freecap_graph.viz.recording import write_rrd
    from freecap_graph.viz.view import rendered_frames, write_view

    result = read_result(result_dir)
    seconds, notes = {}, []
    t0 = time.perf_counter()
    try:
        bvh = export_result(result, "bvh", out / "bvh")
        bvh_files, notes = bvh.files, list(bvh.skipped)
    except InputError as e:  # no SMPL fit in this run
        bvh_files, notes = (), [str(e)]
    seconds["bvh"] = time.perf_counter() - t0
    session = read_session(session_dir)
    t0 = time.perf_counter()
    view = write_view(result, out / "view", session, session_dir, rrd=False)
    seconds["figures"] = time.perf_counter() - t0
    notes += view.notes
    t0 = time.perf_counter()
    try:
        import rerun  # noqa: F401
    except ModuleNotFoundError:
        rrd = None
        notes.append("no rerun recording: rerun-sdk is not installed (pip install rerun-sdk)")
    else:
        rrd = write_rrd(out / "view" / "recording.rrd", result, session,
                        rendered_frames(session_dir, [c.camera_id for c in result.cameras]))
    seconds["recording"] = time.perf_counter() - t0
    figs = view.figures
    return ShownResults(
        Path(result_dir), tuple(bvh_files), figs[0],
        tuple(f for f in figs if f.name.startswith("reprojection_")),
        next((f for f in figs if f.name == "errors.png"), None), rrd,
        tuple(c.line() for c in view.cameras), tuple(notes), seconds)


def where_to_look(shown: ShownResults, out: Path) -> str:
    """The lines the demo ends with: each output, its folder, and how to open it."""
    s = shown.seconds
    lines = [f"Where to look (the offline result, {shown.result_dir}/; "
             f"outputs took BVH {s['bvh']:.1f} s, figures {s['figures']:.1f} s, "
             f"recording {s['recording']:.1f} s):"]
    if shown.bvh:
        lines.append(f"  BVH, one per person:  {shown.bvh[0].parent}/track_<id>.bvh "
                     f"({len(shown.bvh)} files)")
    lines.append(f"  top-down figure, with ground truth:  {shown.topdown}")
    if shown.reprojections:
        lines.append(f"  reprojection figures ({len(shown.reprojections)}):  "
                     f"{shown.reprojections[0].parent}/reprojection_*.png")
    if shown.errors is not None:
        lines.append(f"  errors over time:  {shown.errors}")
    if shown.rrd is not None:
        lines.append(f"  rerun recording:  {shown.rrd}  (open it: rerun {shown.rrd})")
    lines.append(f"  table:  {out / 'summary.md'};  run reports:  {out}/<mode>/report.md")
    lines += ["Camera paths (offline):"] + [f"  {c}" for c in shown.camera_lines]
    lines += [f"  note: {n}" for n in shown.notes]
    return "\n".join(lines)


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
