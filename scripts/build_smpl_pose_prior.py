#!/usr/bin/env python
"""Build ``freecap_graph/body/assets/smpl_pose_prior.npz``: a Gaussian pose prior.

The prior is one Gaussian per local SMPL-24 rotation (joints 1..23, axis-angle, radians),
fitted to the procedural motions of ``freecap_graph.body.procedural`` (every kind, seeds
``0..seeds-1``, random shapes). It is frame independent (local rotations only), so it serves
any SMPL-tree body model; ``freecap_graph.body.fit`` floors its standard deviations
(``prior_min_sigma_deg``) because the procedural clips never move some joints (hands, feet
twist), where the raw variance is ~0.

The benchmark (``freecap_graph.bench.smpl``) uses seeds >= 1000, so it never sees these.

    .venv/bin/python scripts/build_smpl_pose_prior.py [--seeds 12] [--out PATH]
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from freecap_graph.body.model import load_body_model
from freecap_graph.body.pose_prior import POSE_PRIOR_PATH
from freecap_graph.body.procedural import PROCEDURAL_KINDS, procedural_motion
from freecap_graph.io.atomic import atomic_savez

logger = logging.getLogger("build_smpl_pose_prior")


def build(seeds: int, duration_s: float, fps: float) -> dict[str, np.ndarray]:
    model = load_body_model("anny24")
    rng = np.random.default_rng(12345)
    thetas = []
    for kind in PROCEDURAL_KINDS:
        for seed in range(seeds):
            beta = np.clip(rng.normal(size=10), -2.5, 2.5)
            speed = float(rng.uniform(0.8, 1.2))
            m = procedural_motion(kind, duration_s, fps, seed, speed, model=model, beta=beta)
            thetas.append(m.theta[:, 1:])
    th = np.concatenate(thetas, axis=0)  # (N, 23, 3)
    mean = th.mean(axis=0)
    d = th - mean
    cov = np.einsum("nja,njb->jab", d, d) / max(len(th) - 1, 1)
    src = (f"procedural motions {','.join(PROCEDURAL_KINDS)}; seeds 0..{seeds - 1}; "
           f"{duration_s:g} s at {fps:g} fps; beta ~ N(0, I) clipped to +-2.5; "
           f"speed_scale U(0.8, 1.2); scripts/build_smpl_pose_prior.py")
    return {"mean": mean, "cov": cov, "num_frames": np.array(len(th)),
            "joint_convention": np.array("smpl24"), "source": np.array(src)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--duration-s", type=float, default=8.0)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--out", type=Path, default=POSE_PRIOR_PATH)
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    data = build(a.seeds, a.duration_s, a.fps)
    atomic_savez(a.out, **data)
    sig = np.sqrt(np.linalg.eigvalsh(data["cov"]))
    logger.info("wrote %s from %d frames; per-joint largest sigma (deg): %s", a.out,
                int(data["num_frames"]), np.round(np.rad2deg(sig[:, -1]), 1).tolist())


if __name__ == "__main__":
    main()
