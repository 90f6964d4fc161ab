"""Checkpoints of the LiDAR pose network: safetensors weights plus string metadata.

Metadata keys (all strings): ``format`` (``freecap.lidar_pose``), ``version``,
``model_name`` (body model whose joints the net was trained on, ``anny24``),
``model_fingerprint`` (``learned.checkpoint_io.model_fingerprint`` of it),
``joint_convention`` (``smpl24``), ``input`` (``INPUT_SPEC``: what one frame of input is),
``window``, ``num_points``, ``rate_hz`` (LiDAR rate of the training data), ``min_points``,
``sigma_ref_m`` (error that maps to confidence 1), ``net`` (JSON of ``NetConfig``) and
``training`` (JSON: command, seeds, steps, wall time, losses).

``load_checkpoint`` refuses, with ``CheckpointError`` (``freecap_graph.core.plugins``), a
file that is not such a checkpoint, has another version, joint convention, body model or
input, or whose tensors do not fit the architecture in its metadata.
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
from learned.lidar_pose.net import NUM_FRAME_FEATURES, NUM_MOTION_FEATURES, LidarPoseNet, NetConfig

FORMAT = "freecap.lidar_pose"
VERSION = "1"
JOINT_CONVENTION = "smpl24"
#: What the network reads per frame; a checkpoint for other inputs is refused.
INPUT_SPEC = (f"points(N,3):view_frame,centred_on_centroid;frame_features:{NUM_FRAME_FEATURES};"
              f"motion_features:{NUM_MOTION_FEATURES}")
DEFAULT_SIGMA_REF_M = 0.04
SPEC = CheckpointFormat(FORMAT, VERSION, "a LiDAR-pose", "learned.lidar_pose.train",
                        (("joint_convention", JOINT_CONVENTION), ("input", INPUT_SPEC)))

__all__ = [
    "FORMAT",
    "INPUT_SPEC",
    "JOINT_CONVENTION",
    "VERSION",
    "CheckpointError",
    "check_metadata",
    "load_checkpoint",
    "save_checkpoint",
]


def save_checkpoint(path: str | Path, net: LidarPoseNet, model: BodyModel, training: dict, *,
                    rate_hz: float = 10.0, min_points: int = 5,
                    sigma_ref_m: float = DEFAULT_SIGMA_REF_M) -> None:
    """Write weights (float32) and metadata."""
    meta = {
        "format": FORMAT, "version": VERSION, "model_name": model.name,
        "model_fingerprint": model_fingerprint(model), "joint_convention": JOINT_CONVENTION,
        "input": INPUT_SPEC, "window": str(net.cfg.window),
        "num_points": str(net.cfg.num_points), "rate_hz": repr(float(rate_hz)),
        "min_points": str(int(min_points)), "sigma_ref_m": repr(float(sigma_ref_m)),
        "net": json.dumps(net.cfg.to_dict()), "training": json.dumps(training, sort_keys=True),
    }
    save_net(path, net, meta)


def check_metadata(meta: dict[str, str], model: BodyModel | str,
                   path: str | Path = "<checkpoint>") -> None:
    """Raise CheckpointError unless ``meta`` describes a LiDAR pose net for ``model``.

    ``model`` is a body model (name and fingerprint are checked) or a model name.
    """
    SPEC.check(meta, path)
    check_body_model(meta, model, path)


def load_checkpoint(path: str | Path, model: BodyModel | str = "anny24"
                    ) -> tuple[LidarPoseNet, dict]:
    """Load and validate a checkpoint.

    Returns:
        (net in eval mode, metadata with ``net``/``training`` parsed from JSON and
        ``rate_hz``/``min_points``/``sigma_ref_m`` as numbers).
    Raises:
        CheckpointError: see module docs.
    """
    meta = read_metadata(path)
    check_metadata(meta, model, path)
    try:
        cfg = NetConfig.from_dict(json.loads(meta["net"]))
        rate_hz = float(meta["rate_hz"])
        min_points = int(meta["min_points"])
        sigma_ref_m = float(meta["sigma_ref_m"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: bad metadata ({e})") from None
    check_architecture(meta, {"window": cfg.window, "num_points": cfg.num_points}, path)
    net = load_weights(path, LidarPoseNet(cfg))
    return net, loaded_metadata(meta, cfg.to_dict(), rate_hz=rate_hz, min_points=min_points,
                                sigma_ref_m=sigma_ref_m)
