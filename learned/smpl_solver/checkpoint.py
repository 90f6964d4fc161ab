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

import json
from pathlib import Path

from freecap_graph.body.model import BodyModel
from freecap_graph.core.plugins import CheckpointError
from learned.checkpoint_io import (
    CheckpointFormat,
    check_architecture,
    check_body_model,
    load_weights,
    loaded_metadata,
    model_fingerprint,
    read_metadata,
    save_net,
)
from learned.smpl_solver.net import NetConfig, SmplRegressorNet

FORMAT = "freecap.smpl_solver"
VERSION = "1"
JOINT_CONVENTION = "smpl24"
SPEC = CheckpointFormat(FORMAT, VERSION, "an SMPL-solver", "learned.smpl_solver.train",
                        (("joint_convention", JOINT_CONVENTION),))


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


def check_metadata(meta: dict[str, str], model: BodyModel, path: str | Path = "<checkpoint>"
                   ) -> None:
    """Raise CheckpointError unless ``meta`` describes a regressor for ``model``."""
    SPEC.check(meta, path)
    check_body_model(meta, model, path,
                     "; train one for it (python -m learned.smpl_solver.train --model PATH) "
                     "or fit without a regressor (regressor=None)")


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
    check_architecture(meta, {"window": cfg.window}, path)
    net = load_weights(path, SmplRegressorNet(cfg))
    return net, loaded_metadata(meta, cfg.to_dict())
