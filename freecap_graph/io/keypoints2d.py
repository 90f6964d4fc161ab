"""Importers for 2D keypoint detections: OpenPose per-frame JSON and COCO keypoint results.

Both produce a ``Keypoints2DSequence``: per frame, a tuple of ``Detection2D`` (a ragged list
of people, in file order). Pixel coordinates are kept as written by the detector
(origin at the top-left pixel corner for OpenPose and COCO alike).

OpenPose COCO-18 output is converted to ``coco17`` (the neck, which OpenPose defines as the
shoulder midpoint, is dropped and the rest reordered), because the project's conventions
(``freecap_graph.core.skeleton``) know ``coco17`` and ``openpose_body25`` but no COCO-18.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from freecap_graph.core.skeleton import BODY25, COCO17, get_convention
from freecap_graph.core.types import ShapeError
from freecap_graph.io.errors import InputError

logger = logging.getLogger(__name__)

# OpenPose COCO-18 index of each COCO-17 keypoint (nose, l_eye, r_eye, l_ear, r_ear,
# l_shoulder, r_shoulder, l_elbow, r_elbow, l_wrist, r_wrist, l_hip, r_hip, l_knee, r_knee,
# l_ankle, r_ankle). COCO-18 order: nose, neck, r_sho, r_elb, r_wri, l_sho, l_elb, l_wri,
# r_hip, r_knee, r_ank, l_hip, l_knee, l_ank, r_eye, l_eye, r_ear, l_ear.
COCO18_TO_COCO17 = np.array([0, 15, 14, 17, 16, 5, 2, 6, 3, 7, 4, 11, 8, 12, 9, 13, 10])

_NUM_BODY25 = BODY25.num_joints  # 25
_NUM_COCO18 = 18
_NUM_COCO17 = COCO17.num_joints  # 17
_COCO_PERSON_CATEGORY = 1


@dataclass(frozen=True, eq=False)
class Detection2D:
    """One detected person in one image.

    Attributes:
        keypoints_px: (K, 3) float64, columns x_px, y_px, confidence. A keypoint the
            detector did not find has confidence 0 (OpenPose writes 0, 0, 0).
        score: detection score. COCO results carry it; for OpenPose it is the mean
            confidence of the keypoints with confidence > 0 (0 when there are none).
        track_id: tracker id, -1 when the source has none.
        bbox_xyxy: (4,) float64 box x_min, y_min, x_max, y_max in pixels. From the file
            when it has one (COCO ``bbox``), else the extent of the keypoints with
            confidence > 0; NaN when no keypoint is visible.
    """

    keypoints_px: np.ndarray
    score: float
    track_id: int
    bbox_xyxy: np.ndarray

    def __post_init__(self) -> None:
        kp = np.array(self.keypoints_px, dtype=np.float64)
        if kp.ndim != 2 or kp.shape[1] != 3:
            raise ShapeError(f"keypoints_px: expected shape (K, 3), got {kp.shape}")
        box = np.array(self.bbox_xyxy, dtype=np.float64)
        if box.shape != (4,):
            raise ShapeError(f"bbox_xyxy: expected shape (4,), got {box.shape}")
        kp.setflags(write=False)
        box.setflags(write=False)
        object.__setattr__(self, "keypoints_px", kp)
        object.__setattr__(self, "bbox_xyxy", box)
        object.__setattr__(self, "score", float(self.score))
        object.__setattr__(self, "track_id", int(self.track_id))

    @property
    def num_keypoints(self) -> int:
        return self.keypoints_px.shape[0]


@dataclass(frozen=True, eq=False)
class Keypoints2DSequence:
    """2D detections of one camera over a sequence of frames.

    Attributes:
        convention: keypoint convention name (``freecap_graph.core.skeleton``), e.g.
            ``"openpose_body25"`` or ``"coco17"``.
        frame_ids: (F,) int64 frame numbers, strictly increasing (OpenPose: the number in
            the file name; COCO: the ``image_id``).
        detections: F tuples, one per frame, each holding that frame's ``Detection2D`` in
            file order (possibly empty).
    """

    convention: str
    frame_ids: np.ndarray
    detections: tuple[tuple[Detection2D, ...], ...]

    def __post_init__(self) -> None:
        k = get_convention(self.convention).num_joints
        ids = np.array(self.frame_ids, dtype=np.int64)
        if ids.ndim != 1:
            raise ShapeError(f"frame_ids: expected shape (F,), got {ids.shape}")
        if ids.size > 1 and not np.all(ids[1:] > ids[:-1]):  # np.diff wraps at int64
            raise ShapeError("frame_ids: must be strictly increasing")
        dets = tuple(tuple(frame) for frame in self.detections)
        if len(dets) != ids.size:
            raise ShapeError(f"detections: expected {ids.size} frames, got {len(dets)}")
        for t, frame in enumerate(dets):
            for d in frame:
                if d.num_keypoints != k:
                    raise ShapeError(f"detections[{t}]: expected {k} keypoints for "
                                     f"{self.convention}, got {d.num_keypoints}")
        ids.setflags(write=False)
        object.__setattr__(self, "frame_ids", ids)
        object.__setattr__(self, "detections", dets)

    @property
    def num_frames(self) -> int:
        return int(self.frame_ids.size)

    @property
    def num_detections(self) -> int:
        return sum(len(frame) for frame in self.detections)


# --- shared helpers ---------------------------------------------------------------------

def _load_json(path: Path):
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, "path", "file not found") from None
    except UnicodeDecodeError as e:
        raise InputError(path, "json", f"not UTF-8 text (byte {e.start})") from None
    except OSError as e:
        raise InputError(path, "path", f"cannot read ({e.strerror})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        # The parser stops at the end of the text, or inside a string that never ends.
        ends_early = e.pos >= len(text.rstrip()) or e.msg.startswith("Unterminated string")
        what = "truncated" if ends_early else "corrupt"
        raise InputError(path, "json", f"{what} JSON at line {e.lineno} column {e.colno}: "
                                       f"{e.msg}") from None


def _is_finite_number(v) -> bool:
    """A JSON number (not a bool) that is finite as a float (a huge integer is not)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer beyond float range
        return False


def _keypoint_array(path: Path, field: str, values, num_keypoints_allowed: dict[int, str]
                    ) -> np.ndarray:
    """Validate a flat [x, y, c, ...] list and return it as (K, 3) float64."""
    if not isinstance(values, list):
        raise InputError(path, field, f"expected a list of numbers, got {type(values).__name__}")
    if len(values) % 3 != 0 or len(values) // 3 not in num_keypoints_allowed:
        want = " or ".join(f"{3 * k} ({name})" for k, name in num_keypoints_allowed.items())
        raise InputError(path, field, f"expected {want} values, got {len(values)}")
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(path, f"{field}[{i}]", f"expected a number, got {v!r}")
        if not _is_finite_number(v):
            if isinstance(v, float):
                raise InputError(path, f"{field}[{i}]", f"value is {v} (NaN/inf not allowed)")
            raise InputError(path, f"{field}[{i}]", f"an integer of {len(str(abs(v)))} digits "
                                                    "(beyond float range)")
    kp = np.asarray(values, dtype=np.float64).reshape(-1, 3)
    bad = np.flatnonzero(kp[:, 2] < 0)
    if bad.size:
        raise InputError(path, f"{field}[{3 * bad[0] + 2}]",
                         f"confidence must be >= 0, got {kp[bad[0], 2]}")
    return kp


def _bbox_from_keypoints(kp: np.ndarray) -> np.ndarray:
    vis = kp[:, 2] > 0
    if not np.any(vis):
        return np.full(4, np.nan)
    xy = kp[vis, :2]
    return np.concatenate([xy.min(axis=0), xy.max(axis=0)])


def _int_field(path: Path, field: str, v) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(path, field, f"expected an integer, got {v!r}")
    if not -(2**63) <= v < 2**63:
        raise InputError(path, field, f"integer {v} out of the int64 range")
    return v


# --- OpenPose ---------------------------------------------------------------------------

_OPENPOSE_SUFFIX = "_keypoints.json"
_LAST_NUMBER = re.compile(r"(\d+)(?!.*\d)")


def _openpose_frame_number(path: Path) -> int:
    stem = path.name[: -len(_OPENPOSE_SUFFIX)]
    m = _LAST_NUMBER.search(stem)
    if m is None:
        raise InputError(path, "file name", f"no frame number in {path.name!r} (expected e.g. "
                                            f"'video_000000000012{_OPENPOSE_SUFFIX}')")
    n = int(m.group(1))
    if n >= 2**63:
        raise InputError(path, "file name", f"frame number {n} is out of the int64 range")
    return n


def _openpose_track_id(path: Path, field: str, person_id) -> int:
    # OpenPose writes "person_id": [-1] (a list) by default; some versions write an int.
    if isinstance(person_id, list):
        if len(person_id) == 0:
            return -1
        person_id = person_id[0]
    return _int_field(path, field, person_id)


def read_openpose_folder(folder: str | Path) -> Keypoints2DSequence:
    """Read an OpenPose ``--write_json`` folder of per-frame ``*_keypoints.json`` files.

    Each file holds ``{"people": [{"pose_keypoints_2d": [x, y, c, ...], ...}, ...]}``. The
    layout is found from the list length: 75 values = BODY_25 (``openpose_body25``), 54 =
    COCO-18, converted to ``coco17``. All people in the folder must share one layout.
    Frames are ordered by the last number in the file name.

    Args:
        folder: the folder holding the JSON files (other files are ignored).

    Returns:
        The detections, one tuple per file. A folder in which nobody is ever detected
        gives ``openpose_body25`` (logged as a warning): nothing tells the layout apart.

    Raises:
        InputError: missing folder, no ``*_keypoints.json`` file, two files with the same
            frame number, truncated or corrupt JSON, wrong keypoint count, NaN/inf, mixed
            layouts.
    """
    root = Path(folder)
    if not root.is_dir():
        raise InputError(root, "path", "not a directory")
    files = [p for p in root.iterdir() if p.name.endswith(_OPENPOSE_SUFFIX) and p.is_file()]
    if not files:
        raise InputError(root, "path", f"no *{_OPENPOSE_SUFFIX} files")
    numbered = sorted(((_openpose_frame_number(p), p) for p in files), key=lambda x: x[0])
    for (n0, p0), (n1, p1) in itertools.pairwise(numbered):
        if n0 == n1:
            raise InputError(p1, "file name", f"frame number {n1} also used by {p0.name}")

    layouts = {_NUM_BODY25: "BODY_25", _NUM_COCO18: "COCO-18"}
    layout_k: int | None = None
    layout_file: Path | None = None
    frames: list[tuple[Detection2D, ...]] = []
    for _, path in numbered:
        doc = _load_json(path)
        if not isinstance(doc, dict) or "people" not in doc:
            raise InputError(path, "people", "missing (not an OpenPose keypoint file)")
        people = doc["people"]
        if not isinstance(people, list):
            raise InputError(path, "people", f"expected a list, got {type(people).__name__}")
        dets = []
        for i, person in enumerate(people):
            field = f"people[{i}].pose_keypoints_2d"
            if not isinstance(person, dict) or "pose_keypoints_2d" not in person:
                raise InputError(path, field, "missing")
            kp = _keypoint_array(path, field, person["pose_keypoints_2d"], layouts)
            if layout_k is None:
                layout_k, layout_file = kp.shape[0], path
            elif kp.shape[0] != layout_k:
                raise InputError(path, field, f"{layouts[kp.shape[0]]} layout, but "
                                              f"{layout_file.name} is {layouts[layout_k]}")
            track_id = _openpose_track_id(path, f"people[{i}].person_id",
                                          person.get("person_id", -1))
            if kp.shape[0] == _NUM_COCO18:
                kp = kp[COCO18_TO_COCO17]
            conf = kp[:, 2]
            score = float(conf[conf > 0].mean()) if np.any(conf > 0) else 0.0
            dets.append(Detection2D(kp, score, track_id, _bbox_from_keypoints(kp)))
        frames.append(tuple(dets))

    if layout_k is None:
        logger.warning("%s: no person detected in %d files; assuming BODY_25", root, len(files))
    convention = COCO17.name if layout_k == _NUM_COCO18 else BODY25.name
    frame_ids = np.array([n for n, _ in numbered], dtype=np.int64)
    logger.debug("%s: %d frames, %d detections (%s)", root, len(frames),
                 sum(map(len, frames)), convention)
    return Keypoints2DSequence(convention, frame_ids, tuple(frames))


# --- COCO keypoint results --------------------------------------------------------------

def read_coco_results(json_path: str | Path) -> Keypoints2DSequence:
    """Read a COCO keypoint-detection results file (the format COCO's evaluator takes).

    The file is a JSON list of ``{"image_id": int, "category_id": 1, "keypoints": [51
    numbers], "score": float}`` with optional ``"track_id": int`` and ``"bbox": [x, y, w,
    h]``. The third value of each keypoint triple is used as its confidence.

    Args:
        json_path: the results file.

    Returns:
        ``coco17`` detections; ``frame_ids`` are the distinct ``image_id`` values in
        increasing order (an image without any result does not appear), detections within
        a frame in file order.

    Raises:
        InputError: truncated or corrupt JSON, a missing field, a category other than
            person (1), a keypoint list that is not 51 numbers, NaN/inf values.
    """
    path = Path(json_path)
    doc = _load_json(path)
    if not isinstance(doc, list):
        raise InputError(path, "top level", f"expected a list of results, got "
                                            f"{type(doc).__name__}")
    by_image: dict[int, list[Detection2D]] = {}
    for i, r in enumerate(doc):
        p = f"[{i}]"
        if not isinstance(r, dict):
            raise InputError(path, p, f"expected an object, got {type(r).__name__}")
        for key in ("image_id", "category_id", "keypoints", "score"):
            if key not in r:
                raise InputError(path, f"{p}.{key}", "missing")
        image_id = _int_field(path, f"{p}.image_id", r["image_id"])
        category = _int_field(path, f"{p}.category_id", r["category_id"])
        if category != _COCO_PERSON_CATEGORY:
            raise InputError(path, f"{p}.category_id",
                             f"expected {_COCO_PERSON_CATEGORY} (person), got {category}")
        kp = _keypoint_array(path, f"{p}.keypoints", r["keypoints"], {_NUM_COCO17: "COCO-17"})
        score = r["score"]
        if not _is_finite_number(score):
            raise InputError(path, f"{p}.score", f"expected a finite number, got {score!r}")
        track_id = _int_field(path, f"{p}.track_id", r.get("track_id", -1))
        if "bbox" in r:
            box = r["bbox"]
            ok = isinstance(box, list) and len(box) == 4 and all(map(_is_finite_number, box))
            if not ok or box[2] < 0 or box[3] < 0:
                raise InputError(path, f"{p}.bbox", f"expected [x, y, w, h] with finite "
                                                    f"numbers and w, h >= 0, got {box!r}")
            bbox = np.array([box[0], box[1], box[0] + box[2], box[1] + box[3]], dtype=float)
        else:
            bbox = _bbox_from_keypoints(kp)
        by_image.setdefault(image_id, []).append(Detection2D(kp, score, track_id, bbox))

    frame_ids = np.array(sorted(by_image), dtype=np.int64)
    frames = tuple(tuple(by_image[int(f)]) for f in frame_ids)
    logger.debug("%s: %d images, %d detections", path, len(frames), len(doc))
    return Keypoints2DSequence(COCO17.name, frame_ids, frames)
