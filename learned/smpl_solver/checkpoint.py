"""Checkpoints of the SMPL regressor: safetensors weights plus string metadata.

Metadata keys (all strings): ``format`` (``freecap.smpl_solver``), ``version``,
``model_name`` (body model the net was trained for, e.g. ``anny24``), ``model_fingerprint``
(hash of that model's rest joints and joint shape directions, so that a different file
under the same name is caught), ``joint_convention`` (``smpl24``), ``window``, ``net``
(JSON of ``NetConfig``) and ``training`` (JSON: command, seed, steps, wall time, losses).

``load_checkpoint`` refuses, with ``CheckpointError``, a file that is not such a
checkpoint, has another version, joint convention or body model, or whose tensors do not
fit the architecture in its metadata.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from freecap_graph.body.model import BodyModel
from freecap_graph.core.plugins import CheckpointError
from learned.smpl_solver.net import NetConfig, SmplRegressorNet

FORMAT = "freecap.smpl_solver"
VERSION = "1"
JOINT_CONVENTION = "smpl24"


def model_fingerprint(model: BodyModel) -> str:
    """16 hex digits identifying a body model's joint geometry (rest joints + shape dirs)."""
    h = hashlib.sha256()
    for a in (model.joint_template, model.joint_shapedirs[..., :10]):
        h.update(np.round(np.asarray(a, np.float64), 5).astype("<f8").tobytes())
    return h.hexdigest()[:16]


def save_checkpoint(path: str | Path, net: SmplRegressorNet, model: BodyModel,
                    training: dict) -> None:
    """Write weights and metadata (float32 tensors)."""
    meta = {
        "format": FORMAT, "version": VERSION, "model_name": model.name,
        "model_fingerprint": model_fingerprint(model), "joint_convention": JOINT_CONVENTION,
        "window": str(net.cfg.window), "net": json.dumps(net.cfg.to_dict()),
        "training": json.dumps(training, sort_keys=True),
    }
    save_net(path, net, meta)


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
    from safetensors import safe_open

    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: no such checkpoint file")
    try:
        with safe_open(str(p), framework="pt") as f:
            return dict(f.metadata() or {})
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{p}: not a readable safetensors file ({e})") from None


def check_metadata(meta: dict[str, str], model: BodyModel, path: str | Path = "<checkpoint>"
                   ) -> None:
    """Raise CheckpointError unless ``meta`` describes a regressor for ``model``."""
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an SMPL-solver checkpoint (format "
                              f"{meta.get('format')!r}, expected {FORMAT!r})")
    if meta.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {meta.get('version')!r}, this code "
                              f"reads version {VERSION!r}; retrain with "
                              "python -m learned.smpl_solver.train")
    if meta.get("joint_convention") != JOINT_CONVENTION:
        raise CheckpointError(f"{path}: checkpoint joint convention "
                              f"{meta.get('joint_convention')!r} does not match "
                              f"{JOINT_CONVENTION!r}")
    if meta.get("model_name") != model.name:
        raise CheckpointError(f"{path}: checkpoint was trained for body model "
                              f"{meta.get('model_name')!r}, but the model in use is "
                              f"{model.name!r}; train one for it "
                              "(python -m learned.smpl_solver.train --model PATH) or fit "
                              "without a regressor (regressor=None)")
    fp = model_fingerprint(model)
    if meta.get("model_fingerprint") != fp:
        raise CheckpointError(f"{path}: checkpoint body model {meta.get('model_name')!r} "
                              f"has fingerprint {meta.get('model_fingerprint')!r}, the "
                              f"model in use has {fp!r} (same name, different joints)")


def load_checkpoint(path: str | Path, model: BodyModel) -> tuple[SmplRegressorNet, dict]:
    """Load and validate a checkpoint for ``model``.

    Returns:
        (net in eval mode, metadata with ``net``/``training`` parsed from JSON).
    Raises:
        CheckpointError: see module docs.
    """
    meta = read_metadata(path)
    check_metadata(meta, model, path)
    try:
        cfg = NetConfig(**json.loads(meta["net"]))
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: bad 'net' metadata ({e})") from None
    if str(cfg.window) != meta.get("window"):
        raise CheckpointError(f"{path}: 'window' metadata {meta.get('window')!r} disagrees "
                              f"with the architecture ({cfg.window})")
    net = load_weights(path, SmplRegressorNet(cfg))
    out = dict(meta)
    out["net"] = cfg.to_dict()
    out["training"] = json.loads(meta.get("training", "{}"))
    return net, out
