"""The lifter network: normalised 2D keypoint sequences -> local body pose per frame.

A VideoPose3D-style temporal convolutional network (non-causal dilated 1D convolutions with
residual connections; replicate padding keeps every frame, so a track of any length goes
through in one call). With the default dilations (1, 3, 9, 27) each output frame sees
81 input frames (2.7 s at 30 fps). Inputs per frame: ``data.NUM_FEATURES`` (17 keypoints x
(x, y, confidence), bounding-box normalised). Outputs per frame: 23 rotations (SMPL joints
1..23, local to their parent) in the 6D representation, added to a learned mean pose.

``fk_joints`` poses a fixed rest skeleton (the body model's mean shape) with those
rotations, for the joint-position loss and the benchmark's error.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn
from torch.nn import functional as F

from learned.lifter.data import NUM_FEATURES
from learned.smpl_solver.net import matrix_to_rot6d

NUM_BODY_JOINTS = 23


@dataclass(frozen=True)
class NetConfig:
    """Architecture of ``LifterNet`` (stored in the checkpoint metadata)."""

    hidden: int = 128
    dilations: tuple[int, ...] = field(default=(1, 3, 9, 27))
    dropout: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "dilations", tuple(int(d) for d in self.dilations))

    @property
    def receptive_field(self) -> int:
        return 1 + 2 * sum(self.dilations)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> NetConfig:
        return cls(**d)


class _Block(nn.Module):
    def __init__(self, hidden: int, dilation: int, dropout: float) -> None:
        super().__init__()
        self.d = dilation
        self.conv = nn.Conv1d(hidden, hidden, 3, dilation=dilation, bias=False)
        self.bn1 = nn.BatchNorm1d(hidden)
        self.mix = nn.Conv1d(hidden, hidden, 1, bias=False)
        self.bn2 = nn.BatchNorm1d(hidden)
        self.drop = nn.Dropout(dropout) if dropout > 0 else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv(F.pad(x, (self.d, self.d), mode="replicate"))
        y = self.drop(F.relu(self.bn1(y)))
        y = self.drop(F.relu(self.bn2(self.mix(y))))
        return x + y


class LifterNet(nn.Module):
    """(B, T, 51) features -> (B, T, 23, 3, 3) local rotation matrices."""

    def __init__(self, cfg: NetConfig = NetConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        d0 = cfg.dilations[0]
        self.d0 = d0
        self.expand = nn.Conv1d(NUM_FEATURES, cfg.hidden, 3, dilation=d0, bias=False)
        self.bn = nn.BatchNorm1d(cfg.hidden)
        self.drop = nn.Dropout(cfg.dropout) if cfg.dropout > 0 else nn.Identity()
        self.blocks = nn.ModuleList(_Block(cfg.hidden, d, cfg.dropout) for d in cfg.dilations[1:])
        self.head = nn.Conv1d(cfg.hidden, NUM_BODY_JOINTS * 6, 1)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)
        self.register_buffer("mean_pose_6d", matrix_to_rot6d(
            torch.eye(3).expand(NUM_BODY_JOINTS, 3, 3)).reshape(-1).clone())

    def set_mean_pose(self, R: torch.Tensor) -> None:
        """(23, 3, 3) mean local rotations: the output before any training."""
        self.mean_pose_6d.copy_(matrix_to_rot6d(R).reshape(-1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, T, _ = x.shape
        h = self.expand(F.pad(x.transpose(1, 2), (self.d0, self.d0), mode="replicate"))
        h = self.drop(F.relu(self.bn(h)))
        for blk in self.blocks:
            h = blk(h)
        out = self.head(h).transpose(1, 2) + self.mean_pose_6d  # (B, T, 138)
        return rot6d_to_matrix(out.reshape(B, T, NUM_BODY_JOINTS, 6))


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x * torch.rsqrt((x * x).sum(-1, keepdim=True) + 1e-12)


def rot6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt (columns), as ``smpl_solver.net``'s but with
    an explicit norm (``torch.nn.functional.normalize`` was a quarter of the forward time
    on this machine)."""
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = _unit(a1)
    b2 = _unit(a2 - (b1 * a2).sum(-1, keepdim=True) * b1)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def fk_joints(R_local: torch.Tensor, rest_joints: torch.Tensor, parents: torch.Tensor
              ) -> torch.Tensor:
    """(..., 23, 3, 3) local rotations -> (..., 24, 3) joints of the rest skeleton
    ``rest_joints`` (24, 3) with identity root rotation at the rest root position."""
    shape = R_local.shape[:-3]
    R = R_local.reshape(-1, NUM_BODY_JOINTS, 3, 3)
    n = R.shape[0]
    eye = torch.eye(3, dtype=R.dtype, device=R.device).expand(n, 3, 3)
    G_R = [eye]
    G_t = [rest_joints[0].expand(n, 3)]
    for j in range(1, NUM_BODY_JOINTS + 1):
        p = int(parents[j])
        G_R.append(G_R[p] @ R[:, j - 1])
        G_t.append(G_t[p] + (G_R[p] @ (rest_joints[j] - rest_joints[p]))[..., ])
    return torch.stack(G_t, 1).reshape(*shape, NUM_BODY_JOINTS + 1, 3)
