"""LiveHPS-like point-cloud network: per-frame PointNet encoder + temporal transformer.

Inputs of a window of T frames of one person (``WindowInputs``):

- ``points``: (B, T, N, 3) the person's points of each frame, resampled to N (256) and
  expressed in that frame's *view frame*: centred on the point centroid ``c`` and turned
  about z by ``-psi`` with ``psi = atan2(c_y, c_x)`` the centroid's azimuth from the LiDAR
  (at the world origin), so that +x points away from the sensor. A spinning LiDAR looks the
  same from every azimuth, so this removes a nuisance the net would otherwise have to learn.
- ``centroid_w``: (B, T, 3) world centroids; ``num_points`` (B, T); ``present`` (B, T) bool.

Per-frame tokens: the PointNet feature (shared point MLP, max pool) plus an embedding of
frame scalars (range, centroid height, log point count) and of the window's motion (the
centroid's displacement from the window's mean centroid and the azimuth change, both in
the frame's view frame). A transformer over the T tokens (absent frames masked out of the
keys) feeds three heads per frame, all in the frame's view frame:

- ``root``: (3,) offset from the centroid to the root (pelvis) joint, metres;
- ``rel``: (23, 3) joints 1..23 relative to the root, metres (joint 0 is the root);
- ``rot``: (23, 6) local rotations of joints 1..23 in the 6D representation (frame-free);
- ``log_sigma``: (24,) log of the expected per-joint position error, metres.

The encoder is split from the temporal part (``encode_frames`` / ``temporal``) so that
inference encodes each person-frame once even where windows overlap.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from freecap_graph.core.skeleton import NUM_JOINTS
from learned.smpl_solver.net import matrix_to_rot6d, rot6d_to_matrix, temporal_encoder

NUM_BODY = 23
NUM_FRAME_FEATURES = 3   # range / 10 m, centroid z, log1p(points) / 6
NUM_MOTION_FEATURES = 5  # displacement (3, view frame), sin/cos azimuth change

__all__ = [
    "LidarPoseNet",
    "NetConfig",
    "Outputs",
    "WindowInputs",
    "matrix_to_rot6d",
    "rot6d_to_matrix",
    "view_rotation",
    "window_features",
]


@dataclass(frozen=True)
class NetConfig:
    """Architecture of ``LidarPoseNet`` (stored in the checkpoint metadata).

    Attributes:
        window: frames per window (T).
        num_points: points per frame after resampling (N).
        point_dims: widths of the shared point MLP (its last entry is the frame feature).
        d_model, num_layers, num_heads, ff_mult: the temporal transformer.
    """

    window: int = 16
    num_points: int = 256
    point_dims: tuple[int, ...] = (64, 128, 256)
    d_model: int = 128
    num_layers: int = 3
    num_heads: int = 4
    ff_mult: int = 2

    def to_dict(self) -> dict:
        d = asdict(self)
        d["point_dims"] = list(self.point_dims)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> NetConfig:
        d = dict(d)
        if "point_dims" in d:
            d["point_dims"] = tuple(int(x) for x in d["point_dims"])
        return cls(**d)


@dataclass
class WindowInputs:
    """A batch of windows (tensors, float32 unless stated)."""

    points: torch.Tensor       # (B, T, N, 3) view-frame points
    centroid_w: torch.Tensor   # (B, T, 3)
    num_points: torch.Tensor   # (B, T)
    present: torch.Tensor      # (B, T) bool


@dataclass
class Outputs:
    """Per-frame outputs in each frame's view frame."""

    root: torch.Tensor       # (B, T, 3) centroid -> pelvis, metres
    rel: torch.Tensor        # (B, T, 23, 3) joints 1..23 minus the pelvis, metres
    rot: torch.Tensor        # (B, T, 23, 3, 3) local rotations of joints 1..23
    log_sigma: torch.Tensor  # (B, T, 24) log expected joint error, log metres

    def joints(self) -> torch.Tensor:
        """(B, T, 24, 3) joints relative to the centroid, view frame."""
        return torch.cat([self.root[:, :, None], self.root[:, :, None] + self.rel], dim=2)


def view_rotation(psi: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) ``Rz(-psi)``: world -> view frame (applied to centred world vectors)."""
    c, s = torch.cos(psi), torch.sin(psi)
    z, o = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack([c, s, z, -s, c, z, z, z, o], dim=-1).reshape(*psi.shape, 3, 3)


def window_features(centroid_w: torch.Tensor, num_points: torch.Tensor, present: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Frame scalars (B, T, 3) and window-motion features (B, T, 5); zero where absent."""
    m = present.to(centroid_w.dtype)[..., None]                                # (B, T, 1)
    ref = (centroid_w * m).sum(1, keepdim=True) / m.sum(1, keepdim=True).clamp(min=1.0)
    psi = torch.atan2(centroid_w[..., 1], centroid_w[..., 0])
    psi_ref = torch.atan2(ref[..., 1], ref[..., 0])
    R = view_rotation(psi)                                                     # (B, T, 3, 3)
    disp = torch.einsum("btij,btj->bti", R, centroid_w - ref)
    dpsi = psi - psi_ref
    rng = torch.linalg.norm(centroid_w[..., :2], dim=-1)
    frame = torch.stack([rng / 10.0, centroid_w[..., 2],
                         torch.log1p(num_points.to(centroid_w.dtype)) / 6.0], dim=-1)
    motion = torch.cat([disp, torch.sin(dpsi)[..., None], torch.cos(dpsi)[..., None]], dim=-1)
    return frame * m, motion * m


class LidarPoseNet(nn.Module):
    """PointNet per frame, transformer over frames (see module docs)."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        layers: list[nn.Module] = []
        width = 3
        for i, w in enumerate(cfg.point_dims):
            layers.append(nn.Linear(width, w))
            if i < len(cfg.point_dims) - 1:
                layers.append(nn.GELU())
            width = w
        self.point_mlp = nn.Sequential(*layers)
        self.point_norm = nn.LayerNorm(width)
        self.frame_proj = nn.Sequential(nn.Linear(width + NUM_FRAME_FEATURES, d), nn.GELU(),
                                        nn.Linear(d, d))
        self.motion_proj = nn.Linear(NUM_MOTION_FEATURES, d)
        self.missing = nn.Parameter(torch.zeros(d))
        self.pos = nn.Parameter(torch.zeros(1, cfg.window, d))
        self.encoder = temporal_encoder(d, cfg.num_heads, cfg.ff_mult, cfg.num_layers)
        self.norm = nn.LayerNorm(d)
        self.head_root = nn.Linear(d, 3)
        self.head_rel = nn.Linear(d, NUM_BODY * 3)
        self.head_rot = nn.Linear(d, NUM_BODY * 6)
        self.head_sigma = nn.Linear(d, NUM_JOINTS)
        for h in (self.head_root, self.head_rel, self.head_rot, self.head_sigma):
            nn.init.zeros_(h.weight)
            nn.init.zeros_(h.bias)
        nn.init.normal_(self.pos, std=0.02)
        nn.init.normal_(self.missing, std=0.02)
        # identity rotations, a mean pose and ~5 cm errors at initialisation
        self.register_buffer("rot_bias", matrix_to_rot6d(torch.eye(3)).repeat(NUM_BODY))
        self.register_buffer("rel_bias", torch.zeros(NUM_BODY * 3))
        self.register_buffer("root_bias", torch.zeros(3))
        with torch.no_grad():
            self.head_sigma.bias.fill_(-3.0)

    def set_mean_pose(self, rel: torch.Tensor, root: torch.Tensor) -> None:
        """Start the heads at a mean pose: rel (23, 3), root (3,) in the view frame."""
        self.rel_bias.copy_(rel.reshape(-1).to(self.rel_bias))
        self.root_bias.copy_(root.reshape(-1).to(self.root_bias))

    def encode_frames(self, points: torch.Tensor) -> torch.Tensor:
        """(M, N, 3) view-frame points -> (M, C) frame features (max pool)."""
        return self.point_norm(self.point_mlp(points).amax(dim=-2))

    def temporal(self, feat: torch.Tensor, inp: WindowInputs) -> Outputs:
        """(B, T, C) frame features of windows -> per-frame outputs."""
        frame, motion = window_features(inp.centroid_w, inp.num_points, inp.present)
        x = self.frame_proj(torch.cat([feat, frame], dim=-1)) + self.motion_proj(motion)
        pres = inp.present[..., None]
        x = torch.where(pres, x, self.missing.expand_as(x))
        T = x.shape[1]
        x = x + self.pos[:, :T]
        h = self.norm(self.encoder(x, src_key_padding_mask=~inp.present))
        B = h.shape[0]
        root = self.head_root(h) + self.root_bias
        rel = (self.head_rel(h) + self.rel_bias).reshape(B, T, NUM_BODY, 3)
        rot = rot6d_to_matrix((self.head_rot(h) + self.rot_bias).reshape(B, T, NUM_BODY, 6))
        return Outputs(root, rel, rot, self.head_sigma(h))

    def forward(self, inp: WindowInputs) -> Outputs:
        B, T, N, _ = inp.points.shape
        feat = self.encode_frames(inp.points.reshape(B * T, N, 3)).reshape(B, T, -1)
        return self.temporal(feat, inp)
