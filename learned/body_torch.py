"""Torch twin of ``freecap_graph.body.model.BodyModel``: same SMPL forward, differentiable.

Build it from a loaded numpy model; it agrees with ``BodyModel.forward`` to float64 round-off
(the tests hold it to 1e-5 m)::

    model = TorchBodyModel.from_numpy(load_body_model("anny24"))
    out = model(theta, beta, trans)   # tensors
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from freecap_graph.body.model import BodyModel

_SMALL_ANGLE_SQ = 1e-8  # as freecap_graph.core.rotations


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues, (..., 3) -> (..., 3, 3); finite gradients at zero (series branch)."""
    r = axis_angle
    t2 = (r * r).sum(-1)
    small = t2 < _SMALL_ANGLE_SQ
    t2_safe = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2_safe)
    a = torch.where(small, 1.0 - t2 / 6.0, torch.sin(t) / t)
    b = torch.where(small, 0.5 - t2 / 24.0, (1.0 - torch.cos(t)) / t2_safe)
    zero = torch.zeros_like(r[..., 0])
    K = torch.stack([zero, -r[..., 2], r[..., 1],
                     r[..., 2], zero, -r[..., 0],
                     -r[..., 1], r[..., 0], zero], dim=-1).reshape(r.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


@dataclass(frozen=True, eq=False)
class TorchBodyOutput:
    """Tensors of ``TorchBodyModel.forward``; same meaning as ``BodyOutput``.

    Attributes:
        joints: (T, J, 3) metres.
        vertices: (T, V, 3) metres, or None.
        joint_transforms: (T, J, 4, 4) world pose of each joint frame.
    """

    joints: torch.Tensor
    vertices: torch.Tensor | None
    joint_transforms: torch.Tensor


class TorchBodyModel(torch.nn.Module):
    """SMPL-format LBS in torch. Buffers follow ``.to(device/dtype)``."""

    def __init__(self, v_template, shapedirs, posedirs, joint_template, joint_shapedirs,
                 weights, parents, faces, coco17_regressor=None, name: str = "body") -> None:
        super().__init__()
        self.register_buffer("v_template", v_template)
        self.register_buffer("shapedirs", shapedirs)
        self.register_buffer("posedirs", posedirs)
        self.register_buffer("joint_template", joint_template)
        self.register_buffer("joint_shapedirs", joint_shapedirs)
        self.register_buffer("weights", weights)
        self.register_buffer("faces", faces)
        self.register_buffer("coco17_regressor", coco17_regressor)
        self.parents = [int(p) for p in parents]
        self.name = name

    @classmethod
    def from_numpy(cls, model: BodyModel, dtype: torch.dtype = torch.float64,
                   device: torch.device | str | None = None) -> TorchBodyModel:
        """Copy a numpy ``BodyModel``; the joint regression is folded into
        ``joint_template``/``joint_shapedirs`` (exact: the regressor is linear)."""

        def t(a: np.ndarray | None) -> torch.Tensor | None:
            return None if a is None else torch.as_tensor(np.asarray(a), dtype=dtype,
                                                           device=device)

        return cls(t(model.v_template), t(model.shapedirs), t(model.posedirs),
                   t(model.joint_template), t(model.joint_shapedirs), t(model.weights),
                   model.parents.tolist(),
                   torch.as_tensor(model.faces, dtype=torch.int64, device=device),
                   t(model.coco17_regressor), model.name)

    @property
    def num_joints(self) -> int:
        return len(self.parents)

    def rest_joints(self, beta: torch.Tensor | None = None) -> torch.Tensor:
        """(J, 3) or (T, J, 3) rest joints for (n,) or (T, n) betas."""
        if beta is None:
            return self.joint_template
        n = beta.shape[-1]
        return self.joint_template + torch.einsum("jck,...k->...jc",
                                                  self.joint_shapedirs[..., :n], beta)

    def forward(self, theta: torch.Tensor, beta: torch.Tensor | None = None,
                trans: torch.Tensor | None = None, *,
                return_vertices: bool = True) -> TorchBodyOutput:
        """Same contract as ``BodyModel.forward`` (theta (T, J, 3) or (J, 3), beta (n,) or
        (T, n), trans (T, 3) or (3,))."""
        J = self.num_joints
        if theta.shape == (J, 3):
            theta = theta[None]
        if theta.ndim != 3 or tuple(theta.shape[1:]) != (J, 3):
            raise ValueError(f"theta must be (T, {J}, 3) or ({J}, 3), got {tuple(theta.shape)}")
        T = theta.shape[0]
        dev, dt = self.v_template.device, self.v_template.dtype
        if trans is None:
            trans = torch.zeros(T, 3, dtype=dt, device=dev)
        trans = trans.expand(T, 3)
        R = axis_angle_to_matrix(theta)
        J_rest = self.rest_joints(beta).expand(T, J, 3)

        # forward kinematics along the parents
        Rw = [R[:, 0]]
        tw = [J_rest[:, 0]]
        for j in range(1, J):
            p = self.parents[j]
            Rw.append(Rw[p] @ R[:, j])
            tw.append(tw[p] + (Rw[p] @ (J_rest[:, j] - J_rest[:, p])[..., None])[..., 0])
        Rw_t = torch.stack(Rw, dim=1)
        pos = torch.stack(tw, dim=1) + trans[:, None]
        bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dt, device=dev).expand(T, J, 1, 4)
        G = torch.cat([torch.cat([Rw_t, pos[..., None]], dim=-1), bottom], dim=-2)
        if not return_vertices:
            return TorchBodyOutput(pos, None, G)

        if beta is None:
            v = self.v_template.expand(T, -1, -1)
        else:
            n = beta.shape[-1]
            v = (self.v_template + torch.einsum("vck,...k->...vc", self.shapedirs[..., :n],
                                                beta)).expand(T, -1, -1)
        if self.posedirs is not None:
            feat = (R[:, 1:] - torch.eye(3, dtype=dt, device=dev)).reshape(T, -1)
            v = v + torch.einsum("vcp,tp->tvc", self.posedirs, feat)
        t_lbs = pos - (Rw_t @ J_rest[..., None])[..., 0]
        A = torch.cat([Rw_t, t_lbs[..., None]], dim=-1).reshape(T, J, 12)
        blend = torch.matmul(self.weights, A).reshape(T, -1, 3, 4)
        verts = (blend[..., :3] @ v[..., None])[..., 0] + blend[..., 3]
        return TorchBodyOutput(pos, verts, G)

    def coco17(self, vertices: torch.Tensor) -> torch.Tensor:
        """(..., V, 3) -> (..., 17, 3)."""
        if self.coco17_regressor is None:
            raise ValueError(f"body model {self.name!r} has no coco17_regressor")
        return torch.einsum("kv,...vc->...kc", self.coco17_regressor, vertices)
