"""Skeleton conventions: SMPL-24, COCO-17, BlazePose-33, OpenPose BODY_25, and mappings.

All index tables are zero-based. A mapping from a 2D-detector convention to SMPL-24 is an
*approximation*: detector keypoints are surface landmarks annotated by people, SMPL joints
are rotation centres inside the body. Each approximation is listed in
``KEYPOINT_TO_SMPL_NOTES`` with its typical size, so that downstream code (the factor
graph's reprojection sigma, PCM's PnP) can inflate noise accordingly rather than pretend
the correspondence is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Skeleton:
    """A named keypoint convention.

    Attributes:
        name: convention id used in session manifests (e.g. ``"smpl24"``).
        joint_names: (J,) names, index = keypoint id.
        parents: (J,) parent index per joint, -1 for roots; empty tuple when the convention
            has no kinematic tree (detector keypoint sets).
        flip_pairs: pairs (left, right) swapped by a horizontal mirror.
    """

    name: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    flip_pairs: tuple[tuple[int, int], ...]

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def index(self, joint_name: str) -> int:
        return self.joint_names.index(joint_name)

    @property
    def bones(self) -> tuple[tuple[int, int], ...]:
        """(parent, child) index pairs of the kinematic tree."""
        return tuple((p, c) for c, p in enumerate(self.parents) if p >= 0)

    def flip_permutation(self) -> np.ndarray:
        """(J,) int permutation that swaps left and right keypoints."""
        perm = np.arange(self.num_joints)
        for a, b in self.flip_pairs:
            perm[a], perm[b] = b, a
        return perm


def _pairs(names: tuple[str, ...]) -> tuple[tuple[int, int], ...]:
    out = []
    for i, n in enumerate(names):
        if n.startswith("left_"):
            j = names.index("right_" + n[len("left_"):])
            out.append((i, j))
    return tuple(out)


_SMPL24_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)
_SMPL24_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
                   20, 21)

SMPL24 = Skeleton("smpl24", _SMPL24_NAMES, _SMPL24_PARENTS, _pairs(_SMPL24_NAMES))

_COCO17_NAMES = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip",
    "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)
COCO17 = Skeleton("coco17", _COCO17_NAMES, (), _pairs(_COCO17_NAMES))

_BLAZEPOSE33_NAMES = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip",
    "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel",
    "right_heel", "left_foot_index", "right_foot_index",
)
# mouth_left/mouth_right do not follow the left_/right_ prefix rule; add them by hand.
BLAZEPOSE33 = Skeleton(
    "blazepose33", _BLAZEPOSE33_NAMES, (),
    _pairs(_BLAZEPOSE33_NAMES) + ((9, 10),),
)

_BODY25_NAMES = (
    "nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder",
    "left_elbow", "left_wrist", "mid_hip", "right_hip", "right_knee", "right_ankle",
    "left_hip", "left_knee", "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear",
    "left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe",
    "right_heel",
)
BODY25 = Skeleton("openpose_body25", _BODY25_NAMES, (), _pairs(_BODY25_NAMES))

CONVENTIONS: dict[str, Skeleton] = {s.name: s for s in (SMPL24, COCO17, BLAZEPOSE33, BODY25)}


class UnknownConventionError(ValueError):
    """Raised for a keypoint convention name that is not in ``CONVENTIONS``."""


def get_convention(name: str) -> Skeleton:
    try:
        return CONVENTIONS[name]
    except KeyError:
        raise UnknownConventionError(
            f"unknown keypoint convention {name!r}; known: {sorted(CONVENTIONS)}"
        ) from None


# --- mappings ---------------------------------------------------------------------------

# Keypoint name -> SMPL-24 joint name, for the keypoints that have an SMPL counterpart.
# Keypoints absent here have no SMPL joint (face landmarks, toes, fingers): they are not
# used by the graph's reprojection factors, only by detection/tracking.
_NAME_TO_SMPL = {
    "left_shoulder": "left_shoulder", "right_shoulder": "right_shoulder",
    "left_elbow": "left_elbow", "right_elbow": "right_elbow",
    "left_wrist": "left_wrist", "right_wrist": "right_wrist",
    "left_hip": "left_hip", "right_hip": "right_hip",
    "left_knee": "left_knee", "right_knee": "right_knee",
    "left_ankle": "left_ankle", "right_ankle": "right_ankle",
    "neck": "neck", "mid_hip": "pelvis",
}

# Documented approximations (typical offset, metres) between a detector keypoint and the
# SMPL joint it is mapped to, measured on the shipped anny24 model at rest (COCO regressor
# vs joint regressor), rounded. The graph does not use these for COCO-17: it models each
# COCO keypoint as an affine combination of two joints (``body/keypoints.py``, residuals
# 1.7-15 mm on the body). They remain the fallback sigma for conventions without such a
# regressor (BlazePose-33, BODY_25). Real SMPL places joints differently (e.g. its hips
# are at +-7 cm, anny24's at +-11 cm), so re-measure for another body model.
KEYPOINT_TO_SMPL_NOTES: dict[str, tuple[float, str]] = {
    "hip": (0.03, "COCO hip vs SMPL hip on anny24: 1.3 cm toward the midline, 1.8 cm below, "
                  "1.9 cm in front (3.0 cm)."),
    "shoulder": (0.033, "annotated shoulder sits on the acromion, above/lateral of the SMPL "
                        "glenohumeral joint (3.3 cm on anny24)."),
    "elbow": (0.015, "close to the SMPL elbow joint (1.5 cm)."),
    "wrist": (0.008, "close to the SMPL wrist joint (0.8 cm)."),
    "knee": (0.025, "on the knee surface, in front of the SMPL knee joint (2.5 cm)."),
    "ankle": (0.018, "malleolus vs. SMPL ankle centre (1.8 cm)."),
    "neck": (0.068, "OpenPose neck is the shoulder midpoint; the SMPL neck joint is 6.8 cm "
                    "higher on anny24."),
    "mid_hip": (0.034, "OpenPose mid-hip is the midpoint of the annotated hips; 3.4 cm below "
                       "the SMPL pelvis joint on anny24."),
    "unmapped": (float("nan"), "nose, eyes, ears, BlazePose mouth/hand/foot points and "
                               "BODY_25 toes/heels have no SMPL-24 joint (SMPL head and "
                               "hand/foot joints are not landmark equivalents)."),
}


def mapping_to_smpl(convention: Skeleton | str) -> tuple[np.ndarray, np.ndarray]:
    """Indices of keypoints that map to SMPL-24 joints.

    Returns:
        src_idx: (M,) keypoint indices in ``convention``.
        smpl_idx: (M,) corresponding SMPL-24 joint indices.
    """
    sk = get_convention(convention) if isinstance(convention, str) else convention
    src, dst = [], []
    for i, n in enumerate(sk.joint_names):
        if sk is SMPL24:
            src.append(i)
            dst.append(i)
        elif n in _NAME_TO_SMPL:
            src.append(i)
            dst.append(SMPL24.index(_NAME_TO_SMPL[n]))
    return np.asarray(src, dtype=np.int64), np.asarray(dst, dtype=np.int64)


def mapping_offset_m(convention: Skeleton | str) -> np.ndarray:
    """(M,) typical keypoint-to-SMPL-joint offset in metres, aligned with ``mapping_to_smpl``."""
    sk = get_convention(convention) if isinstance(convention, str) else convention
    src, _ = mapping_to_smpl(sk)
    if sk is SMPL24:
        return np.zeros(len(src))
    out = []
    for i in src:
        n = sk.joint_names[i]
        key = n.replace("left_", "").replace("right_", "")
        out.append(KEYPOINT_TO_SMPL_NOTES[key][0])
    return np.asarray(out)


def convert_keypoints(kp: np.ndarray, src: Skeleton | str, dst: Skeleton | str) -> np.ndarray:
    """Re-index keypoints between detector conventions by joint name.

    Args:
        kp: (..., J_src, D) keypoints.
    Returns:
        (..., J_dst, D) with NaN for keypoints that ``src`` lacks. BODY_25's ``neck`` and
        ``mid_hip`` are synthesised as shoulder/hip midpoints when converting *to* BODY_25.
    """
    s = get_convention(src) if isinstance(src, str) else src
    d = get_convention(dst) if isinstance(dst, str) else dst
    out = np.full(kp.shape[:-2] + (d.num_joints, kp.shape[-1]), np.nan, dtype=np.float64)
    for i, n in enumerate(d.joint_names):
        if n in s.joint_names:
            out[..., i, :] = kp[..., s.index(n), :]
        elif n in ("neck", "mid_hip") and d is BODY25:
            a, b = ("left_shoulder", "right_shoulder") if n == "neck" else ("left_hip", "right_hip")
            if a in s.joint_names and b in s.joint_names:
                out[..., i, :] = 0.5 * (kp[..., s.index(a), :] + kp[..., s.index(b), :])
    return out


# The SMPL kinematic tree: 24 joints (pelvis = 0), the layout of every joints array.
NUM_JOINTS = 24

# Local body pose (frame-independent) = axis-angle of SMPL joints 1..23 relative to parent.
NUM_BODY_POSE_JOINTS = 23
