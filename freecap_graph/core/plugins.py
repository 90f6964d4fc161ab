"""Where the learned front-ends plug in: a registry that ``freecap_graph`` defines and a
plug-in package (``learned/``) implements, so that no ``freecap_graph`` module names it.

A plug-in registers one object per component under the entry-point group
``freecap_graph.learned`` (``pyproject.toml``, ``[project.entry-points]``). Each object
has the ``LearnedComponent`` methods. Components the pipeline asks for:

- ``lidar_pose``: raw LiDAR sweeps -> per-person keypoints and body pose
  (``load(path, model_name)`` returns an object with ``predict(scans, labels)``);
- ``lifter``: 2D keypoint tracks -> body pose (``load(path)`` returns an object with
  ``lift_keypoints(keypoints_px (M, F, 17, 3)) -> (M, F, 23, 3)``);
- ``smpl_regressor``: joints -> SMPL parameters (``load(path, model)`` returns an object
  with ``predict(joints, points=None, stride=None) -> SmplParams``).

Resolving a component imports only the plug-in's registry module; torch is imported when a
component loads a checkpoint.
"""

from __future__ import annotations

import functools
from importlib import metadata
from pathlib import Path
from typing import Any, Protocol

ENTRY_POINT_GROUP = "freecap_graph.learned"


class CheckpointError(ValueError):
    """A learned component's checkpoint is unreadable or does not match the body model,
    the joint convention or the code that reads it."""


class LearnedComponent(Protocol):
    """What a plug-in registers for one component."""

    def default_checkpoint(self, model_name: str) -> Path:
        """The shipped checkpoint file for body model ``model_name`` (it may not exist)."""

    def load(self, path: str | Path, *args: Any) -> Any:
        """A loaded estimator (CheckpointError if the file does not fit)."""

    def set_num_threads(self, n: int) -> None:
        """Intra-op threads of the plug-in's tensor library."""


@functools.cache
def learned_component(name: str) -> LearnedComponent:
    """The registered component ``name``.

    Raises:
        ImportError: no plug-in registers it, or the plug-in cannot be imported (its
            tensor library is not installed).
    """
    found = metadata.entry_points(group=ENTRY_POINT_GROUP, name=name)
    if not found:
        raise ImportError(f"no learned component {name!r} is installed (entry-point group "
                          f"{ENTRY_POINT_GROUP!r}; it needs the learned package and torch)")
    return next(iter(found)).load()


def default_checkpoint(name: str, model_name: str) -> Path | None:
    """The shipped checkpoint path of component ``name`` (None if it is not installed)."""
    try:
        return learned_component(name).default_checkpoint(model_name)
    except ImportError:
        return None
