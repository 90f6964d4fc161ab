"""The SMPL regressor network: a window of world joints -> rotations, shape, root offset.

Orientation handling (exact, not learned): each window is root-centred per frame and turned
about the world z axis (gravity is z in the LiDAR frame) so that the body's mean left
direction (hips and shoulders) points along +x. The network works in that canonical frame;
its root rotation and root offset are turned back, so predictions are equivariant to the
person's heading by construction. Small sensor tilts are covered by training augmentation.

Inputs per frame (79 features): the 24 root-centred joints (72), the pelvis relative to the
window's mean pelvis (3), the centroid relative to the pelvis (3), and a flag that is 1 when
the centroid is a LiDAR point-cloud centroid and 0 when it is the joint centroid.

Outputs: per frame 24 rotations in the 6D representation (joint 0 in the world frame, the
others local to their parent), the offset from the centroid to the root (pelvis) joint in
the world frame; per window 10 shape coefficients.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from freecap_graph.core.skeleton import NUM_JOINTS

NUM_BETAS = 10
NUM_FEATURES = NUM_JOINTS * 3 + 3 + 3 + 1
# SMPL-24 indices used for the heading: left/right hip and shoulder.
_L_HIP, _R_HIP, _L_SHO, _R_SHO = 1, 2, 16, 17


@dataclass(frozen=True)
class NetConfig:
    """Architecture of ``SmplRegressorNet`` (stored in the checkpoint metadata)."""

    window: int = 16
    d_model: int = 128
    num_layers: int = 3
    num_heads: int = 4
    ff_mult: int = 2

    def to_dict(self) -> dict:
        return asdict(self)


def rot6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3), Gram-Schmidt on the two columns (Zhou et al. 2019)."""
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = nn.functional.normalize(a1, dim=-1, eps=1e-8)
    b2 = nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-8)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def temporal_encoder(d_model: int, num_heads: int, ff_mult: int, num_layers: int
                     ) -> nn.TransformerEncoder:
    """The pre-norm GELU transformer over a window's frames, without dropout (batch first:
    (B, T, d_model) in and out)."""
    layer = nn.TransformerEncoderLayer(d_model, num_heads, ff_mult * d_model, dropout=0.0,
                                       activation="gelu", batch_first=True, norm_first=True)
    return nn.TransformerEncoder(layer, num_layers, enable_nested_tensor=False)


def heading_rotation(joints: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) rotations about z taking each window's mean left direction onto +x.

    Args:
        joints: (B, T, 24, 3) world joints (z up).
    """
    left = (joints[:, :, _L_HIP] - joints[:, :, _R_HIP]
            + joints[:, :, _L_SHO] - joints[:, :, _R_SHO]).mean(dim=1)          # (B, 3)
    psi = torch.atan2(left[:, 1], left[:, 0])
    c, s = torch.cos(psi), torch.sin(psi)
    z, o = torch.zeros_like(c), torch.ones_like(c)
    # Rz(-psi)
    return torch.stack([c, s, z, -s, c, z, z, z, o], dim=-1).reshape(-1, 3, 3)


@dataclass
class Canonical:
    """A window in the canonical frame (tensors)."""

    features: torch.Tensor   # (B, T, 79)
    Rc: torch.Tensor         # (B, 3, 3) world -> canonical
    pelvis: torch.Tensor     # (B, T, 3) observed pelvis, world
    centroid: torch.Tensor   # (B, T, 3) world


def canonicalise(joints: torch.Tensor, centroid: torch.Tensor, has_points: torch.Tensor
                 ) -> Canonical:
    """Features of windows of world joints.

    Args:
        joints: (B, T, 24, 3) world joints, metres.
        centroid: (B, T, 3) point-cloud centroid (or joint centroid), world.
        has_points: (B, T) 1.0 where ``centroid`` comes from points.
    """
    Rc = heading_rotation(joints)
    pelvis = joints[:, :, 0]
    rel = joints - pelvis[:, :, None]
    rot = lambda v: torch.einsum("bij,bt...j->bt...i", Rc, v)
    traj = rot(pelvis - pelvis.mean(dim=1, keepdim=True))
    cen = rot(centroid - pelvis)
    B, T = joints.shape[:2]
    feat = torch.cat([rot(rel).reshape(B, T, -1), traj, cen, has_points[..., None]], dim=-1)
    return Canonical(feat, Rc, pelvis, centroid)


class SmplRegressorNet(nn.Module):
    """Temporal transformer over a window of canonical frames."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.inp = nn.Sequential(nn.Linear(NUM_FEATURES, d), nn.GELU(), nn.Linear(d, d))
        self.pos = nn.Parameter(torch.zeros(1, cfg.window, d))
        self.encoder = temporal_encoder(d, cfg.num_heads, cfg.ff_mult, cfg.num_layers)
        self.norm = nn.LayerNorm(d)
        self.head_rot = nn.Linear(d, NUM_JOINTS * 6)
        self.head_off = nn.Linear(d, 3)
        self.head_beta = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, NUM_BETAS))
        for h in (self.head_rot, self.head_off):
            nn.init.zeros_(h.weight)
            nn.init.zeros_(h.bias)
        nn.init.normal_(self.pos, std=0.02)
        # identity rotations at initialisation
        self.register_buffer("rot_bias", matrix_to_rot6d(torch.eye(3)).repeat(NUM_JOINTS))

    def forward(self, can: Canonical) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Canonical-frame outputs: rotations (B, T, 24, 3, 3) (root in the canonical
        frame), offset centroid -> root (B, T, 3) canonical, beta (B, 10)."""
        x = self.inp(can.features) + self.pos[:, :can.features.shape[1]]
        h = self.norm(self.encoder(x))
        B, T = h.shape[:2]
        rot = rot6d_to_matrix((self.head_rot(h) + self.rot_bias).reshape(B, T, NUM_JOINTS, 6))
        return rot, self.head_off(h), self.head_beta(h.mean(dim=1))


def to_world(can: Canonical, rot: torch.Tensor, off: torch.Tensor
             ) -> tuple[torch.Tensor, torch.Tensor]:
    """World root rotation and pelvis from canonical outputs.

    Returns:
        rot_w (B, T, 24, 3, 3) with joint 0 in the world frame; pelvis_w (B, T, 3).
    """
    RcT = can.Rc.transpose(-1, -2)
    root = torch.einsum("bij,btjk->btik", RcT, rot[:, :, 0])
    rot_w = torch.cat([root[:, :, None], rot[:, :, 1:]], dim=2)
    pelvis_w = can.centroid + torch.einsum("bij,btj->bti", RcT, off)
    return rot_w, pelvis_w
