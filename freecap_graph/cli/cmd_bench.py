"""``freecap bench <component>``: benchmarks on simulated data.

    freecap bench pcm --scene humanm3_like --persons 10 --seeds 0-19 --json OUT.json
                      [--frames F] [--cameras C] [--params pcm.yaml] [--variants P&T P&T&K]
                      [--scenarios] [--scenario-seeds 0-4]

``bench`` holds one sub-command per component; a component adds itself with a
``_register_<name>(bench_sub)`` function in this module (``bench pcm`` below).
"""

from __future__ import annotations

import logging
import math

from freecap_graph.bench.common import parse_seeds
from freecap_graph.io.jsonio import write_json

logger = logging.getLogger(__name__)




def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks on simulated data")
    bench_sub = p.add_subparsers(dest="bench_command", metavar="COMPONENT")
    bench_sub.required = True
    _register_pcm(bench_sub)
    from freecap_graph.cli import bench_graph

    bench_graph.register_graph(bench_sub)
    bench_graph.register_online(bench_sub)
    bench_graph.register_offline_time(bench_sub)
    from freecap_graph.bench.faults import register_bench_faults
    from freecap_graph.bench.recording import register_bench_recording
    from freecap_graph.bench.smpl import register_bench_smpl

    register_bench_smpl(bench_sub)
    register_bench_recording(bench_sub)
    register_bench_faults(bench_sub)
    # bench.batch imports the graph (gtsam) at module level: an environment without it
    # (e.g. a detector-only venv) still starts, and `bench batch` says what is missing.
    try:
        from freecap_graph.bench.batch import register_bench_batch
    except ModuleNotFoundError as e:
        from freecap_graph.cli.main import add_unavailable, is_third_party_missing

        if not is_third_party_missing(e):
            raise
        add_unavailable(bench_sub, "batch", e.name)
    else:
        register_bench_batch(bench_sub)


def _register_pcm(bench_sub) -> None:
    from freecap_graph.matching.variants import VARIANTS

    p = bench_sub.add_parser("pcm", help="cross-sensor matching: the six ablation variants, "
                                         "camera poses, stress scenarios")
    p.add_argument("--scene", default="humanm3_like", help="simulator preset or scene YAML")
    p.add_argument("--persons", type=int, default=10)
    p.add_argument("--seeds", default="0-19", help="e.g. 0-19 or 0,3,7")
    p.add_argument("--frames", type=int, help="override lidar.frames (sweeps)")
    p.add_argument("--cameras", type=int, help="override cameras.count")
    p.add_argument("--params", help="PCM parameters YAML (default configs/matching/pcm.yaml)")
    p.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    p.add_argument("--scenarios", action="store_true",
                   help="also 2-12 people and the stress scenarios (P&T, P&T&K)")
    p.add_argument("--scenario-seeds", default="0-4")
    p.add_argument("--json", help="write the results here")
    p.set_defaults(func=run_pcm_cmd)




def _fmt(x: float, scale: float = 1.0, nd: int = 1) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else \
        f"{x * scale:.{nd}f}"


def run_pcm_cmd(args) -> int:
    from tqdm import tqdm

    from freecap_graph.bench.pcm import run_pcm_benchmark, run_pcm_scenarios
    from freecap_graph.matching.params import DEFAULT_CONFIG, load_pcm_params

    params = load_pcm_params(args.params or DEFAULT_CONFIG)
    seeds = parse_seeds(args.seeds)
    bar = tqdm(total=len(seeds), desc="bench pcm", unit="seed")
    result = run_pcm_benchmark(args.scene, args.persons, seeds, params=params,
                               variants=args.variants, frames=args.frames,
                               cameras=args.cameras,
                               progress=lambda done, total: bar.update(1))
    bar.close()

    def write():
        if args.json:
            write_json(args.json, result)
            logger.info("wrote %s", args.json)

    if args.scenarios:
        write()                       # the main figures survive a long scenario run
        result["scenarios"] = run_pcm_scenarios(
            args.scene, args.persons, parse_seeds(args.scenario_seeds), params=params,
            frames=args.frames, cameras=args.cameras)
    print(f"{'variant':8s} {'accuracy %':>10s} {'pairs %':>8s} {'FPS':>9s}")
    for name, v in result["variants"].items():
        print(f"{name:8s} {_fmt(v['accuracy'], 100, 2):>10s} {_fmt(v['pair_accuracy'], 100, 2):>8s}"
              f" {_fmt(v['fps'], 1, 1):>9s}")
    if "camera_pose" in result:
        cp = result["camera_pose"]
        print(f"camera pose (P&T&K, valid {_fmt(cp['valid_frac'], 100)}% of frames): "
              f"rotation {_fmt(cp['rot_deg_median'], 1, 2)} deg, translation "
              f"{_fmt(cp['trans_cm_median'], 1, 1)} cm (medians)")
    if "scenarios" in result:
        sc = result["scenarios"]
        rows = [(f"{n} people", r) for n, r in sc["persons"].items()] + \
            list(sc["scenarios"].items())
        print(f"{'scenario':24s} " + " ".join(f"{v + ' %':>10s}" for v in rows[0][1]["variants"]))
        for name, r in rows:
            print(f"{name:24s} " + " ".join(f"{_fmt(v['accuracy'], 100, 2):>10s}"
                                            for v in r["variants"].values()))
    write()
    return 0
