"""Checkpoint files of the learned front-ends: safetensors weights plus string metadata.

Each front-end (``learned.lidar_pose``, ``learned.lifter``, ``learned.smpl_solver``) keeps
its own metadata keys in its ``checkpoint`` module and describes what it promises with a
``CheckpointFormat``; this module writes and reads the files and runs the checks they share.
Every refusal is a ``CheckpointError`` (``freecap_graph.core.plugins``) that names the file.

- ``save_net`` / ``load_weights``: float32 tensors of a ``torch.nn.Module`` (strict load).
- ``read_metadata``: the string metadata of a file.
- ``CheckpointFormat.check``: format, version and the fixed keys (input, output, joint
  convention) a checkpoint must match.
- ``check_body_model``: the body model a checkpoint was trained for (name, and the
  ``model_fingerprint`` of its joints where a model is given).
- ``check_architecture``: metadata numbers that must agree with the network config.
- ``loaded_metadata``: the metadata ``load_checkpoint`` returns (JSON fields parsed).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from freecap_graph.body.model import BodyModel
from freecap_graph.core.plugins import CheckpointError


@dataclass(frozen=True)
class CheckpointFormat:
    """What one kind of checkpoint promises in its metadata.

    Attributes:
        format: value of the ``format`` key, e.g. ``freecap.lidar_pose``.
        version: value of the ``version`` key this code reads.
        title: the kind in words with its article, for messages (``a LiDAR-pose``).
        train_module: the module that trains a new one (``learned.lidar_pose.train``).
        fixed: (key, value) pairs the metadata must hold exactly, e.g. the input spec.
    """

    format: str
    version: str
    title: str
    train_module: str
    fixed: tuple[tuple[str, str], ...] = ()

    def check(self, meta: dict[str, str], path: str | Path) -> None:
        """Raise CheckpointError unless ``meta`` has this format, version and fixed keys."""
        if meta.get("format") != self.format:
            raise CheckpointError(f"{path}: not {self.title} checkpoint (format "
                                  f"{meta.get('format')!r}, expected {self.format!r})")
        retrain = f"retrain with python -m {self.train_module}"
        if meta.get("version") != self.version:
            raise CheckpointError(f"{path}: checkpoint version {meta.get('version')!r}, this "
                                  f"code reads version {self.version!r}; {retrain}")
        for key, want in self.fixed:
            if meta.get(key) != want:
                raise CheckpointError(f"{path}: checkpoint {key.replace('_', ' ')} "
                                      f"{meta.get(key)!r} does not match this code's "
                                      f"({want!r}); {retrain}")


def model_fingerprint(model: BodyModel) -> str:
    """16 hex digits identifying a body model's joint geometry (rest joints + shape dirs)."""
    h = hashlib.sha256()
    for a in (model.joint_template, model.joint_shapedirs[..., :10]):
        h.update(np.round(np.asarray(a, np.float64), 5).astype("<f8").tobytes())
    return h.hexdigest()[:16]


def check_body_model(meta: dict[str, str], model: BodyModel | str, path: str | Path,
                     hint: str = "") -> None:
    """Raise CheckpointError unless ``meta`` was trained for ``model``.

    Args:
        meta: checkpoint metadata with ``model_name`` and ``model_fingerprint``.
        model: a body model (name and fingerprint are checked) or a model name.
        path: the file, for messages.
        hint: appended to the message of a name mismatch (what to do instead).
    """
    name = model if isinstance(model, str) else model.name
    if meta.get("model_name") != name:
        raise CheckpointError(f"{path}: checkpoint was trained for body model "
                              f"{meta.get('model_name')!r}, but the model in use is "
                              f"{name!r}{hint}")
    if not isinstance(model, str):
        fp = model_fingerprint(model)
        if meta.get("model_fingerprint") != fp:
            raise CheckpointError(f"{path}: checkpoint body model {name!r} has fingerprint "
                                  f"{meta.get('model_fingerprint')!r}, the model in use has "
                                  f"{fp!r} (same name, different joints)")


def check_architecture(meta: dict[str, str], values: dict[str, int], path: str | Path
                       ) -> None:
    """Raise CheckpointError unless each metadata key of ``values`` is its value as text."""
    for key, val in values.items():
        if str(val) != meta.get(key):
            raise CheckpointError(f"{path}: {key!r} metadata {meta.get(key)!r} disagrees with "
                                  f"the architecture ({val})")


def loaded_metadata(meta: dict[str, str], net: dict, **parsed: float) -> dict:
    """``meta`` with ``net`` (the config as a dict), ``training`` parsed from JSON and the
    ``parsed`` values in place of their strings."""
    out: dict = dict(meta)
    out.update(net=net, training=json.loads(meta.get("training", "{}")), **parsed)
    return out


def save_net(path: str | Path, net: torch.nn.Module, meta: dict[str, str]) -> None:
    """Write ``net``'s weights (float32) and string ``meta`` as a safetensors file."""
    tensors = {k: v.detach().to(torch.float32).contiguous() for k, v in net.state_dict().items()}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata=meta)


def load_weights(path: str | Path, net: torch.nn.Module) -> torch.nn.Module:
    """Load ``path``'s tensors into ``net`` (strict), set eval mode; CheckpointError if they
    do not fit the architecture."""
    try:
        state = load_file(str(path))
        net.load_state_dict({k: v.to(torch.float32) for k, v in state.items()}, strict=True)
    except (RuntimeError, SafetensorError) as e:
        raise CheckpointError(f"{path}: tensors do not fit the architecture in its "
                              f"metadata ({str(e).splitlines()[0]})") from None
    return net.eval()


def read_metadata(path: str | Path) -> dict[str, str]:
    """The metadata of a checkpoint (CheckpointError if unreadable)."""
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: no such checkpoint file")
    try:
        with safe_open(str(p), framework="pt") as f:
            return dict(f.metadata() or {})
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{p}: not a readable safetensors file ({e})") from None
