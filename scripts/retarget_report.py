#!/usr/bin/env python
"""Retarget BVH clips onto the body model and report the joint error and the time taken.

Usage::

    .venv/bin/python scripts/retarget_report.py ../shared/data/cmu_bvh/*.bvh \
        [--out report.json] [--unit-m 0.056444] [--model anny24]

Each clip is retargeted three ways: the defaults (mean shape beta = 0, root path scaled by
the leg-length ratio), beta fitted to the BVH bone lengths, and the root path scaled by the
height ratio instead. Each run gives the body scale, the mean joint error (mm; BVH scaled to
the body, both aligned at their hip-joint midpoint, pelvis excluded), the error per matched
SMPL joint (mm), the mean bone-direction error (deg) and the wall time of ``retarget_bvh``
(BVH parsing included; the model is loaded once, before timing). JSON goes to stdout, or to
``--out`` (atomically).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from freecap_graph.body.model import load_body_model
from freecap_graph.body.retarget import retarget_bvh
from freecap_graph.core.skeleton import SMPL24
from freecap_graph.io.atomic import atomic_write_text
from freecap_graph.io.errors import InputError

logger = logging.getLogger("retarget_report")


VARIANTS = {"default": {}, "fitted_beta": {"fit_beta": True},
            "height_scale": {"scale_by": "height"}}


def run_report(path: Path, model, unit_m: float | None, **options) -> tuple[dict, object]:
    t0 = time.perf_counter()
    res = retarget_bvh(path, model=model, unit_m=unit_m, **options)
    elapsed_s = time.perf_counter() - t0
    per_joint = {n: round(1000 * float(e), 2)
                 for n, e in zip(SMPL24.joint_names, res.per_joint_error_m)
                 if np.isfinite(e) and n != "pelvis"}
    return {
        "beta": [round(float(b), 3) for b in res.motion.beta_or_zeros()],
        "body_scale": round(res.body_scale, 4),
        "ground_offset_m": round(res.ground_offset_m, 4),
        "mean_joint_error_mm": round(1000 * res.joint_error_m, 2),
        "bone_angle_error_deg": round(res.bone_angle_error_deg, 3),
        "max_joint_error_mm": max(per_joint.values()),
        "per_joint_error_mm": per_joint,
        "retarget_s": round(elapsed_s, 3),
        "ms_per_frame": round(1000 * elapsed_s / res.motion.num_frames, 3),
    }, res


def clip_report(path: Path, model, unit_m: float | None) -> dict:
    runs = {name: run_report(path, model, unit_m, **opts) for name, opts in VARIANTS.items()}
    res = runs["default"][1]
    return {
        "clip": path.name,
        "frames": res.motion.num_frames,
        "fps": round(res.motion.fps, 4),
        "unit_m": res.unit_m,
        "source_joints": {n: s for n, s in zip(SMPL24.joint_names, res.source_joints)},
        **{name: report for name, (report, _) in runs.items()},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bvh", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, help="write the JSON here instead of stdout")
    ap.add_argument("--unit-m", type=float, default=None,
                    help="metres per BVH unit (detected if omitted)")
    ap.add_argument("--model", default="anny24")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    model = load_body_model(args.model)
    clips = []
    for path in args.bvh:
        try:
            clips.append(clip_report(path, model, args.unit_m))
        except InputError as e:
            logger.error("%s", e)
            return 2
        c = clips[-1]
        logger.info("%s: %d frames, mean joint error %s mm, %.2f s", c["clip"], c["frames"],
                    ", ".join(f"{v}: {c[v]['mean_joint_error_mm']:.1f}" for v in VARIANTS),
                    c["default"]["retarget_s"])
    report = {"model": args.model, "clips": clips}
    for key in VARIANTS:
        report[f"{key}_mean_joint_error_mm"] = round(
            float(np.mean([c[key]["mean_joint_error_mm"] for c in clips])), 2)
    text = json.dumps(report, indent=2) + "\n"
    if args.out:
        atomic_write_text(args.out, text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
