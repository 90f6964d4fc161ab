"""``freecap bench graph`` and ``freecap bench online`` (registered by ``cmd_bench``)."""

from __future__ import annotations

import json
import logging

log = logging.getLogger(__name__)


def register_graph(bench_sub) -> None:
    p = bench_sub.add_parser("graph", help="factor graph vs LiDAR-only, PCM-only and oracle")
    p.add_argument("--scene", default="humanm3_like")
    p.add_argument("--persons", type=int, default=10)
    p.add_argument("--cameras", default="1,2,4", help="comma list, e.g. 1,2,4")
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--seeds", default="0-1")
    p.add_argument("--no-online", action="store_true", help="leave the online method out")
    p.add_argument("--no-scaling", action="store_true", help="skip the 1x/2x/4x length scaling")
    p.add_argument("--config", default=None, help="pipeline YAML")
    p.add_argument("--json", default=None)
    p.set_defaults(func=run_graph)


def register_offline_time(bench_sub) -> None:
    p = bench_sub.add_parser("offline-time", help="wall time of the offline pipeline on one "
                                                  "session, by number of worker processes")
    p.add_argument("--scene", default="humanm3_like")
    p.add_argument("--persons", type=int, default=10)
    p.add_argument("--cameras", type=int, default=4)
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", default="1,2", help="comma list, run in this order")
    p.add_argument("--smpl", action="store_true", help="include the SMPL fit")
    p.add_argument("--config", default=None)
    p.add_argument("--json", default=None)
    p.set_defaults(func=run_offline_time)


def run_offline_time(args) -> int:
    from freecap_graph.bench.graph import time_offline
    from freecap_graph.io.errors import InputError
    from freecap_graph.pipeline.config import load_pipeline_params

    try:
        workers = [int(w) for w in args.workers.split(",")]
    except ValueError:
        raise InputError("--workers", args.workers, "expected a comma list of integers") from None
    if not workers or min(workers) < 1:
        raise InputError("--workers", args.workers, "every entry must be at least 1")
    out = time_offline(args.scene, args.persons, args.cameras, args.frames, args.seed, workers,
                       load_pipeline_params(args.config), args.smpl)
    print(f"{out['duration_s']:.0f} s session, {args.persons} people, {args.cameras} cameras:")
    for r in out["runs"]:
        print(f"  workers {r['workers']}: {r['total_s']:.1f} s (matching {r['matching_s']:.1f}, "
              f"graph {r['graph_s']:.1f}: build {r['graph_build_s']:.1f}, solve "
              f"{r['graph_solve_s']:.1f}, {r['lm_iterations']} LM iterations"
              + (f"; SMPL {r['smpl_s']:.1f}" if "smpl_s" in r else "") +
              f") | MPJPE PS {r['mpjpe_ps_mm']:.1f} / PST {r['mpjpe_pst_mm']:.1f} mm, "
              f"ATE {r['cam_ate_cm']:.1f} cm")
    _write(out, args.json)
    return 0


def register_online(bench_sub) -> None:
    p = bench_sub.add_parser("online", help="fixed-lag online estimation vs offline smoothing")
    p.add_argument("--scene", default="humanm3_like")
    p.add_argument("--persons", type=int, default=10)
    p.add_argument("--cameras", default="1,2,4")
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--seeds", default="0")
    p.add_argument("--config", default=None)
    p.add_argument("--json", default=None)
    p.set_defaults(func=run_online)


def _common(args):
    from freecap_graph.bench.common import parse_seeds
    from freecap_graph.io.errors import InputError
    from freecap_graph.pipeline.config import load_pipeline_params

    try:
        cams = [int(c) for c in args.cameras.split(",")]
    except ValueError:
        raise InputError("--cameras", args.cameras, "expected a comma list of integers") from None
    return parse_seeds(args.seeds), cams, load_pipeline_params(args.config)


def _write(obj, path):
    from freecap_graph.io.atomic import atomic_write_text
    from freecap_graph.io.jsonio import to_jsonable

    text = json.dumps(to_jsonable(obj), indent=2)
    if path:
        atomic_write_text(path, text)


def run_graph(args) -> int:
    from tqdm import tqdm

    from freecap_graph.bench.graph import run_graph_benchmark

    seeds, cams, params = _common(args)
    bar = tqdm(total=len(seeds), desc="bench graph", unit="seed")
    out = run_graph_benchmark(args.scene, args.persons, cams, args.frames, seeds, params,
                              online=not args.no_online, scaling=not args.no_scaling,
                              progress=bar.update)
    bar.close()
    print(f"{'method':16s} {'PS mm':>7s} {'PST mm':>7s} {'accel':>6s} {'ATE cm':>7s} {'rot deg':>7s} {'ms/frame':>9s}")
    for name, m in out["methods"].items():
        print(f"{name:16s} {m['mpjpe_ps_mm']:7.1f} {m['mpjpe_pst_mm']:7.1f} {m['accel_err']:6.2f} "
              f"{m['cam_ate_cm']:7.1f} {m['cam_rot_deg']:7.2f} {m['ms_per_frame']:9.1f}")
    for C in out["cameras"]:
        _print_groups(out["methods"], C)
    for row in out.get("scaling", []):
        print("scaling", row)
    _write(out, args.json)
    return 0


def _print_groups(methods: dict, C: int) -> None:
    """The per-coverage-group table of the methods with ``C`` cameras, the camera-less
    methods scored on the same people."""
    from freecap_graph.evaluation.coverage import GROUPS

    rows = []
    for name, m in methods.items():
        if name.endswith(f"_c{C}"):
            rows.append((name, m))
        elif f"c{C}" in m.get("by_cameras", {}):
            rows.append((name, m["by_cameras"][f"c{C}"]))
    if not rows:
        return
    people = " / ".join(f"{rows[0][1][g]['people']:.1f}" for g in GROUPS)
    print(f"by coverage, {C} camera(s) (true poses; people {'/'.join(GROUPS)}: {people}), "
          "MPJPE PS/PST mm")
    print(f"{'method':16s} " + " ".join(f"{g:>13s}" for g in GROUPS))
    for name, m in rows:
        print(f"{name:16s} " + " ".join(f"{m[g]['mpjpe_ps_mm']:6.1f}/{m[g]['mpjpe_pst_mm']:6.1f}"
                                        for g in GROUPS))


def run_online(args) -> int:
    from freecap_graph.bench.graph import run_online_benchmark

    seeds, cams, params = _common(args)
    out = run_online_benchmark(args.scene, args.persons, cams, args.frames, seeds, params)
    for c, row in out["by_cameras"].items():
        on, off = row["online"], row["offline"]
        print(f"{c}: RT x{on['realtime_factor']:.2f} (x{on['realtime_factor_with_smpl']:.2f} with SMPL), "
              f"live p50 {on['p50_ms']:.1f} / p99 {on['p99_ms']:.1f} ms (as fast as possible: "
              f"{on['asap_p50_ms']:.1f} / {on['asap_p99_ms']:.1f}), "
              f"peak {on['peak_tree_pss_mb']:.0f} MB over {on['processes']:.0f} processes (PSS; "
              f"this process's RSS {on['peak_rss_mb']:.0f}) | MPJPE PS lag-end {on['mpjpe_ps_mm']:.1f} / newest "
              f"{on['mpjpe_ps_newest_mm']:.1f} vs offline {off['mpjpe_ps_mm']:.1f} mm | ATE {on['cam_ate_cm']:.1f} "
              f"vs {off['cam_ate_cm']:.1f} cm")
    _write(out, args.json)
    return 0
