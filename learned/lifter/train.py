"""Train the camera-side lifter on simulated moving-camera views (CPU, one thread).

    python -m learned.lifter.train --out learned/checkpoints/lifter_anny24.safetensors

Data: ``learned.lifter.data.make_dataset`` (``--scenes`` simulated scenes of
``--duration-s`` with 3-5 moving cameras and no LiDAR, seeds from 200000, cached under
``--cache``; ``--cmu DIR`` also gives every fourth scene's people the BVH clips of DIR).
The last ``--val-scenes`` scenes are held out for the validation figure in the checkpoint
metadata.

Poses: in three scenes of four every joint is turned by smooth random offsets
(``--perturb-sigma-rad``, AR(1) with 1 s correlation) so that training poses are not just
the procedural motion kinds.

Windows: ``--window`` consecutive frames of one run (shorter runs are padded with hidden
frames, which carry no loss). Augmentation: 5 % of the visible keypoints hidden at random,
1 % of the box size of extra jitter.

Loss: ``L_joint + 0.5 L_rot`` with L_joint the mean joint distance (metres) of the
mean-shape skeleton posed by the predicted and the true local rotations (the J Err PS of
the benchmark) and L_rot the mean squared difference of the 23 rotation matrices.

Deterministic for a given ``--seed`` and settings on one thread.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from freecap_graph.body.model import load_body_model
from freecap_graph.core.rotations import axis_angle_to_matrix
from learned.lifter.checkpoint import save_checkpoint
from learned.lifter.data import DEFAULT_CACHE_DIR, GenConfig, LifterSet, make_dataset
from learned.lifter.net import LifterNet, NetConfig, fk_joints
from learned.training import Progress, fit, start_run

logger = logging.getLogger("learned.lifter.train")

ROT_WEIGHT = 0.5


class WindowSampler:
    """Random training windows of the runs in ``runs`` (numpy generator)."""

    def __init__(self, ds: LifterSet, runs: np.ndarray, window: int, rng: np.random.Generator,
                 augment: bool = True) -> None:
        self.ds, self.runs, self.W, self.rng, self.augment = ds, runs, window, rng, augment
        lens = ds.run_len[runs].astype(float)
        self.p = lens / lens.sum()
        self.R = axis_angle_to_matrix(ds.body_pose.astype(np.float64)).astype(np.float32)

    def batch(self, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(x (n, W, 51), R (n, W, 23, 3, 3), valid (n, W))."""
        W = self.W
        x = np.zeros((n, W, self.ds.features.shape[1]), np.float32)
        R = np.tile(np.eye(3, dtype=np.float32), (n, W, 23, 1, 1))
        v = np.zeros((n, W), bool)
        for i, r in enumerate(self.rng.choice(self.runs, n, p=self.p)):
            a, L = int(self.ds.run_start[r]), int(self.ds.run_len[r])
            off = int(self.rng.integers(0, L - W + 1)) if L > W else 0
            m = min(W, L)
            pad = int(self.rng.integers(0, W - m + 1)) if L < W else 0
            s = slice(a + off, a + off + m)
            x[i, pad:pad + m] = self.ds.features[s]
            R[i, pad:pad + m] = self.R[s]
            v[i, pad:pad + m] = self.ds.valid[s]
            if L < W:  # replicate the run's ends, as the network's padding does
                x[i, :pad], x[i, pad + m:] = x[i, pad], x[i, pad + m - 1]
        if self.augment:
            hide = (self.rng.random(x.shape[:2] + (17,)) < 0.05)
            xk = x.reshape(n, W, 17, 3)
            xk[hide] = 0.0
            seen = xk[..., 2] > 0
            xk[..., :2] += np.where(seen[..., None],
                                    self.rng.normal(0, 0.01, xk[..., :2].shape), 0.0)
        return torch.from_numpy(x), torch.from_numpy(R), torch.from_numpy(v)


def losses(net: LifterNet, batch, rest: torch.Tensor, parents: torch.Tensor) -> dict:
    x, R, v = batch
    P = net(x)
    vm = v.float()
    n = vm.sum().clamp(min=1.0)
    jp, jt = fk_joints(P, rest, parents), fk_joints(R, rest, parents)
    joint = ((jp - jt).norm(dim=-1).mean(-1) * vm).sum() / n
    rot = (((P - R) ** 2).sum((-1, -2)).mean(-1) * vm).sum() / n
    return {"joint": joint, "rot": rot, "total": joint + ROT_WEIGHT * rot}


def evaluate(net: LifterNet, sampler: WindowSampler, rest, parents, batches: int = 20) -> dict:
    net.eval()
    acc = {"joint": 0.0, "rot": 0.0}
    with torch.no_grad():
        for _ in range(batches):
            out = losses(net, sampler.batch(64), rest, parents)
            for k in acc:
                acc[k] += float(out[k]) / batches
    net.train()
    return acc


def train(args) -> dict:
    start_run(args.seed)
    t_start = time.perf_counter()
    gen = GenConfig(scenes=args.scenes, duration_s=args.duration_s, cmu_dir=args.cmu,
                    perturb_sigma_rad=args.perturb_sigma_rad)
    ds = make_dataset(gen, None if args.no_cache else Path(args.cache))
    sim_s = ds.info.get("sim_s", 0.0)
    model = load_body_model("anny24")
    rest = torch.tensor(model.rest_joints(np.zeros(model.num_betas)), dtype=torch.float32)
    parents = torch.tensor(model.parents)
    val_scene = ds.run_scene >= args.scenes - args.val_scenes
    rng = np.random.default_rng(args.seed)
    tr = WindowSampler(ds, np.flatnonzero(~val_scene), args.window, rng)
    va = WindowSampler(ds, np.flatnonzero(val_scene), args.window,
                       np.random.default_rng(args.seed + 1), augment=False)
    net = LifterNet(NetConfig(hidden=args.hidden))
    # the (projected) mean rotation of the training frames as the starting output
    Rm = torch.from_numpy(tr.R[ds.valid].mean(0))
    U, _, Vt = torch.linalg.svd(Rm)
    net.set_mean_pose(U @ Vt)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    # warm-up over 200 steps, cosine to 0 (computed as pi * s / steps, unlike
    # training.warmup_cosine: the shipped lifter was trained with this arithmetic)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / 200) * 0.5 * (1 + math.cos(math.pi * s / args.steps)))
    t0 = time.perf_counter()
    hist = []

    def step_loss() -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        out = losses(net, tr.batch(args.batch), rest, parents)
        return out["total"], out

    def on_log(p: Progress) -> None:
        val = evaluate(net, va, rest, parents)
        train_joint_mm = 1000 * p.parts["joint"].item()
        hist.append({"step": p.step, "train_joint_mm": train_joint_mm,
                     "val_joint_mm": 1000 * val["joint"], "val_rot": val["rot"]})
        logger.info("step %d/%d: train joint %.1f mm, val joint %.1f mm, val rot %.3f "
                    "(%.0f s)", p.step, p.steps, train_joint_mm, 1000 * val["joint"],
                    val["rot"], time.perf_counter() - t0)

    fit(net, opt, sched, args.steps, step_loss, args.log_every, on_log)
    training = {"command": " ".join(["python -m learned.lifter.train"] + sys.argv[1:]),
                "gen": ds.info.get("gen"), "runs": len(ds.run_len),
                "frames": int(ds.info.get("frames", 0)), "seed": args.seed,
                "steps": args.steps, "batch": args.batch, "window": args.window,
                "lr": args.lr, "train_s": round(time.perf_counter() - t0, 1),
                "sim_s": sim_s, "wall_s": round(time.perf_counter() - t_start, 1),
                "history": hist}
    save_checkpoint(args.out, net, model, training, window=args.window)
    logger.info("wrote %s (val joint %.1f mm)", args.out, hist[-1]["val_joint_mm"])
    return training


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="learned/checkpoints/lifter_anny24.safetensors")
    p.add_argument("--scenes", type=int, default=24)
    p.add_argument("--duration-s", type=float, default=30.0)
    p.add_argument("--val-scenes", type=int, default=2)
    p.add_argument("--cmu", default=None, help="folder of CMU .bvh clips (optional)")
    p.add_argument("--perturb-sigma-rad", type=float, default=0.15,
                   help="smooth random joint-rotation offsets in 3 of 4 scenes (0: off)")
    p.add_argument("--cache", default=str(DEFAULT_CACHE_DIR))
    p.add_argument("--no-cache", action="store_true")
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--window", type=int, default=81)
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--log-every", type=int, default=500)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    train(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
