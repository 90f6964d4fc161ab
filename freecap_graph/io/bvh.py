"""BVH motion files: a reader, a writer and vectorised forward kinematics.

Conventions (Biovision BVH, as read by Blender, MotionBuilder and bvhio):
- Column vectors; a joint's local transform is ``T(translation) @ R`` with
  ``R = R_c1 @ R_c2 @ R_c3`` for rotation channels listed ``c1 c2 c3`` (so
  ``Zrotation Xrotation Yrotation`` means ``Rz @ Rx @ Ry``: intrinsic rotations in the listed
  order). Angles are degrees. Any order and any subset of the three axes is allowed.
- Translation: the joint's ``OFFSET``; a position channel (``Xposition`` ...) *replaces* the
  matching offset component for that frame (the value is the joint's position in its
  parent's frame, not an addition to the offset). Where position channels sit among the
  rotation channels does not matter: translation always applies after rotation.
- A joint's world transform is ``W_parent @ T @ R``; the root's parent is the identity.
- ``End Site`` blocks are not joints: they are kept apart (``end_site_parents``,
  ``end_site_offsets``) and can be appended to the FK output on request.

Motion columns are the joints' channels in hierarchy (depth-first, file) order.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from freecap_graph.core.types import ShapeError
from freecap_graph.io.errors import InputError

logger = logging.getLogger(__name__)

ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
_CANONICAL = {c.lower(): c for c in ROTATION_CHANNELS + POSITION_CHANNELS}
_AXIS = {"X": 0, "Y": 1, "Z": 2}
#: joints nested deeper than this are refused (real skeletons are < 50 deep; the parser
#: recurses once per level)
MAX_DEPTH = 256


@dataclass(frozen=True, eq=False)
class BvhMotion:
    """A BVH skeleton and its motion, in file units.

    Attributes:
        joint_names: (J,) joint names in hierarchy (depth-first) order.
        parents: (J,) int64 parent index, -1 for a root. Parents precede children and the
            order is a depth-first pre-order (checked), so it matches the column layout.
        offsets: (J, 3) float64 offset of each joint from its parent, file units.
        channels: J tuples of canonical channel names (``"Zrotation"``, ``"Xposition"``...)
            in file order.
        frame_time_s: seconds per frame.
        motion: (F, C) float64 raw channel values (degrees, file units), C = total channels.
        end_site_parents: (E,) int64 joint index that owns each End Site.
        end_site_offsets: (E, 3) float64 End Site offsets from their joint, file units.
    """

    joint_names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    frame_time_s: float
    motion: np.ndarray
    end_site_parents: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    end_site_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.joint_names)
        J = len(names)
        parents = np.array(self.parents, dtype=np.int64).reshape(-1)
        offsets = np.array(self.offsets, dtype=np.float64)
        motion = np.array(self.motion, dtype=np.float64)
        es_par = np.array(self.end_site_parents, dtype=np.int64).reshape(-1)
        es_off = np.array(self.end_site_offsets, dtype=np.float64).reshape(-1, 3)
        channels = tuple(tuple(_canonical_channel(c) for c in ch) for ch in self.channels)
        if parents.shape != (J,) or offsets.shape != (J, 3) or len(channels) != J:
            raise ShapeError(f"parents/offsets/channels: expected {J} joints, got "
                             f"{parents.shape}, {offsets.shape}, {len(channels)}")
        if J == 0:
            raise ShapeError("joint_names: at least one joint is required")
        _check_preorder(parents)
        for j, ch in enumerate(channels):
            if len(set(ch)) != len(ch):
                raise ShapeError(f"channels[{j}]: repeated channel in {ch}")
        num_channels = sum(len(ch) for ch in channels)
        if motion.ndim != 2 or motion.shape[1] != num_channels:
            raise ShapeError(f"motion: expected shape (F, {num_channels}), got {motion.shape}")
        if es_par.shape[0] != es_off.shape[0] or np.any((es_par < 0) | (es_par >= J)):
            raise ShapeError("end_site_parents/end_site_offsets: inconsistent")
        if not (self.frame_time_s > 0 and math.isfinite(self.frame_time_s)):
            raise ShapeError(f"frame_time_s: must be positive, got {self.frame_time_s}")
        for a in (parents, offsets, motion, es_par, es_off):
            a.setflags(write=False)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "channels", channels)
        object.__setattr__(self, "motion", motion)
        object.__setattr__(self, "end_site_parents", es_par)
        object.__setattr__(self, "end_site_offsets", es_off)
        object.__setattr__(self, "frame_time_s", float(self.frame_time_s))

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def channel_starts(self) -> np.ndarray:
        """(J,) int64 first motion column of each joint."""
        counts = np.array([len(ch) for ch in self.channels], dtype=np.int64)
        return np.concatenate([[0], np.cumsum(counts)[:-1]])

    def forward_kinematics(self, scale: float = 1.0, include_end_sites: bool = False
                           ) -> tuple[np.ndarray, np.ndarray]:
        """World positions and rotations of every joint in every frame.

        Args:
            scale: multiplies all lengths (offsets and position channels), e.g.
                0.056444 for CMU BVH units to metres.
            include_end_sites: append the E End Sites after the J joints; an End Site's
                rotation is its joint's.

        Returns:
            positions: (F, J[+E], 3) float64 in the BVH world frame, file units x scale.
            global_rotations: (F, J[+E], 3, 3) float64 joint-to-world rotations.
        """
        F, J = self.num_frames, self.num_joints
        starts = self.channel_starts
        pos = np.empty((F, J, 3))
        rot = np.empty((F, J, 3, 3))
        for j in range(J):
            local_t = np.broadcast_to(self.offsets[j], (F, 3)).copy()
            local_r = None
            for k, ch in enumerate(self.channels[j]):
                values = self.motion[:, starts[j] + k]
                axis = _AXIS[ch[0]]
                if ch.endswith("position"):
                    local_t[:, axis] = values
                else:
                    r = _axis_rotations(axis, np.deg2rad(values))
                    local_r = r if local_r is None else local_r @ r
            if local_r is None:
                local_r = np.broadcast_to(np.eye(3), (F, 3, 3))
            p = self.parents[j]
            if p < 0:
                pos[:, j] = local_t
                rot[:, j] = local_r
            else:
                pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", rot[:, p], local_t)
                rot[:, j] = rot[:, p] @ local_r
        if include_end_sites and self.end_site_parents.size:
            ep = self.end_site_parents
            es_pos = pos[:, ep] + np.einsum("feab,eb->fea", rot[:, ep], self.end_site_offsets)
            pos = np.concatenate([pos, es_pos], axis=1)
            rot = np.concatenate([rot, rot[:, ep]], axis=1)
        return pos * scale, rot


def _axis_rotations(axis: int, angles_rad: np.ndarray) -> np.ndarray:
    """(F, 3, 3) right-handed rotations by ``angles_rad`` about x (0), y (1) or z (2)."""
    c, s = np.cos(angles_rad), np.sin(angles_rad)
    out = np.zeros(angles_rad.shape + (3, 3))
    i, k = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., k, k] = c
    out[..., i, k] = -s
    out[..., k, i] = s
    return out


def _canonical_channel(name: str) -> str:
    try:
        return _CANONICAL[str(name).lower()]
    except KeyError:
        raise ShapeError(f"unknown channel {name!r}") from None


def _check_preorder(parents: np.ndarray) -> None:
    stack: list[int] = []
    for j, p in enumerate(parents):
        if p < 0:
            stack = [j]
            continue
        if p >= j:
            raise ShapeError(f"parents[{j}] = {p}: a parent must precede its child")
        while stack and stack[-1] != p:
            stack.pop()
        if not stack:
            raise ShapeError(f"parents[{j}] = {p}: joints are not in depth-first order")
        stack.append(j)


# --- reading ----------------------------------------------------------------------------

class _Lines:
    """A cursor over the non-blank lines of the hierarchy section, split into tokens."""

    def __init__(self, path: Path, lines: list[str], end: int) -> None:
        self.path = path
        self.rows = [(i + 1, ln.split()) for i, ln in enumerate(lines[:end]) if ln.strip()]
        self.i = 0
        self.last_line = end  # line number reported when the section ends early

    def error(self, lineno: int, reason: str) -> InputError:
        return InputError(self.path, f"line {lineno}", reason)

    def next(self, what: str) -> tuple[int, list[str]]:
        if self.i >= len(self.rows):
            raise self.error(self.last_line, f"hierarchy ends early: expected {what}")
        row = self.rows[self.i]
        self.i += 1
        return row

    def peek(self) -> tuple[int, list[str]] | None:
        return self.rows[self.i] if self.i < len(self.rows) else None

    def expect_brace(self, lineno: int, tokens: list[str], opener: str) -> None:
        """An opening brace either ends the header line or stands on the next line."""
        if tokens and tokens[-1] == "{":
            return
        ln, tok = self.next(f"'{{' after {opener}")
        if tok != ["{"]:
            raise self.error(ln, f"expected '{{' after {opener} (line {lineno}), got "
                                 f"{' '.join(tok)!r}")

    def floats(self, lineno: int, tokens: list[str], n: int, what: str) -> list[float]:
        if len(tokens) != n:
            raise self.error(lineno, f"{what}: expected {n} numbers, got {len(tokens)}")
        try:
            vals = [float(t) for t in tokens]
        except ValueError:
            raise self.error(lineno, f"{what}: not a number in {' '.join(tokens)!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise self.error(lineno, f"{what}: NaN/inf not allowed")
        return vals


@dataclass
class _Tree:
    names: list[str]
    parents: list[int]
    offsets: list[list[float]]
    channels: list[tuple[str, ...]]
    es_parents: list[int]
    es_offsets: list[list[float]]


def _is_count(token: str) -> bool:
    """A non-negative decimal integer in ASCII digits (``str.isdigit`` also takes ``²``)."""
    return token.isascii() and token.isdigit()


def _parse_joint(cur: _Lines, tree: _Tree, lineno: int, tokens: list[str], parent: int,
                 depth: int = 0) -> None:
    """Parse a ROOT/JOINT block whose header line (``tokens``) has been read."""
    kind = tokens[0]
    if depth > MAX_DEPTH:
        raise cur.error(lineno, f"joints nested more than {MAX_DEPTH} deep")
    name_tokens = tokens[1:-1] if tokens[-1] == "{" else tokens[1:]
    if not name_tokens:
        raise cur.error(lineno, f"{kind} without a name")
    name = " ".join(name_tokens)
    cur.expect_brace(lineno, tokens, f"{kind} {name}")
    j = len(tree.names)
    tree.names.append(name)
    tree.parents.append(parent)

    ln, tok = cur.next(f"OFFSET of {name}")
    if tok[0].upper() != "OFFSET":
        raise cur.error(ln, f"expected OFFSET of joint {name!r}, got {tok[0]!r}")
    tree.offsets.append(cur.floats(ln, tok[1:], 3, "OFFSET"))

    channels: tuple[str, ...] = ()
    nxt = cur.peek()
    if nxt is not None and nxt[1][0].upper() == "CHANNELS":
        ln, tok = cur.next("CHANNELS")
        if len(tok) < 2 or not _is_count(tok[1]):
            raise cur.error(ln, "CHANNELS: expected a channel count")
        count = int(tok[1])
        if len(tok) - 2 != count:
            raise cur.error(ln, f"CHANNELS: count says {count}, {len(tok) - 2} names follow")
        try:
            channels = tuple(_canonical_channel(c) for c in tok[2:])
        except ShapeError as e:
            raise cur.error(ln, f"CHANNELS: {e}") from None
        if len(set(channels)) != len(channels):
            raise cur.error(ln, f"CHANNELS: repeated channel in {' '.join(tok[2:])}")
    tree.channels.append(channels)

    while True:
        ln, tok = cur.next(f"'}}' closing joint {name!r}")
        head = tok[0].upper()
        if head == "}":
            if len(tok) != 1:
                raise cur.error(ln, f"unexpected text after '}}': {' '.join(tok[1:])!r}")
            return
        if head == "JOINT":
            _parse_joint(cur, tree, ln, tok, j, depth + 1)
        elif head == "END":
            if len(tok) < 2 or tok[1].upper() != "SITE":
                raise cur.error(ln, f"expected 'End Site', got {' '.join(tok)!r}")
            cur.expect_brace(ln, tok, "End Site")
            ln2, tok2 = cur.next("OFFSET of End Site")
            if tok2[0].upper() != "OFFSET":
                raise cur.error(ln2, f"expected OFFSET in End Site, got {tok2[0]!r}")
            tree.es_offsets.append(cur.floats(ln2, tok2[1:], 3, "OFFSET"))
            tree.es_parents.append(j)
            ln3, tok3 = cur.next("'}' closing End Site")
            if tok3 != ["}"]:
                raise cur.error(ln3, f"expected '}}' closing End Site, got {' '.join(tok3)!r}")
        else:
            raise cur.error(ln, f"expected JOINT, End Site or '}}' in joint {name!r}, got "
                                f"{tok[0]!r}")


def _header_value(path: Path, lines: list[str], start: int, key: str) -> tuple[int, str]:
    """Find the next non-blank line from index ``start``; it must begin with ``key``."""
    i = start
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines):
        raise InputError(path, f"line {len(lines)}", f"file ends before '{key}'")
    text = lines[i].strip()
    if not text.lower().startswith(key.lower()):
        raise InputError(path, f"line {i + 1}", f"expected '{key}', got {text[:40]!r}")
    return i, text[len(key):].strip()


def _parse_motion_rows(path: Path, lines: list[str], first: int, num_frames: int,
                       num_channels: int) -> np.ndarray:
    """Parse ``num_frames`` rows of ``num_channels`` numbers starting at line index ``first``."""
    rows: list[list[str]] = []
    linenos: list[int] = []
    for i in range(first, len(lines)):
        tok = lines[i].split()
        if not tok:
            continue
        if len(tok) != num_channels:
            raise InputError(path, f"line {i + 1}", f"motion row {len(rows) + 1}: expected "
                                                    f"{num_channels} values, got {len(tok)}")
        rows.append(tok)
        linenos.append(i + 1)
    if len(rows) != num_frames:
        where = linenos[-1] if linenos else first
        kind = "truncated" if len(rows) < num_frames else "too many motion rows"
        raise InputError(path, f"line {where}", f"{kind}: 'Frames: {num_frames}' but "
                                                f"{len(rows)} motion rows")
    if num_frames == 0:
        return np.zeros((0, num_channels))
    try:
        motion = np.array(rows, dtype=np.float64)
    except ValueError:
        motion = None
    if motion is None or not np.all(np.isfinite(motion)):
        for lineno, tok in zip(linenos, rows):  # slow path: find the bad line
            for k, t in enumerate(tok):
                try:
                    v = float(t)
                except ValueError:
                    raise InputError(path, f"line {lineno}", f"column {k + 1}: not a "
                                                             f"number: {t!r}") from None
                if not math.isfinite(v):
                    raise InputError(path, f"line {lineno}", f"column {k + 1}: {t} "
                                                             f"(NaN/inf not allowed)")
        # every value is a finite Python float that numpy did not parse (e.g. "1_0")
        motion = np.array([[float(t) for t in tok] for tok in rows], dtype=np.float64)
    return motion


def read_bvh(path: str | Path) -> BvhMotion:
    """Read a BVH file.

    Args:
        path: the ``.bvh`` file (UTF-8 or Latin-1 text; CRLF line ends are fine).

    Returns:
        The skeleton and raw motion; call ``forward_kinematics`` for world positions.

    Raises:
        InputError: naming the line, for a missing HIERARCHY or MOTION section, a
            malformed joint block, an unknown or repeated channel, a bad number, a
            ``Frames:`` count that does not match the motion rows (truncated file), or a
            motion row with the wrong number of columns.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise InputError(p, "path", "file not found") from None
    except OSError as e:
        raise InputError(p, "path", f"cannot read ({e.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    lines = text.splitlines()

    first = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    if first is None:
        raise InputError(p, "line 1", "empty file: expected 'HIERARCHY'")
    if lines[first].split()[0].upper() != "HIERARCHY":
        raise InputError(p, f"line {first + 1}", f"expected 'HIERARCHY', got "
                                                 f"{lines[first].strip()[:40]!r}")
    motion_idx = next((i for i in range(first + 1, len(lines))
                       if lines[i].split()[:1] and lines[i].split()[0].upper() == "MOTION"),
                      None)
    if motion_idx is None:
        raise InputError(p, f"line {len(lines)}", "no MOTION section")

    cur = _Lines(p, lines, motion_idx)
    cur.i = 1  # skip HIERARCHY
    cur.last_line = motion_idx + 1
    tree = _Tree([], [], [], [], [], [])
    while cur.peek() is not None:
        ln, tok = cur.next("ROOT")
        if tok[0].upper() != "ROOT":
            raise cur.error(ln, f"expected ROOT, got {tok[0]!r}")
        _parse_joint(cur, tree, ln, tok, -1)
    if not tree.names:
        raise InputError(p, f"line {motion_idx + 1}", "HIERARCHY has no ROOT joint")

    i_frames, v_frames = _header_value(p, lines, motion_idx + 1, "Frames:")
    if not _is_count(v_frames):
        raise InputError(p, f"line {i_frames + 1}", f"Frames: expected a non-negative "
                                                    f"integer, got {v_frames!r}")
    num_frames = int(v_frames)
    i_time, v_time = _header_value(p, lines, i_frames + 1, "Frame Time:")
    try:
        frame_time_s = float(v_time)
    except ValueError:
        frame_time_s = float("nan")
    if not (math.isfinite(frame_time_s) and frame_time_s > 0):
        raise InputError(p, f"line {i_time + 1}", f"Frame Time: expected a positive number, "
                                                  f"got {v_time!r}")
    num_channels = sum(len(c) for c in tree.channels)
    motion = _parse_motion_rows(p, lines, i_time + 1, num_frames, num_channels)

    out = BvhMotion(tuple(tree.names), np.array(tree.parents), np.array(tree.offsets),
                    tuple(tree.channels), frame_time_s, motion,
                    np.array(tree.es_parents, dtype=np.int64),
                    np.array(tree.es_offsets, dtype=np.float64).reshape(-1, 3))
    logger.debug("%s: %d joints, %d channels, %d frames at %.4g s", p, out.num_joints,
                 num_channels, num_frames, frame_time_s)
    return out


# --- writing ----------------------------------------------------------------------------

def write_bvh(path: str | Path, motion: BvhMotion, decimals: int = 6) -> None:
    """Write a ``BvhMotion`` as a BVH file (tab-indented, one frame per line).

    Args:
        path: output file.
        motion: skeleton and motion; its joint order is the file's hierarchy order.
        decimals: digits after the decimal point for offsets and motion values.
    """
    fmt = f"{{:.{decimals}f}}"
    children: list[list[int]] = [[] for _ in range(motion.num_joints)]
    for j, p in enumerate(motion.parents):
        if p >= 0:
            children[p].append(j)
    sites: list[list[int]] = [[] for _ in range(motion.num_joints)]
    for e, j in enumerate(motion.end_site_parents):
        sites[j].append(e)

    out: list[str] = ["HIERARCHY"]

    def vec(v) -> str:
        return " ".join(fmt.format(x) for x in v)

    def joint(j: int, depth: int) -> None:
        ind = "\t" * depth
        kind = "ROOT" if motion.parents[j] < 0 else "JOINT"
        out.append(f"{ind}{kind} {motion.joint_names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {vec(motion.offsets[j])}")
        ch = motion.channels[j]
        out.append(f"{ind}\tCHANNELS {len(ch)}" + "".join(f" {c}" for c in ch))
        for c in children[j]:
            joint(c, depth + 1)
        for e in sites[j]:
            out.extend([f"{ind}\tEnd Site", f"{ind}\t{{",
                        f"{ind}\t\tOFFSET {vec(motion.end_site_offsets[e])}", f"{ind}\t}}"])
        out.append(f"{ind}}}")

    for j in np.flatnonzero(motion.parents < 0):
        joint(int(j), 0)
    out += ["MOTION", f"Frames: {motion.num_frames}",
            f"Frame Time: {motion.frame_time_s:.9g}"]
    out += [vec(row) for row in motion.motion]
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")
