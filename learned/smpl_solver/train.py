"""Train the SMPL regressor on procedural motions (CPU, one thread, reproducible).

    python -m learned.smpl_solver.train --out learned/checkpoints/smpl_solver_anny24.safetensors

Data: ``learned.smpl_solver.data`` (procedural clips of every kind, training seeds
``0..--seeds-1``, random headings, small tilts, 3-15 m from the LiDAR). Windows of
``--window`` frames are drawn at 30, 15 or 10 fps (stride 1-3 on 30 fps clips), and each
window is re-posed with a fresh shape ``beta ~ N(0, I)`` (clipped to +-2.5) from the clip's
rotations and pelvis path (``WindowSampler``).

Augmentation: joint noise correlated in time, AR(1) per window with a per-axis sigma drawn
from U(0, 45 mm) (so ~30 mm is well inside the range) and a coefficient from U(0, 0.9) per
frame at the window's rate; 1 % of joints get an extra N(0, 0.15 m) outlier. Half of the
windows see a LiDAR-like centroid (incidence-weighted sensor-facing vertices, 2 cm offset
+ 1 cm jitter), the other half the centroid of the noisy joints.

Loss (FreeCap): ``1 MSE(beta) + 0.2 MSE(R) + 10 MSE(joints) + 1 MSE(vertices)``, with R the
24 rotation matrices (root in the world), joints and a subset of ``--vertices`` vertices
posed with the predicted rotations, shape and translation, in metres.

The run is deterministic for a given ``--seed`` and ``--steps`` on one thread (it sets
``torch.set_num_threads(1)``); the defaults take about 7 minutes on a shared 2-core machine.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch

from freecap_graph.body.model import BodyModel, load_body_model
from learned.body_torch import TorchBodyModel
from learned.smpl_solver.checkpoint import save_checkpoint
from learned.smpl_solver.data import SENSOR_W, ClipSet, make_clips, vertex_normals, vertex_subset
from learned.smpl_solver.net import NetConfig, SmplRegressorNet, canonicalise, to_world
from learned.training import Progress, fit, start_run, warmup_cosine

logger = logging.getLogger("learned.smpl_solver.train")

LOSS_WEIGHTS = {"beta": 1.0, "theta": 0.2, "joints": 10.0, "vertices": 1.0}


class MatrixFK(torch.nn.Module):
    """Forward kinematics and subset LBS from rotation *matrices* (the net's output).

    Same math as ``TorchBodyModel.forward`` (which takes axis-angle); the buffers are taken
    from it.
    """

    def __init__(self, body: TorchBodyModel, vertex_idx: np.ndarray,
                 normals_rest: np.ndarray | None = None) -> None:
        super().__init__()
        self.parents = body.parents
        idx = torch.as_tensor(vertex_idx)
        n = np.zeros((len(vertex_idx), 3)) if normals_rest is None else normals_rest
        self.register_buffer("normals_rest", torch.as_tensor(n, dtype=torch.float32))
        self.register_buffer("joint_template", body.joint_template.float())
        self.register_buffer("joint_shapedirs", body.joint_shapedirs.float())
        self.register_buffer("v_template", body.v_template[idx].float())
        self.register_buffer("shapedirs", body.shapedirs[idx].float())
        self.register_buffer("weights", body.weights[idx].float())

    def forward(self, R: torch.Tensor, beta: torch.Tensor, trans: torch.Tensor,
                with_normals: bool = False):
        """R (N, 24, 3, 3), beta (N, 10), trans (N, 3) -> joints (N, 24, 3), verts (N, S, 3)
        (and unit normals (N, S, 3), the rest normals turned by the blended rotation)."""
        J_rest = self.joint_template + torch.einsum("jck,nk->njc", self.joint_shapedirs, beta)
        mm = torch.matmul
        mv = lambda a, v: (a @ v[..., None])[..., 0]
        Gs, ps = [R[:, 0]], [J_rest[:, 0]]
        for j in range(1, len(self.parents)):
            q = self.parents[j]
            Gs.append(mm(Gs[q], R[:, j]))
            ps.append(ps[q] + mv(Gs[q], J_rest[:, j] - J_rest[:, q]))
        G = torch.stack(Gs, 1)
        p = torch.stack(ps, 1)
        t = p - mv(G, J_rest)
        A = torch.cat([G.reshape(*G.shape[:2], 9), t], dim=-1)                  # (N, 24, 12)
        B = torch.matmul(self.weights, A)                                       # (N, S, 12)
        v_rest = self.v_template + torch.einsum("sck,nk->nsc", self.shapedirs, beta)
        Rb = B[..., :9].reshape(*B.shape[:2], 3, 3)
        verts = mv(Rb, v_rest) + B[..., 9:]
        if not with_normals:
            return p + trans[:, None], verts + trans[:, None]
        normals = torch.nn.functional.normalize(mv(Rb, self.normals_rest.expand_as(v_rest)),
                                                dim=-1)
        return p + trans[:, None], verts + trans[:, None], normals


class WindowSampler:
    """Random training windows with noise (all randomness from one generator).

    Every window gets a fresh shape ``beta ~ N(0, I)`` clipped to +-2.5: its joints and
    vertices are re-posed from the clip's rotations with the clip's pelvis path (so 96 clips
    give as many shapes as windows), and its LiDAR-like centroid is recomputed from them.
    """

    def __init__(self, clips: ClipSet, window: int, gen: torch.Generator,
                 fk: MatrixFK) -> None:
        self.c = clips
        self.T = window
        self.g = gen
        self.fk = fk
        self.t = {k: torch.as_tensor(getattr(clips, k)) for k in ("joints", "rot")}
        self.starts = torch.as_tensor(clips.starts)

    @torch.no_grad()
    def sample(self, B: int) -> dict[str, torch.Tensor]:
        T, g = self.T, self.g
        C = len(self.starts) - 1
        clip = torch.randint(0, C, (B,), generator=g)
        stride = torch.randint(1, 4, (B,), generator=g)
        s0, s1 = self.starts[clip], self.starts[clip + 1]
        span = (T - 1) * stride
        room = (s1 - s0 - span).clamp(min=1)
        first = s0 + (torch.rand(B, generator=g) * room).long()
        idx = first[:, None] + stride[:, None] * torch.arange(T)[None]
        idx = torch.minimum(idx, (s1 - 1)[:, None])
        rot = self.t["rot"][idx]                                               # (B,T,24,3,3)
        pelvis = self.t["joints"][idx][:, :, 0]                                 # (B, T, 3)
        beta = (torch.randn(B, 10, generator=g)).clamp(-2.5, 2.5)
        beta_f = beta[:, None].expand(B, T, 10).reshape(B * T, 10)
        j0 = self.fk.joint_template[0] + beta_f @ self.fk.joint_shapedirs[0].T
        joints, verts, normals = self.fk(rot.reshape(B * T, 24, 3, 3), beta_f,
                                         pelvis.reshape(B * T, 3) - j0, with_normals=True)
        out = {"rot": rot, "beta": beta, "joints": joints.reshape(B, T, 24, 3),
               "verts": verts.reshape(B, T, -1, 3)}
        # LiDAR-like centroid: incidence-weighted sensor-facing vertices (data.lidar_centroid)
        d = torch.nn.functional.normalize(torch.as_tensor(SENSOR_W, dtype=torch.float32)
                                          - verts, dim=-1)
        w = (normals * d).sum(-1).clamp(min=0.0)
        cen = (w[..., None] * verts).sum(1) / w.sum(1, keepdim=True).clamp(min=1e-9)
        out["centroid"] = cen.reshape(B, T, 3)
        # time-correlated joint noise (AR(1) per window)
        sigma = torch.rand(B, generator=g) * 0.045
        rho = torch.rand(B, generator=g) * 0.9
        eps = torch.randn(B, T, 24, 3, generator=g)
        e = torch.empty_like(eps)
        e[:, 0] = eps[:, 0]
        k = torch.sqrt(1 - rho ** 2)[:, None, None]
        for t in range(1, T):
            e[:, t] = rho[:, None, None] * e[:, t - 1] + k * eps[:, t]
        noise = e * sigma[:, None, None, None]
        outl = torch.rand(B, T, 24, 1, generator=g) < 0.01
        noise = noise + outl * torch.randn(B, T, 24, 3, generator=g) * 0.15
        out["joints_in"] = out["joints"] + noise
        has = (torch.rand(B, generator=g) < 0.5).float()[:, None].expand(B, T)
        cen_pts = out["centroid"] + torch.randn(B, 1, 3, generator=g) * 0.02 \
            + torch.randn(B, T, 3, generator=g) * 0.01
        cen_j = out["joints_in"].mean(dim=2)
        out["centroid_in"] = torch.where(has[..., None] > 0, cen_pts, cen_j)
        out["has_points"] = has
        return out


def compute_loss(net: SmplRegressorNet, fk: MatrixFK, batch: dict[str, torch.Tensor]
                 ) -> tuple[torch.Tensor, dict[str, float]]:
    can = canonicalise(batch["joints_in"], batch["centroid_in"], batch["has_points"])
    rot, off, beta = net(can)
    rot_w, pelvis_w = to_world(can, rot, off)
    B, T = rot_w.shape[:2]
    beta_f = beta[:, None].expand(B, T, -1).reshape(B * T, -1)
    j0 = fk.joint_template[0] + torch.einsum("ck,nk->nc", fk.joint_shapedirs[0], beta_f)
    trans = pelvis_w.reshape(B * T, 3) - j0
    joints, verts = fk(rot_w.reshape(B * T, 24, 3, 3), beta_f, trans)
    ref = batch["joints"][:, :, 0].mean(dim=1, keepdim=True)                  # (B, 1, 3)
    gt_j = (batch["joints"] - ref[:, :, None]).reshape(B * T, 24, 3)
    gt_v = (batch["verts"] - ref[:, :, None]).reshape(B * T, -1, 3)
    refn = ref.expand(B, T, 3).reshape(B * T, 1, 3)
    terms = {
        "beta": torch.mean((beta - batch["beta"]) ** 2),
        "theta": torch.mean((rot_w - batch["rot"]) ** 2),
        "joints": torch.mean((joints - refn - gt_j) ** 2),
        "vertices": torch.mean((verts - refn - gt_v) ** 2),
    }
    loss = sum(LOSS_WEIGHTS[k] * v for k, v in terms.items())
    with torch.no_grad():
        mpjpe = torch.linalg.norm(joints - refn - gt_j, dim=-1).mean()
    return loss, {**{k: float(v.detach()) for k, v in terms.items()}, "mpjpe_m": float(mpjpe)}


def train(model: BodyModel, out: Path, steps: int, batch: int, seed: int, seeds: int,
          cfg: NetConfig, lr: float, num_vertices: int, log_every: int) -> dict:
    start_run(seed)
    t_start = time.perf_counter()
    rng = np.random.default_rng(seed)
    clips = make_clips(model, range(seeds), duration_s=10.0, fps=30.0, rng=rng)
    val_clips = make_clips(model, range(500, 502), duration_s=6.0, fps=30.0,
                           rng=np.random.default_rng(seed + 1))
    t_data = time.perf_counter() - t_start
    logger.info("data: %d train frames, %d val frames, %.1f s", clips.starts[-1],
                val_clips.starts[-1], t_data)
    body = TorchBodyModel.from_numpy(model, dtype=torch.float32)
    vidx = vertex_subset(model, num_vertices)
    fk = MatrixFK(body, vidx, vertex_normals(model)[vidx])
    net = SmplRegressorNet(cfg)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = warmup_cosine(opt, steps, max(1, steps // 20), floor=0.05)
    gen = torch.Generator().manual_seed(seed)
    sampler = WindowSampler(clips, cfg.window, gen, fk)
    val = WindowSampler(val_clips, cfg.window, torch.Generator().manual_seed(seed + 7), fk)
    val_batch = val.sample(256)

    def on_log(p: Progress) -> None:
        logger.info("step %d/%d  loss %.4f  beta %.3f  theta %.4f  mpjpe %.1f mm  (%.0f s)",
                    p.step, p.steps, float(p.loss.detach()), p.running["beta"],
                    p.running["theta"], 1000 * p.running["mpjpe_m"],
                    time.perf_counter() - t_start)

    fit(net, opt, sched, steps, lambda: compute_loss(net, fk, sampler.sample(batch)),
        log_every, on_log, running_rate=0.02)
    net.eval()
    with torch.no_grad():
        vloss, vparts = compute_loss(net, fk, val_batch)
    wall = time.perf_counter() - t_start
    info = {
        "command": "python -m learned.smpl_solver.train " + " ".join(sys.argv[1:]),
        "seed": seed, "steps": steps, "batch": batch, "train_seeds": f"0..{seeds - 1}",
        "train_frames": int(clips.starts[-1]), "lr": lr, "num_vertices": num_vertices,
        "loss_weights": LOSS_WEIGHTS, "wall_s": round(wall, 1), "data_s": round(t_data, 1),
        "val_seeds": "500..501", "val_loss": round(float(vloss), 5),
        "val": {k: round(v, 5) for k, v in vparts.items()}, "torch": torch.__version__,
    }
    save_checkpoint(out, net, model, info)
    logger.info("wrote %s (%.0f kB) in %.0f s; val mpjpe %.1f mm, beta mse %.3f",
                out, out.stat().st_size / 1024, wall, 1000 * vparts["mpjpe_m"], vparts["beta"])
    return info


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Train the SMPL regressor (learned.smpl_solver).")
    ap.add_argument("--out", type=Path, required=True, help="checkpoint path (.safetensors)")
    ap.add_argument("--model", default="anny24", help="body model name or SMPL .npz path")
    ap.add_argument("--steps", type=int, default=1100)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", type=int, default=12, help="procedural seeds per kind")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--window", type=int, default=16)
    ap.add_argument("--d-model", type=int, default=128)
    ap.add_argument("--layers", type=int, default=2)
    ap.add_argument("--vertices", type=int, default=128, help="vertex subset for the loss")
    ap.add_argument("--log-every", type=int, default=100)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    model = load_body_model(a.model)
    cfg = NetConfig(window=a.window, d_model=a.d_model, num_layers=a.layers)
    train(model, a.out, a.steps, a.batch, a.seed, a.seeds, cfg, a.lr, a.vertices, a.log_every)
    return 0


if __name__ == "__main__":
    sys.exit(main())
