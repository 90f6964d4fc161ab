"""Checkpoints of the LiDAR pose network: safetensors weights plus string metadata.

Metadata keys (all strings): ``format`` (``freecap.lidar_pose``), ``version``,
``model_name`` (body model whose joints the net was trained on, ``anny24``),
``model_fingerprint`` (``learned.smpl_solver.checkpoint.model_fingerprint`` of it),
``joint_convention`` (``smpl24``), ``input`` (``INPUT_SPEC``: what one frame of input is),
``window``, ``num_points``, ``rate_hz`` (LiDAR rate of the training data), ``min_points``,
``sigma_ref_m`` (error that maps to confidence 1), ``net`` (JSON of ``NetConfig``) and
``training`` (JSON: command, seeds, steps, wall time, losses).

``load_checkpoint`` refuses, with ``CheckpointError`` (``freecap_graph.body.solver``), a
file that is not such a checkpoint, has another version, joint convention, body model or
input, or whose tensors do not fit the architecture in its metadata.
"""

from __future__ import annotations

import json
from pathlib import Path

from freecap_graph.body.model import BodyModel
from freecap_graph.core.plugins import CheckpointError
from learned.lidar_pose.net import NUM_FRAME_FEATURES, NUM_MOTION_FEATURES, LidarPoseNet, NetConfig
from learned.smpl_solver.checkpoint import (
    load_weights,
    model_fingerprint,
    read_metadata,
    save_net,
)

FORMAT = "freecap.lidar_pose"
VERSION = "1"
JOINT_CONVENTION = "smpl24"
#: What the network reads per frame; a checkpoint for other inputs is refused.
INPUT_SPEC = (f"points(N,3):view_frame,centred_on_centroid;frame_features:{NUM_FRAME_FEATURES};"
              f"motion_features:{NUM_MOTION_FEATURES}")
DEFAULT_SIGMA_REF_M = 0.04

__all__ = [
    "FORMAT",
    "INPUT_SPEC",
    "JOINT_CONVENTION",
    "VERSION",
    "CheckpointError",
    "check_metadata",
    "load_checkpoint",
    "read_metadata",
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
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a LiDAR-pose checkpoint (format "
                              f"{meta.get('format')!r}, expected {FORMAT!r})")
    if meta.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {meta.get('version')!r}, this code "
                              f"reads version {VERSION!r}; retrain with "
                              "python -m learned.lidar_pose.train")
    if meta.get("joint_convention") != JOINT_CONVENTION:
        raise CheckpointError(f"{path}: checkpoint joint convention "
                              f"{meta.get('joint_convention')!r} does not match "
                              f"{JOINT_CONVENTION!r}")
    if meta.get("input") != INPUT_SPEC:
        raise CheckpointError(f"{path}: checkpoint input {meta.get('input')!r} does not match "
                              f"what this code feeds ({INPUT_SPEC!r}); retrain with "
                              "python -m learned.lidar_pose.train")
    name = model if isinstance(model, str) else model.name
    if meta.get("model_name") != name:
        raise CheckpointError(f"{path}: checkpoint was trained on the joints of body model "
                              f"{meta.get('model_name')!r}, but {name!r} is in use")
    if not isinstance(model, str):
        fp = model_fingerprint(model)
        if meta.get("model_fingerprint") != fp:
            raise CheckpointError(f"{path}: checkpoint body model {name!r} has fingerprint "
                                  f"{meta.get('model_fingerprint')!r}, the model in use has "
                                  f"{fp!r} (same name, different joints)")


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
    for key, val in (("window", cfg.window), ("num_points", cfg.num_points)):
        if str(val) != meta.get(key):
            raise CheckpointError(f"{path}: {key!r} metadata {meta.get(key)!r} disagrees with "
                                  f"the architecture ({val})")
    net = load_weights(path, LidarPoseNet(cfg))
    out: dict = dict(meta)
    out.update(net=cfg.to_dict(), training=json.loads(meta.get("training", "{}")),
               rate_hz=rate_hz, min_points=min_points, sigma_ref_m=sigma_ref_m)
    return net, out
