"""The one module that encodes GTSAM keys.

GTSAM keys are 64-bit integers; a ``gtsam.Symbol`` puts a character in the top 8 bits and
an index in the low 56. We keep that layout (so ``gtsam.DefaultKeyFormatter`` prints them
readably) and pack our indices into the 56 bits:

- camera pose ``wTc(c, t)``:  char ``'x'``, index = c << 32 | t        (c < 2^16, t < 2^32)
- joint ``wPj(p, j, t)``:     char ``'l'``, index = p << 40 | j << 32 | t (p < 2^16, j < 2^8)
- velocity of a joint (if used): char ``'v'``, same packing as joints.
- camera twist (constant-velocity camera model): char ``'w'``, same packing as cameras.
- detector landmark ``wPk(p, k, t)`` (a keypoint as a combination of joints): char ``'k'``,
  same packing as joints with the keypoint index in place of the joint.
- a person's LiDAR offset ``o(p, t)`` (``lidar.person_offset``): char ``'o'``, packed as
  joint 0 of that person.

``t`` is a frame index on the state grid of the graph (see ``factors/timing.py``), not a
timestamp.
"""

from __future__ import annotations

from typing import NamedTuple

_CHAR_SHIFT = 56
_INDEX_MASK = (1 << _CHAR_SHIFT) - 1
_T_BITS = 32
_T_MASK = (1 << _T_BITS) - 1

CAMERA_CHAR = "x"
JOINT_CHAR = "l"
VELOCITY_CHAR = "v"
CAMERA_VELOCITY_CHAR = "w"
LANDMARK_CHAR = "k"
OFFSET_CHAR = "o"


class KeyError_(ValueError):
    """An index is out of the range the key layout can hold."""


def _sym(char: str, index: int) -> int:
    return (ord(char) << _CHAR_SHIFT) | index


def _check(name: str, v: int, bits: int) -> None:
    if not 0 <= v < (1 << bits):
        raise KeyError_(f"{name}={v} out of range [0, 2^{bits})")


def camera_key(c: int, t: int) -> int:
    """Key of camera ``c``'s pose at state frame ``t``."""
    _check("c", c, 16)
    _check("t", t, _T_BITS)
    return _sym(CAMERA_CHAR, (c << _T_BITS) | t)


def camera_velocity_key(c: int, t: int) -> int:
    """Key of camera ``c``'s body-frame twist (Vector6, [omega; v]) at state frame ``t``."""
    _check("c", c, 16)
    _check("t", t, _T_BITS)
    return _sym(CAMERA_VELOCITY_CHAR, (c << _T_BITS) | t)


def joint_key(p: int, j: int, t: int) -> int:
    """Key of joint ``j`` of person ``p`` at state frame ``t``."""
    _check("p", p, 16)
    _check("j", j, 8)
    _check("t", t, _T_BITS)
    return _sym(JOINT_CHAR, (p << 40) | (j << _T_BITS) | t)


def _key_table(char: str, p: int, t_idx, n: int, name: str) -> list[list[int]]:
    """``table[i][m]``: key of index ``m`` (< n) of person ``p`` at state ``t_idx[i]``
    under ``char``'s joint-style packing, range-checked once."""
    t_list = [int(t) for t in t_idx]
    _check("p", p, 16)
    _check(name, n - 1, 8)
    for t in (min(t_list, default=0), max(t_list, default=0)):
        _check("t", t, _T_BITS)
    base = (ord(char) << _CHAR_SHIFT) | (p << 40)
    return [[base | (m << _T_BITS) | t for m in range(n)] for t in t_list]


def joint_key_table(p: int, t_idx, num_joints: int = 24) -> list[list[int]]:
    """``table[i][j] == joint_key(p, j, t_idx[i])`` for every state in ``t_idx``, as plain
    ints (range-checked once; building graphs calls ``joint_key`` hundreds of thousands
    of times)."""
    return _key_table(JOINT_CHAR, p, t_idx, num_joints, "j")


def landmark_key(p: int, k: int, t: int) -> int:
    """Key of detector keypoint ``k`` of person ``p`` at state frame ``t``."""
    _check("p", p, 16)
    _check("k", k, 8)
    _check("t", t, _T_BITS)
    return _sym(LANDMARK_CHAR, (p << 40) | (k << _T_BITS) | t)


def landmark_key_table(p: int, t_idx, num_keypoints: int) -> list[list[int]]:
    """``table[i][k] == landmark_key(p, k, t_idx[i])``, as plain ints (range-checked once,
    like ``joint_key_table``)."""
    return _key_table(LANDMARK_CHAR, p, t_idx, num_keypoints, "k")


def offset_keys(p: int, t_idx) -> list[int]:
    """Keys of person ``p``'s LiDAR offsets at states ``t_idx``."""
    return [row[0] for row in _key_table(OFFSET_CHAR, p, t_idx, 1, "j")]


def velocity_key(p: int, j: int, t: int) -> int:
    _check("p", p, 16)
    _check("j", j, 8)
    _check("t", t, _T_BITS)
    return _sym(VELOCITY_CHAR, (p << 40) | (j << _T_BITS) | t)


class DecodedKey(NamedTuple):
    kind: str  # "camera" | "camera_velocity" | "joint" | "velocity" | "landmark" | "offset"
    c: int | None
    p: int | None
    j: int | None
    t: int


def decode(key: int) -> DecodedKey:
    """Inverse of the key constructors."""
    ch = chr(key >> _CHAR_SHIFT)
    idx = key & _INDEX_MASK
    t = idx & _T_MASK
    if ch in (CAMERA_CHAR, CAMERA_VELOCITY_CHAR):
        return DecodedKey("camera" if ch == CAMERA_CHAR else "camera_velocity", idx >> _T_BITS,
                          None, None, t)
    if ch in (JOINT_CHAR, VELOCITY_CHAR, LANDMARK_CHAR, OFFSET_CHAR):
        kind = {JOINT_CHAR: "joint", VELOCITY_CHAR: "velocity", LANDMARK_CHAR: "landmark",
                OFFSET_CHAR: "offset"}[ch]
        return DecodedKey(kind, None, idx >> 40, (idx >> _T_BITS) & 0xFF, t)
    raise KeyError_(f"key {key} (char {ch!r}) is not a freecap-graph key")
