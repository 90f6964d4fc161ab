"""Which BVH joint stands for each SMPL-24 joint: name words, an explicit map and the tree.

``map_joints`` returns ``src`` (24,), the tree node per SMPL joint or -1; the helpers below
walk the SMPL tree over the mapped joints. Tree nodes are the BVH joints followed by their
End Sites (``BvhTree``), so that a skeleton without a Head or toe joint can lend the End
Site's position to the missing joint. ``read_joint_map`` loads an explicit correspondence
(``--joint-map FILE.yaml``). Used by ``freecap_graph.body.retarget``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import numpy as np

from freecap_graph.body.motion import SMPL_INDEX, SMPL_PARENTS
from freecap_graph.core.skeleton import NUM_JOINTS
from freecap_graph.io.bvh import BvhMotion
from freecap_graph.io.config import read_yaml
from freecap_graph.io.errors import InputError

# --- names as words ---------------------------------------------------------------------

_WORDS = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")
_SIDE_WORDS = {"left": "left", "l": "left", "right": "right", "r": "right"}

# Candidate part names per sided SMPL joint, tried in order (both sides alike; a side word
# Left/Right/L/l/R/r goes before or after). CMU/MotionBuilder and Mixamo use LeftUpLeg/
# LeftLeg/LeftFoot/LeftToeBase and LeftArm/LeftForeArm/LeftHand; the CMU "3dsMax" release
# LeftHip/LeftKnee/LeftAnkle/LeftToe and LeftShoulder/LeftElbow/LeftWrist (there
# LeftShoulder is the humerus and LeftCollar the clavicle); Unity/Unreal-style rigs
# UpperLeg_L/LowerLeg_L/Foot_L/Toes_L, thigh_l/calf_l, UpperArm_L/LowerArm_L/Hand_L. Spine,
# neck and collar joints are found from the tree instead.
_LIMB_PARTS = {
    "hip": ("UpLeg", "Hip", "Thigh", "UpperLeg"),
    "knee": ("Leg", "Knee", "Shin", "LowerLeg", "LowLeg", "Calf"),
    "ankle": ("Foot", "Ankle"),
    "foot": ("ToeBase", "Toe", "Toes", "Toe0", "Ball", "Foot"),
    "shoulder": ("Arm", "UpArm", "UpperArm", "Shoulder"),
    "elbow": ("ForeArm", "Elbow", "LowArm", "LowerArm"),
    "wrist": ("Hand", "Wrist"),
    "hand": ("FingerBase", "Fingers", "HandIndex1", "HandMiddle1", "HandEnd", "Hand"),
}
# Where a skeleton has both, the upper joint is the ankle or wrist and the lower one the
# toe or hand (SMPL's own L_Ankle/L_Foot, L_Wrist/L_Hand; CMU 3dsMax LeftWrist/lhand):
# these take the candidate nearest their parent rather than the first name that fits.
_NEAREST_FIRST = ("ankle", "wrist")
_PELVIS_PARTS = ("Hips", "Hip", "Pelvis")
_HEAD_PARTS = ("Head",)
# Spine words whose joint may carry the head as its End Site (a skeleton without Head).
_HEAD_HOLDER_PARTS = ("Neck", "Neck1", "Neck2", "Spine", "Chest", "UpperChest")
# Name-mapped SMPL joints, resolved in this order (a limb's root before its children); the
# ones without "?" are required.
_NAMED_ORDER = ("hip", "knee", "ankle", "foot?", "shoulder", "elbow", "wrist", "hand?")
_LEG_PARTS = {p.lower() for k in ("hip", "knee", "ankle") for p in _LIMB_PARTS[k]}
_SIDED_PARTS = {p.lower() for parts in _LIMB_PARTS.values() for p in parts}
_NAME_RULES = ("names are matched by words: Left/Right/L/R/l/r before or after, separated "
               "by _ . : or camelCase, a namespace: prefix ignored; pass --joint-map "
               "FILE.yaml (SMPL joint: BVH joint) for other names")


def name_words(name: str) -> tuple[str, ...]:
    """Lower-case words of a joint name, its ``namespace:`` (or ``a|b``) prefix dropped.

    ``"mixamorig:LeftUpLeg"`` -> ``("left", "up", "leg")``, ``"UpperLeg_L"`` ->
    ``("upper", "leg", "l")``, ``"l_thigh"`` -> ``("l", "thigh")``, ``"Spine1"`` ->
    ``("spine", "1")``.
    """
    base = re.split(r"[:|]", name)[-1]
    return tuple(w.lower() for w in _WORDS.findall(base))


@dataclass(frozen=True)
class JointKey:
    """A joint name reduced to its side and body part.

    Attributes:
        side: ``"left"``, ``"right"`` or None (a centre joint, or no side word).
        part: the other words joined, lower case (``"upleg"``, ``"spine1"``).
    """

    side: str | None
    part: str


def joint_key(name: str) -> JointKey:
    """The side and part of a joint name.

    The side is a first or last word (``LeftUpLeg``, ``UpperLeg_L``, ``l_thigh``), a word
    after a prefix (``Bip01 L Thigh``: the words before it are dropped), or glued to a known
    limb part (``leftupleg``, ``lthigh``).
    """
    words = name_words(name)
    if len(words) > 1:
        if words[0] in _SIDE_WORDS:
            return JointKey(_SIDE_WORDS[words[0]], "".join(words[1:]))
        if words[-1] in _SIDE_WORDS:
            return JointKey(_SIDE_WORDS[words[-1]], "".join(words[:-1]))
        for k in range(1, len(words) - 1):
            if words[k] in _SIDE_WORDS:
                return JointKey(_SIDE_WORDS[words[k]], "".join(words[k + 1:]))
    glued = "".join(words)
    for word, side in _SIDE_WORDS.items():
        if glued.startswith(word) and glued[len(word):] in _SIDED_PARTS:
            return JointKey(side, glued[len(word):])
        if glued.endswith(word) and glued[:-len(word)] in _SIDED_PARTS:
            return JointKey(side, glued[:-len(word)])
    return JointKey(None, glued)


# --- the explicit map -------------------------------------------------------------------

@dataclass(frozen=True)
class JointMap:
    """An explicit SMPL -> BVH joint correspondence; the unnamed joints are matched as usual.

    Attributes:
        entries: (SMPL joint name, BVH joint name) pairs; a BVH name may also be an End
            Site, written ``"<joint> End Site"``.
        source: where the map came from (named in errors).
    """

    entries: tuple[tuple[str, str], ...]
    source: str = "<joint map>"


def read_joint_map(path: str | os.PathLike) -> JointMap:
    """A joint-map YAML file: one ``smpl_joint: BVH joint name`` per line.

    Raises:
        InputError: a missing or invalid file, an unknown SMPL joint name (the known ones
            listed) or a value that is not a name.
    """
    data = read_yaml(path, "joint map")
    if not isinstance(data, dict) or not data:
        raise InputError(path, "joint map", "expected a mapping 'smpl_joint: BVH joint name'")
    entries = []
    for smpl, bvh_name in data.items():
        if smpl not in SMPL_INDEX:
            raise InputError(path, str(smpl), "unknown SMPL joint (known: "
                             + ", ".join(SMPL_INDEX) + ")")
        if not isinstance(bvh_name, str) or not bvh_name.strip():
            raise InputError(path, smpl, f"expected a BVH joint name, got {bvh_name!r}")
        entries.append((smpl, bvh_name.strip()))
    return JointMap(tuple(entries), os.fspath(path))


# --- the tree ---------------------------------------------------------------------------

@dataclass(frozen=True)
class BvhTree:
    """A BVH skeleton's structure and rest pose (all channels zero), file units.

    Nodes are the J joints in file order, then the End Sites (named ``"<joint> End Site"``).

    Attributes:
        names: (N,) node names.
        parents: (N,) parent node, -1 for a root.
        rest: (N, 3) rest positions.
        num_joints: J, the number of joints (the first J nodes).
    """

    names: tuple[str, ...]
    parents: np.ndarray
    rest: np.ndarray
    num_joints: int

    def ancestors(self, j: int) -> list[int]:
        """``j`` and its ancestors, nearest first."""
        out = [j]
        while self.parents[out[-1]] >= 0:
            out.append(int(self.parents[out[-1]]))
        return out

    def path(self, top: int, bottom: int) -> list[int]:
        """Nodes strictly between ancestor ``top`` and ``bottom``, top to bottom."""
        chain = self.ancestors(bottom)
        return chain[1:chain.index(top)][::-1]

    def end_sites(self, j: int) -> list[int]:
        """The End Site nodes of joint ``j``."""
        return [int(e) for e in np.flatnonzero(self.parents == j) if e >= self.num_joints]


def bvh_tree(bvh: BvhMotion) -> BvhTree:
    """The joints and End Sites of ``bvh`` (End Sites in the order of ``end_site_parents``,
    matching ``forward_kinematics(include_end_sites=True)``)."""
    n_joints = bvh.num_joints
    parents = np.concatenate([bvh.parents, bvh.end_site_parents]).astype(np.int64)
    rest = np.zeros((len(parents), 3))
    for j, p in enumerate(bvh.parents):
        rest[j] = bvh.offsets[j] + (rest[p] if p >= 0 else 0.0)
    names = list(bvh.joint_names)
    for e, p in enumerate(bvh.end_site_parents):
        rest[n_joints + e] = rest[p] + bvh.end_site_offsets[e]
        k = int(np.sum(bvh.end_site_parents[:e] == p))
        names.append(f"{bvh.joint_names[p]} End Site" + (f" {k + 1}" if k else ""))
    return BvhTree(tuple(names), parents, rest, n_joints)


# --- the mapping ------------------------------------------------------------------------

class _Matcher:
    """Candidate lookups over one tree, recording what each SMPL joint tried."""

    def __init__(self, tree: BvhTree, src: np.ndarray) -> None:
        self.tree = tree
        self.src = src
        self.used = {int(s) for s in src if s >= 0}
        self.by_key: dict[JointKey, list[int]] = {}
        for j in range(tree.num_joints):
            self.by_key.setdefault(joint_key(tree.names[j]), []).append(j)
        extent = float(np.ptp(tree.rest, axis=0).max()) or 1.0
        self.tol = 1e-4 * extent
        self.missing: list[str] = []

    def distinct(self, a: int, b: int) -> bool:
        return float(np.linalg.norm(self.tree.rest[a] - self.tree.rest[b])) > self.tol

    def nodes(self, side: str | None, parts: tuple[str, ...]) -> list[int]:
        return [j for p in parts for j in self.by_key.get(JointKey(side, p.lower()), [])]

    def pick(self, smpl: str, side: str | None, parts: tuple[str, ...], below: int,
             required: bool, also_tried: str = "", nearest: bool = False) -> bool:
        """Map ``smpl`` to the first candidate (or with ``nearest`` the one nearest
        ``below``) below ``below`` with a length of its own; a required one without one is
        recorded in ``missing``. True if mapped."""
        if self.src[SMPL_INDEX[smpl]] >= 0:
            return True  # given by the joint map
        rejected, fits = [], []
        for j in self.nodes(side, parts):
            name = self.tree.names[j]
            if j in self.used:
                rejected.append(f"{name} taken")
            elif below not in self.tree.ancestors(j)[1:]:
                rejected.append(f"{name} not below {self.tree.names[below]}")
            elif not self.distinct(j, below):
                rejected.append(f"{name} at {self.tree.names[below]}'s position")
            else:
                fits.append(j)
                if not nearest:
                    break
        if fits:
            self.take(smpl, min(fits, key=lambda j: len(self.tree.ancestors(j))))
            return True
        if required:
            prefix = {"left": "Left", "right": "Right"}.get(side or "", "")
            tried = ", ".join(prefix + p for p in parts) + also_tried
            found = f"; found {', '.join(rejected)}" if rejected else ""
            self.missing.append(f"{smpl} (tried {tried}{found})")
        return False

    def take(self, smpl: str, node: int) -> None:
        self.src[SMPL_INDEX[smpl]] = node
        self.used.add(node)


def _explicit(tree: BvhTree, joint_map: JointMap | None, source) -> np.ndarray:
    """(24,) nodes named by ``joint_map``, -1 elsewhere; InputError for a name the file
    does not have or one BVH joint given to two SMPL joints."""
    src = np.full(NUM_JOINTS, -1, dtype=np.int64)
    if joint_map is None:
        return src
    lookup = {n: j for j, n in reversed(list(enumerate(tree.names)))}
    for smpl, name in joint_map.entries:
        if smpl not in SMPL_INDEX:
            raise InputError(joint_map.source, smpl, "unknown SMPL joint")
        if name not in lookup:
            shown = ", ".join(tree.names[:tree.num_joints][:40])
            raise InputError(joint_map.source, smpl, f"no joint {name!r} in {os.fspath(source)}"
                                                     f" (joints: {shown})")
        if lookup[name] in src:
            raise InputError(joint_map.source, smpl, f"{name!r} is already given to another "
                                                     "SMPL joint")
        src[SMPL_INDEX[smpl]] = lookup[name]
    return src


def _lowest_common(tree: BvhTree, nodes: list[int]) -> int | None:
    if not nodes:
        return None
    common = [a for a in tree.ancestors(nodes[0]) if all(a in tree.ancestors(n) for n in nodes)]
    return common[0] if common else None


def _pelvis(m: _Matcher) -> int:
    """The pelvis node: a joint named Hips/Hip/Pelvis, else the lowest joint above every
    named leg joint of both sides (below a root above the hips), else a joint named Root,
    else the root."""
    named = m.nodes(None, _PELVIS_PARTS)
    if named:
        return named[0]
    tree = m.tree
    sides = [[j for j in range(tree.num_joints) if joint_key(tree.names[j]).side == s
              and joint_key(tree.names[j]).part in _LEG_PARTS] for s in ("left", "right")]
    if all(sides):
        common = _lowest_common(tree, sides[0] + sides[1])
        if common is not None and common not in sides[0] + sides[1]:
            return common
    named = m.nodes(None, ("Root",))
    return named[0] if named else int(np.flatnonzero(tree.parents < 0)[0])


def _head_end_site(m: _Matcher, pelvis: int) -> int:
    """The End Site of the deepest Neck/Spine/Chest joint below the pelvis, or -1."""
    tree = m.tree
    holders = [j for j in m.nodes(None, _HEAD_HOLDER_PARTS)
               if pelvis in tree.ancestors(j)[1:] and tree.end_sites(j)]
    if not holders:
        return -1
    deepest = max(holders, key=lambda j: len(tree.ancestors(j)))
    site = tree.end_sites(deepest)[0]
    return site if m.distinct(site, deepest) else -1


def map_joints(tree: BvhTree, source: str | os.PathLike,
               joint_map: JointMap | None = None) -> np.ndarray:
    """(24,) tree node per SMPL-24 joint, -1 where none corresponds.

    Joints named in ``joint_map`` are taken as given. Limbs, pelvis and head are matched by
    name words (``joint_key``; case, separators, side words before or after and a
    ``namespace:`` prefix ignored); each match must lie below the joint its SMPL parent
    matched and must not sit at that joint's rest position (zero-length helpers such as
    ``LHipJoint`` or the MotionBuilder ``LeftShoulder`` under ``Spine1`` are skipped). A
    skeleton without a Head joint takes the End Site of its top Neck/Spine/Chest joint as
    the head; one without toe joints takes the ankle joint's End Site as the SMPL foot. The
    SMPL ``spine3`` is the lowest common ancestor of the head and both shoulders;
    ``spine1``/``spine2``, ``neck`` and the collars are the first joints with a length of
    their own on the tree path between the matched joints.

    Raises:
        InputError: naming the file and every required SMPL joint without a match, with the
            names each one tried and the candidates it found but could not use; or naming
            the joint map for a BVH name that the file does not have.
    """
    src = _explicit(tree, joint_map, source)
    m = _Matcher(tree, src)
    if src[0] < 0:
        m.take("pelvis", _pelvis(m))
    pelvis = int(src[0])
    for side in ("left", "right"):
        parent = pelvis
        for part in _NAMED_ORDER:
            required = not part.endswith("?")
            part = part.rstrip("?")
            if part == "shoulder":
                parent = pelvis
            smpl = f"{side}_{part}"
            mapped = m.pick(smpl, side, _LIMB_PARTS[part], parent, required,
                            nearest=part in _NEAREST_FIRST)
            ankle = int(src[SMPL_INDEX[f"{side}_ankle"]])
            if part == "foot" and not mapped and ankle >= 0:
                sites = tree.end_sites(ankle)  # no toe joint: the ankle's End Site
                if sites and m.distinct(sites[0], ankle):
                    m.take(smpl, sites[0])
            if src[SMPL_INDEX[smpl]] >= 0:
                parent = int(src[SMPL_INDEX[smpl]])
    if not m.pick("head", None, _HEAD_PARTS, pelvis, False):
        site = _head_end_site(m, pelvis)
        if site >= 0:
            m.take("head", site)  # no Head joint: the top of the neck
        else:
            m.pick("head", None, _HEAD_PARTS, pelvis, True,
                   ", or an End Site of " + "/".join(_HEAD_HOLDER_PARTS))
    if m.missing:
        spare = [tree.names[j] for j in range(tree.num_joints) if j not in m.used]
        shown = ", ".join(spare[:30]) + (", ..." if len(spare) > 30 else "")
        raise InputError(source, "HIERARCHY", "cannot map BVH joints to SMPL-24: "
                         + "; ".join(m.missing) + f"; joints not matched by name: {shown}"
                         + f" ({_NAME_RULES})")
    _map_from_tree(m, pelvis)
    return src


def _map_from_tree(m: _Matcher, pelvis: int) -> None:
    """spine1/2/3, neck and the collars from the tree between the matched joints (those the
    joint map gave are kept)."""
    tree, src = m.tree, m.src
    head, lsh, rsh = (int(src[SMPL_INDEX[n]]) for n in ("head", "left_shoulder", "right_shoulder"))
    thorax = int(src[SMPL_INDEX["spine3"]])
    if thorax < 0:
        thorax = _lowest_common(tree, [head, lsh, rsh])
        if thorax is None or thorax == pelvis or pelvis not in tree.ancestors(thorax):
            return  # arms hang off the pelvis: no spine to map
        m.take("spine3", thorax)

    def own_length(chain: list[int], start: int, end: int) -> list[int]:
        kept, last = [], start
        for j in chain:
            if m.distinct(j, last) and m.distinct(j, end):
                kept.append(j)
                last = j
        return kept

    def fill(smpl: str, nodes: list[int]) -> None:
        if nodes and src[SMPL_INDEX[smpl]] < 0 and nodes[0] not in m.used:
            m.take(smpl, nodes[0])

    if pelvis in tree.ancestors(thorax):
        spine = own_length(tree.path(pelvis, thorax), pelvis, thorax)
        fill("spine1", spine[:1])
        fill("spine2", spine[-1:] if len(spine) >= 2 else [])
    if thorax in tree.ancestors(head):
        fill("neck", own_length(tree.path(thorax, head), thorax, head))
    for s, sh in (("left", lsh), ("right", rsh)):
        if thorax in tree.ancestors(sh):
            fill(f"{s}_collar", own_length(tree.path(thorax, sh), thorax, sh))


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
