"""The components this package registers with ``freecap_graph.core.plugins`` (entry-point
group ``freecap_graph.learned`` in ``pyproject.toml``).

Importing this module does not import torch: each method imports its network's module
when called.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"


class _Component:
    def __init__(self, module: str, cls: str, file_pattern: str) -> None:
        self._module, self._cls, self._pattern = module, cls, file_pattern

    def default_checkpoint(self, model_name: str) -> Path:
        return CHECKPOINT_DIR / self._pattern.format(model=model_name)

    def load(self, path: str | Path, *args: Any) -> Any:
        return getattr(importlib.import_module(self._module), self._cls).load(path, *args)

    def set_num_threads(self, n: int) -> None:
        import torch

        torch.set_num_threads(int(n))


LIDAR_POSE = _Component("learned.lidar_pose.infer", "LidarPoseEstimator",
                        "lidar_pose_{model}.safetensors")
LIFTER = _Component("learned.lifter.infer", "BodyPoseLifter", "lifter_{model}.safetensors")
SMPL_REGRESSOR = _Component("learned.smpl_solver.infer", "SmplRegressor",
                            "smpl_solver_{model}.safetensors")
