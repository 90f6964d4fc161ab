"""CMU motion clips (BVH) in the simulated training data of the learned front-ends.

``load_cmu_clips(folder, model, every)`` retargets every ``*.bvh`` of a folder once; the
data generators of ``learned.lidar_pose`` and ``learned.lifter`` then give these clips to
the people of every ``every``-th scene (``CmuClips.motions_for``), whose parameters lose
their sync groups (``without_sync_groups``: clip people move on their own).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from freecap_graph.body.model import BodyModel
    from freecap_graph.body.motion import Motion
    from freecap_graph.sim.params import SceneParams

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class CmuClips:
    """Retargeted clips and the scenes that use them.

    Attributes:
        motions: the clips, in file-name order; empty when no folder was given.
        every: scene ``i`` uses them when ``i % every == every - 1``.
    """

    motions: tuple[Motion, ...]
    every: int

    def used_in(self, i: int) -> bool:
        """Whether scene ``i`` (0-based) gives its people these clips."""
        return bool(self.motions) and i % self.every == self.every - 1

    def motions_for(self, i: int) -> tuple[Motion, ...]:
        """The clips for scene ``i``: all of them where it uses them, else none."""
        return self.motions if self.used_in(i) else ()


def load_cmu_clips(folder: str | None, model: BodyModel, every: int,
                   fps: float = 30.0) -> CmuClips:
    """Every ``*.bvh`` in ``folder`` retargeted to ``model`` at ``fps`` (none if no folder)."""
    if not folder:
        return CmuClips((), every)
    from freecap_graph.body.retarget import retarget_bvh_folder

    motions = tuple(retarget_bvh_folder(folder, model, fps))
    logger.info("%d CMU clips from %s", len(motions), folder)
    return CmuClips(motions, every)


def without_sync_groups(params: SceneParams) -> SceneParams:
    """``params`` with no sync groups among its people."""
    return dataclasses.replace(params, people=dataclasses.replace(params.people,
                                                                  sync_groups=()))
