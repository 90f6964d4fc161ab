"""Which BVH joint stands for each SMPL-24 joint: name matching and the skeleton tree.

``map_joints`` returns ``src`` (24,), the BVH joint index per SMPL joint or -1; the helpers
below walk the SMPL tree over the mapped joints. Used by ``freecap_graph.body.retarget``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from freecap_graph.body.motion import SMPL_INDEX, SMPL_PARENTS
from freecap_graph.core.skeleton import NUM_JOINTS
from freecap_graph.io.bvh import BvhMotion
from freecap_graph.io.errors import InputError


def _norm_name(name: str) -> str:
    """``"mixamorig:Left_Arm"`` -> ``"leftarm"``: namespace dropped, case and separators."""
    name = name.replace("|", ":").split(":")[-1]
    return "".join(ch for ch in name.lower() if ch.isalnum())


# Candidate BVH names per SMPL joint, tried in order ("Left"/"L" forms; the right side is
# derived). CMU/MotionBuilder uses LeftUpLeg/LeftLeg/LeftFoot/LeftToeBase and
# LeftArm/LeftForeArm/LeftHand; the CMU "3dsMax" release uses LeftHip/LeftKnee/LeftAnkle/
# LeftToe and LeftShoulder/LeftElbow/LeftWrist (there LeftShoulder is the humerus and
# LeftCollar the clavicle). Spine, neck and collar joints are found from the tree instead.
_LEFT_CANDIDATES = {
    "hip": ("LeftUpLeg", "LeftHip", "LeftThigh", "LeftUpperLeg", "LThigh", "LHip"),
    "knee": ("LeftLeg", "LeftKnee", "LeftShin", "LeftLowerLeg", "LeftLowLeg", "LShin",
             "LKnee"),
    "ankle": ("LeftFoot", "LeftAnkle", "LFoot", "LAnkle"),
    "foot": ("LeftToeBase", "LeftToe", "LeftToes", "LToe", "LToeBase"),
    "shoulder": ("LeftArm", "LeftUpArm", "LeftUpperArm", "LeftShoulder", "LUpArm",
                 "LShoulder"),
    "elbow": ("LeftForeArm", "LeftElbow", "LeftLowArm", "LeftLowerArm", "LForeArm",
              "LElbow"),
    "wrist": ("LeftHand", "LeftWrist", "LHand", "LWrist"),
    "hand": ("LeftFingerBase", "LFingers", "LeftFingers", "LeftHandIndex1",
             "LeftHandMiddle1", "LeftHandEnd"),
}
_PELVIS_CANDIDATES = ("Hips", "Hip", "Pelvis", "Root")
_HEAD_CANDIDATES = ("Head",)
# Name-mapped SMPL joints, resolved in this order (a limb's root before its children); the
# ones without "?" are required.
_NAMED_ORDER = ("hip", "knee", "ankle", "foot?", "shoulder", "elbow", "wrist", "hand?")


def _right_name(name: str) -> str:
    if name.startswith("Left"):
        return "Right" + name[4:]
    return "R" + name[1:]


@dataclass(frozen=True)
class BvhTree:
    """A BVH skeleton's structure and rest pose (all channels zero), file units."""

    names: tuple[str, ...]
    parents: np.ndarray
    rest: np.ndarray  # (J, 3)

    def ancestors(self, j: int) -> list[int]:
        """``j`` and its ancestors, nearest first."""
        out = [j]
        while self.parents[out[-1]] >= 0:
            out.append(int(self.parents[out[-1]]))
        return out

    def path(self, top: int, bottom: int) -> list[int]:
        """Joints strictly between ancestor ``top`` and ``bottom``, top to bottom."""
        chain = self.ancestors(bottom)
        return chain[1:chain.index(top)][::-1]


def bvh_tree(bvh: BvhMotion) -> BvhTree:
    rest = np.zeros((bvh.num_joints, 3))
    for j, p in enumerate(bvh.parents):
        rest[j] = bvh.offsets[j] + (rest[p] if p >= 0 else 0.0)
    return BvhTree(bvh.joint_names, bvh.parents, rest)


def map_joints(tree: BvhTree, source: str | os.PathLike) -> np.ndarray:
    """(24,) BVH joint index per SMPL-24 joint, -1 where none corresponds.

    Limbs, pelvis and head are matched by name (case, separators and a ``namespace:``
    prefix ignored); each match must lie below the joint its SMPL parent matched and must
    not sit at that joint's rest position (zero-length helpers such as ``LHipJoint`` or the
    MotionBuilder ``LeftShoulder`` under ``Spine1`` are skipped). The SMPL ``spine3`` is the
    lowest common ancestor of the head and both shoulders; ``spine1``/``spine2``, ``neck``
    and the collars are the first joints with a length of their own on the tree path
    between the matched joints.

    Raises:
        InputError: naming the file and every required SMPL joint without a match.
    """
    index = {}
    for j, n in enumerate(tree.names):
        index.setdefault(_norm_name(n), j)
    extent = float(np.ptp(tree.rest, axis=0).max()) or 1.0
    tol = 1e-4 * extent
    src = np.full(NUM_JOINTS, -1, dtype=np.int64)
    missing: list[str] = []
    used: set[int] = set()

    def distinct(a: int, b: int) -> bool:
        return float(np.linalg.norm(tree.rest[a] - tree.rest[b])) > tol

    def pick(smpl: str, names: tuple[str, ...], below: int, required: bool) -> None:
        for cand in names:
            j = index.get(_norm_name(cand))
            if j is None or j in used:
                continue
            if below not in tree.ancestors(j)[1:] or not distinct(j, below):
                continue
            src[SMPL_INDEX[smpl]] = j
            used.add(j)
            return
        if required:
            missing.append(f"{smpl} (tried {', '.join(names)})")

    pelvis = next((index[_norm_name(c)] for c in _PELVIS_CANDIDATES if _norm_name(c) in index),
                  int(np.flatnonzero(tree.parents < 0)[0]))
    src[SMPL_INDEX["pelvis"]] = pelvis
    used.add(pelvis)
    for side, smpl_side in (("Left", "left"), ("Right", "right")):
        parent = pelvis
        for part in _NAMED_ORDER:
            required = not part.endswith("?")
            part = part.rstrip("?")
            names = _LEFT_CANDIDATES[part]
            if side == "Right":
                names = tuple(_right_name(c) for c in names)
            if part == "shoulder":
                parent = pelvis
            smpl = f"{smpl_side}_{part}"
            pick(smpl, names, parent, required)
            if src[SMPL_INDEX[smpl]] >= 0:
                parent = int(src[SMPL_INDEX[smpl]])
    pick("head", _HEAD_CANDIDATES, pelvis, True)
    if missing:
        raise InputError(source, "HIERARCHY", "cannot map BVH joints to SMPL-24: "
                         + "; ".join(missing))

    head, lsh, rsh = (int(src[SMPL_INDEX[n]]) for n in ("head", "left_shoulder", "right_shoulder"))
    common = [j for j in tree.ancestors(head) if j in tree.ancestors(lsh)
              and j in tree.ancestors(rsh)]
    thorax = common[0]
    if thorax == pelvis or pelvis not in tree.ancestors(thorax):
        return src  # arms hang off the pelvis: no spine to map
    src[SMPL_INDEX["spine3"]] = thorax

    def own_length(chain: list[int], start: int, end: int) -> list[int]:
        kept, last = [], start
        for j in chain:
            if distinct(j, last) and distinct(j, end):
                kept.append(j)
                last = j
        return kept

    spine = own_length(tree.path(pelvis, thorax), pelvis, thorax)
    if spine:
        src[SMPL_INDEX["spine1"]] = spine[0]
    if len(spine) >= 2:
        src[SMPL_INDEX["spine2"]] = spine[-1]
    neck = own_length(tree.path(thorax, head), thorax, head)
    if neck:
        src[SMPL_INDEX["neck"]] = neck[0]
    for s, sh in (("left", lsh), ("right", rsh)):
        collar = own_length(tree.path(thorax, sh), thorax, sh)
        if collar:
            src[SMPL_INDEX[f"{s}_collar"]] = collar[0]
    return src


SMPL_CHILDREN = [[c for c in range(NUM_JOINTS) if SMPL_PARENTS[c] == j] for j in range(NUM_JOINTS)]
"""The children of each SMPL-24 joint."""


def mapped_descendant(src: np.ndarray, c: int) -> int:
    """``c`` if mapped, else its first mapped descendant along a single-child chain; -1."""
    while src[c] < 0:
        kids = SMPL_CHILDREN[c]
        if len(kids) != 1:
            return -1
        c = kids[0]
    return c


def mapped_ancestor(src: np.ndarray, j: int) -> int:
    """``j`` if mapped, else its nearest mapped ancestor (the pelvis is always mapped)."""
    while src[j] < 0:
        j = int(SMPL_PARENTS[j])
    return j
