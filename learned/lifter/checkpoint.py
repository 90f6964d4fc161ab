"""Checkpoints of the lifter: safetensors weights plus string metadata.

Metadata keys (all strings): ``format`` (``freecap.lifter``), ``version``, ``model_name``
and ``model_fingerprint`` (the body model whose skeleton the joint loss used),
``input`` (``INPUT_SPEC``), ``output`` (``OUTPUT_SPEC``), ``window`` (training window),
``net`` (JSON of ``NetConfig``) and ``training`` (JSON: command, seeds, steps, wall time,
losses). ``load_checkpoint`` refuses, with ``CheckpointError``, a file that is not such a
checkpoint, has another version, input or output, or whose tensors do not fit.
"""

from __future__ import annotations

import json
from pathlib import Path

from freecap_graph.body.model import BodyModel
from freecap_graph.core.plugins import CheckpointError
from learned.checkpoint_io import (
    CheckpointFormat,
    load_weights,
    loaded_metadata,
    model_fingerprint,
    read_metadata,
    save_net,
)
from learned.lifter.data import MIN_KEYPOINTS, NUM_FEATURES
from learned.lifter.net import LifterNet, NetConfig

FORMAT = "freecap.lifter"
VERSION = "1"
INPUT_SPEC = f"coco17(x,y,conf):bbox_normalised;features:{NUM_FEATURES};min_keypoints:{MIN_KEYPOINTS}"
OUTPUT_SPEC = "smpl_body_pose(23,rot6d):local"
SPEC = CheckpointFormat(FORMAT, VERSION, "a lifter", "learned.lifter.train",
                        (("input", INPUT_SPEC), ("output", OUTPUT_SPEC)))

__all__ = ["FORMAT", "INPUT_SPEC", "OUTPUT_SPEC", "VERSION", "CheckpointError",
           "load_checkpoint", "save_checkpoint"]


def save_checkpoint(path: str | Path, net: LifterNet, model: BodyModel, training: dict, *,
                    window: int) -> None:
    meta = {"format": FORMAT, "version": VERSION, "model_name": model.name,
            "model_fingerprint": model_fingerprint(model), "input": INPUT_SPEC,
            "output": OUTPUT_SPEC, "window": str(int(window)),
            "net": json.dumps(net.cfg.to_dict()),
            "training": json.dumps(training, sort_keys=True)}
    save_net(path, net, meta)


def load_checkpoint(path: str | Path) -> tuple[LifterNet, dict]:
    """(net in eval mode, metadata with ``net``/``training`` parsed). Raises CheckpointError."""
    meta = read_metadata(path)
    SPEC.check(meta, path)
    try:
        cfg = NetConfig.from_dict(json.loads(meta["net"]))
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: bad metadata ({e})") from None
    net = load_weights(path, LifterNet(cfg))
    return net, loaded_metadata(meta, cfg.to_dict())
