"""Train the LiDAR pose network on simulated sessions (CPU, one thread, reproducible).

    python -m learned.lidar_pose.train --out learned/checkpoints/lidar_pose_anny24.safetensors

Data: ``learned.lidar_pose.data.make_dataset`` (``--sessions`` simulated sessions without
cameras, training seeds from 100000, cached under ``--cache``; ``--cmu DIR`` also gives
every fourth session's people the BVH clips of DIR). The last ``--val-sessions`` sessions
are held out for the validation figure in the checkpoint metadata.

Windows: ``--window`` consecutive sweeps of one person; frames with fewer than
``MIN_POINTS`` points are absent (masked). Optional augmentation (``--mirror-prob``, off by
default): mirror a window (world y -> -y; left and right joints swap and local rotations
become ``S R S`` of the mirror joint, S the body's sagittal reflection; the anny24 rest
skeleton is symmetric to 3 mm). With 0.5 it made ``scripts/bench_lidar_pose.py`` much
worse (J Err PS 125 mm instead of 69 mm on the same data), presumably because the procedural motions are
not mirror symmetric (waving is right-handed), so that the net can no longer lean on which
side moves to tell left from right. Per frame: a fresh
random resampling of the points, with probability 0.3 a random thinning to 40-100 % of
them (at least ``MIN_POINTS``), 3 mm jitter, and 5 % of the frames dropped. The centroid
and targets follow the thinned points.

Loss: ``L_rel + L_root + 0.5 L_rot + 0.1 L_sigma`` with L_rel the mean joint distance of
the root-relative joints (J Err PS, metres), L_root the distance of the predicted pelvis,
L_rot the mean squared difference of the 23 local rotation matrices and L_sigma a Laplace
negative log-likelihood of the (detached) world joint errors under the predicted sigma.

The run is deterministic for a given ``--seed`` and settings on one thread (it sets
``torch.set_num_threads(1)``); the defaults took 26 minutes on a shared 2-core machine
(4.5 of them simulating).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch

from freecap_graph.body.model import load_body_model
from freecap_graph.core.rotations import axis_angle_to_matrix
from freecap_graph.core.skeleton import SMPL24
from learned.lidar_pose.checkpoint import DEFAULT_SIGMA_REF_M, save_checkpoint
from learned.lidar_pose.data import (
    DEFAULT_CACHE_DIR,
    MIN_POINTS,
    GenConfig,
    TrainingSet,
    make_dataset,
    resample_indices,
    view_frame_points,
)
from learned.lidar_pose.net import LidarPoseNet, NetConfig, Outputs, WindowInputs
from learned.training import Progress, fit, start_run, warmup_cosine

logger = logging.getLogger("learned.lidar_pose.train")

LOSS_WEIGHTS = {"rel": 1.0, "root": 1.0, "rot": 0.5, "sigma": 0.1}
_FLIP_Y = np.array([1.0, -1.0, 1.0])
# S R S with S = diag(-1, 1, 1) (the body's sagittal mirror) flips these matrix entries
_S_CONJ = np.array([[1.0, -1.0, -1.0], [-1.0, 1.0, 1.0], [-1.0, 1.0, 1.0]], np.float32)


class WindowSampler:
    """Random training windows (all randomness from one numpy generator)."""

    def __init__(self, ds: TrainingSet, tracks: np.ndarray, window: int, num_points: int,
                 rng: np.random.Generator, augment: bool = True, mirror_prob: float = 0.0
                 ) -> None:
        self.ds = ds
        self.mirror_prob = mirror_prob
        self.T = window
        self.N = num_points
        self.rng = rng
        self.augment = augment
        c = ds.clouds
        F = c.count.shape[1]
        present = c.count >= MIN_POINTS
        # window starts with at least one present frame, per track
        csum = np.concatenate([np.zeros((len(present), 1), int), np.cumsum(present, 1)], 1)
        nstart = F - window + 1
        ok = (csum[:, window:window + nstart] - csum[:, :nstart]) > 0
        ok[~np.isin(np.arange(len(present)), tracks)] = False
        self.starts = np.argwhere(ok)                                           # (S, 2)
        self.R = axis_angle_to_matrix(ds.body_pose.reshape(-1, 3)).reshape(
            *ds.body_pose.shape[:3], 3, 3).astype(np.float32)
        perm = np.arange(24)
        for a, b in SMPL24.flip_pairs:
            perm[a], perm[b] = b, a
        self.perm = perm

    def sample(self, B: int) -> tuple[WindowInputs, dict[str, torch.Tensor]]:
        T, N, rng, c = self.T, self.N, self.rng, self.ds.clouds
        pick = self.starts[rng.integers(0, len(self.starts), B)]
        pts = np.zeros((B, T, N, 3), np.float32)
        cen = np.zeros((B, T, 3))
        npts = np.zeros((B, T))
        pres = np.zeros((B, T), bool)
        joints = np.zeros((B, T, 24, 3))
        mirror = rng.random(B) < (self.mirror_prob if self.augment else 0.0)
        for b, (k, f0) in enumerate(pick):
            for t in range(T):
                f = f0 + t
                n = int(c.count[k, f])
                if n < MIN_POINTS or (self.augment and rng.random() < 0.05):
                    continue
                p = c.points(k, f).astype(np.float64)
                if mirror[b]:
                    p = p * _FLIP_Y
                if self.augment and n > 2 * MIN_POINTS and rng.random() < 0.3:
                    m = max(MIN_POINTS, int(n * rng.uniform(0.4, 1.0)))
                    p = p[rng.choice(n, m, replace=False)]
                if self.augment:
                    p = p + rng.normal(0.0, 0.003, p.shape)
                cf = p.mean(axis=0)
                pts[b, t] = view_frame_points(p[resample_indices(len(p), N, rng)], cf)
                cen[b, t], npts[b, t], pres[b, t] = cf, len(p), True
                joints[b, t] = view_frame_points(self._joints(k, f, mirror[b]), cf)
            if not pres[b].any():  # all dropped: keep the first present frame
                f = f0 + int(np.argmax(c.count[k, f0:f0 + T] >= MIN_POINTS))
                p = c.points(k, f).astype(np.float64) * (_FLIP_Y if mirror[b] else 1.0)
                cf = p.mean(axis=0)
                t = f - f0
                pts[b, t] = view_frame_points(p[resample_indices(len(p), N, rng)], cf)
                cen[b, t], npts[b, t], pres[b, t] = cf, len(p), True
                joints[b, t] = view_frame_points(self._joints(k, f, mirror[b]), cf)
        frames = pick[:, 1:2] + np.arange(T)[None]
        rot = self.R[pick[:, 0:1], frames]                                     # (B,T,23,3,3)
        if mirror.any():  # local rotations of the mirrored body: S R_mirror(j) S
            body = self.perm[1:] - 1
            rot[mirror] = rot[mirror][:, :, body] * _S_CONJ
        inp = WindowInputs(torch.as_tensor(pts), torch.as_tensor(cen, dtype=torch.float32),
                           torch.as_tensor(npts, dtype=torch.float32), torch.as_tensor(pres))
        tgt = {"joints": torch.as_tensor(joints, dtype=torch.float32),
               "rot": torch.as_tensor(np.nan_to_num(rot))}
        return inp, tgt


    def _joints(self, k: int, f: int, mirror: bool) -> np.ndarray:
        j = self.ds.joints_w[k, f].astype(np.float64)
        return (j * _FLIP_Y)[self.perm] if mirror else j


def compute_loss(out: Outputs, inp: WindowInputs, tgt: dict[str, torch.Tensor]
                 ) -> tuple[torch.Tensor, dict[str, float]]:
    m = inp.present
    gj = tgt["joints"][m]                                                      # (M, 24, 3)
    root = out.root[m]
    rel = out.rel[m]
    g_root = gj[:, 0]
    g_rel = gj[:, 1:] - g_root[:, None]
    e_rel = torch.linalg.norm(rel - g_rel, dim=-1)                             # (M, 23)
    e_root = torch.linalg.norm(root - g_root, dim=-1)
    joints = torch.cat([root[:, None], root[:, None] + rel], dim=1)
    e_world = torch.linalg.norm(joints - gj, dim=-1).detach()                  # (M, 24)
    ls = out.log_sigma[m]
    terms = {
        "rel": e_rel.mean(),
        "root": e_root.mean(),
        "rot": torch.mean((out.rot[m] - tgt["rot"][m]) ** 2) * 9.0,
        "sigma": torch.mean(ls + e_world / torch.exp(ls)),
    }
    loss = sum(LOSS_WEIGHTS[k] * v for k, v in terms.items())
    parts = {k: float(v.detach()) for k, v in terms.items()}
    parts["ps_mm"] = 1000.0 * float(e_rel.detach().sum(1).mean()) / 24.0
    return loss, parts


def mean_pose(sampler: WindowSampler, batches: int = 8) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean root-relative joints (23, 3) and root offset (3,) in the view frame."""
    rel, root = [], []
    for _ in range(batches):
        inp, tgt = sampler.sample(64)
        gj = tgt["joints"][inp.present]
        root.append(gj[:, 0])
        rel.append(gj[:, 1:] - gj[:, :1])
    return torch.cat(rel).mean(0), torch.cat(root).mean(0)


def train(out: Path, gen: GenConfig, cfg: NetConfig, steps: int, batch: int, seed: int,
          lr: float, val_sessions: int, cache: Path | None, log_every: int,
          mirror_prob: float = 0.0) -> dict:
    start_run(seed)
    t_start = time.perf_counter()
    model = load_body_model("anny24")
    ds = make_dataset(gen, cache)
    t_data = time.perf_counter() - t_start
    n_sess = int(ds.session.max()) + 1
    val_mask = ds.session >= n_sess - val_sessions
    train_tracks = np.flatnonzero(~val_mask)
    val_tracks = np.flatnonzero(val_mask)
    rng = np.random.default_rng(seed)
    sampler = WindowSampler(ds, train_tracks, cfg.window, cfg.num_points, rng,
                            mirror_prob=mirror_prob)
    val = WindowSampler(ds, val_tracks, cfg.window, cfg.num_points,
                        np.random.default_rng(seed + 7), augment=False)
    val_batches = [val.sample(64) for _ in range(4)]
    logger.info("data: %d train tracks, %d val tracks, %d windows (%.0f s)",
                len(train_tracks), len(val_tracks), len(sampler.starts), t_data)
    net = LidarPoseNet(cfg)
    rel0, root0 = mean_pose(sampler)
    net.set_mean_pose(rel0, root0)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = warmup_cosine(opt, steps, max(1, steps // 20), floor=0.03)

    def step_loss() -> tuple[torch.Tensor, dict[str, float]]:
        inp, tgt = sampler.sample(batch)
        return compute_loss(net(inp), inp, tgt)

    def on_log(p: Progress) -> None:
        logger.info("step %d/%d  loss %.4f  ps %.1f mm  root %.1f mm  rot %.4f  (%.0f s)",
                    p.step, p.steps, float(p.loss.detach()), p.running["ps_mm"],
                    1000 * p.running["root"], p.running["rot"], time.perf_counter() - t_start)

    fit(net, opt, sched, steps, step_loss, log_every, on_log, running_rate=0.05)
    net.eval()
    vals: dict[str, list[float]] = {}
    with torch.no_grad():
        for inp, tgt in val_batches:
            _, vp = compute_loss(net(inp), inp, tgt)
            for k, v in vp.items():
                vals.setdefault(k, []).append(v)
    vparts = {k: round(float(np.mean(v)), 5) for k, v in vals.items()}
    wall = time.perf_counter() - t_start
    info = {
        "command": "python -m learned.lidar_pose.train " + " ".join(sys.argv[1:]),
        "seed": seed, "steps": steps, "batch": batch, "lr": lr, "mirror_prob": mirror_prob,
        "train_sessions": f"seeds {gen.seed_base}..{gen.seed_base + n_sess - val_sessions - 1}",
        "val_sessions": f"seeds {gen.seed_base + n_sess - val_sessions}.."
                        f"{gen.seed_base + n_sess - 1}",
        "data": ds.info, "loss_weights": LOSS_WEIGHTS, "wall_s": round(wall, 1),
        "data_s": round(t_data, 1), "val": vparts, "torch": torch.__version__,
    }
    save_checkpoint(out, net, model, info, rate_hz=10.0, min_points=MIN_POINTS,
                    sigma_ref_m=DEFAULT_SIGMA_REF_M)
    logger.info("wrote %s (%.0f kB) in %.0f s; val J Err PS %.1f mm, root %.1f mm",
                out, out.stat().st_size / 1024, wall, vparts["ps_mm"], 1000 * vparts["root"])
    return info


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Train the LiDAR pose net (learned.lidar_pose).")
    ap.add_argument("--out", type=Path, required=True, help="checkpoint path (.safetensors)")
    ap.add_argument("--sessions", type=int, default=26, help="simulated training sessions")
    ap.add_argument("--frames", type=int, default=120, help="sweeps per session")
    ap.add_argument("--val-sessions", type=int, default=2)
    ap.add_argument("--cmu", default="", help="folder of BVH clips for every 4th session")
    ap.add_argument("--cache", default=str(DEFAULT_CACHE_DIR),
                    help="cache folder for the simulated data ('' disables)")
    ap.add_argument("--steps", type=int, default=1300)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--window", type=int, default=16)
    ap.add_argument("--num-points", type=int, default=256)
    ap.add_argument("--point-dims", default="32,64,128")
    ap.add_argument("--d-model", type=int, default=128)
    ap.add_argument("--layers", type=int, default=3)
    ap.add_argument("--mirror-prob", type=float, default=0.0,
                    help="share of mirrored training windows")
    ap.add_argument("--log-every", type=int, default=50)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    gen = GenConfig(sessions=a.sessions, frames=a.frames, cmu_dir=a.cmu)
    cfg = NetConfig(window=a.window, num_points=a.num_points,
                    point_dims=tuple(int(x) for x in a.point_dims.split(",")),
                    d_model=a.d_model, num_layers=a.layers)
    cache = Path(a.cache) if a.cache else None
    train(a.out, gen, cfg, a.steps, a.batch, a.seed, a.lr, a.val_sessions, cache,
          a.log_every, a.mirror_prob)
    return 0


if __name__ == "__main__":
    sys.exit(main())
