"""Camera intrinsics of a recording: a calibration file, ``fx fy cx cy``, or a field of view.

Accepted calibration files (YAML or JSON):
- OpenCV ``cv2.FileStorage`` output (``%YAML:1.0``, ``!!opencv-matrix`` nodes with
  ``rows``/``cols``/``data``), keys ``camera_matrix`` or ``K`` and
  ``distortion_coefficients``, ``dist_coeffs``, ``dist`` or ``D``;
- ROS ``camera_calibration`` YAML (the same keys, plain ``rows``/``cols``/``data`` maps,
  ``image_width``/``image_height``, ``distortion_model``);
- plain YAML/JSON with ``K`` as a 3x3 nested list (or 9 numbers).

Distortion is OpenCV's (k1, k2, p1, p2, k3): 4 coefficients are padded with zeros, more than
5 (the rational model) are cut to 5 with a warning. A fisheye/equidistant model is refused.

A calibration that names its image size (``image_width``/``image_height``, ``width``/
``height``, ``resolution`` or ``image_size`` as [w, h]) made at another resolution is scaled
to the video's when the aspect ratios match (pixel centres kept: c' = (c + 0.5) s - 0.5).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from freecap_graph.core.types import CameraIntrinsics, ShapeError
from freecap_graph.io.errors import InputError

logger = logging.getLogger(__name__)

K_KEYS = ("camera_matrix", "K", "intrinsic_matrix", "cameraMatrix")
DIST_KEYS = ("distortion_coefficients", "dist_coeffs", "dist", "D", "distCoeffs")
NUM_DIST = 5
# Relative aspect-ratio difference under which a calibration is scaled to the video's size
# (1920x1088 against 1920x1080 is 0.74 %: a crop, not a scale, so it is refused).
ASPECT_RTOL = 2e-3
FISHEYE_MODELS = ("equidistant", "fisheye", "kannala_brandt")


@dataclass(frozen=True)
class LoadedIntrinsics:
    """Intrinsics for one camera, with where they came from.

    Attributes:
        intrinsics: K, dist and the image size (the video's, as displayed).
        approximate: True when made from a field of view (no calibration).
        source: a short description (``"calib/phone1.yaml (scaled from 1280x720)"``).
    """

    intrinsics: CameraIntrinsics
    approximate: bool
    source: str


class _CalibLoader(yaml.SafeLoader):
    """SafeLoader that reads OpenCV's ``!!opencv-matrix`` nodes as plain maps."""


def _opencv_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> dict:
    return loader.construct_mapping(node, deep=True)


for _tag in ("tag:yaml.org,2002:opencv-matrix", "!opencv-matrix"):
    _CalibLoader.add_constructor(_tag, _opencv_matrix)


def load_intrinsics(spec: str | os.PathLike | Mapping, width_px: int, height_px: int,
                    base: str | os.PathLike | None = None) -> LoadedIntrinsics:
    """Intrinsics for a ``width_px`` x ``height_px`` camera from a manifest's ``intrinsics``.

    Args:
        spec: a calibration file path (relative to ``base``), a mapping
            ``{fx, fy, cx, cy}`` (+ optional ``dist``), or ``{hfov_deg}`` (approximate).
        width_px, height_px: the video's size as displayed.
        base: the manifest's folder; named in errors about a mapping.

    Raises:
        InputError: naming the file (or the manifest's folder) and the field.
    """
    where = Path(base) if base is not None else Path(".")
    if isinstance(spec, Mapping):
        return _from_mapping(spec, width_px, height_px, where)
    path = Path(spec).expanduser()
    if not path.is_absolute() and base is not None:
        path = Path(base) / path
    return _from_file(path, width_px, height_px)


def _number(where: Path, name: str, value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an int beyond float
        raise InputError(where, name, f"not a number: {value!r}") from None
    if not math.isfinite(x):
        raise InputError(where, name, f"not finite: {value!r}")
    return x


def _from_mapping(spec: Mapping, width_px: int, height_px: int,
                  where: Path) -> LoadedIntrinsics:
    if "hfov_deg" in spec:
        hfov = _number(where, "intrinsics.hfov_deg", spec["hfov_deg"])
        if not 1.0 < hfov < 179.0:
            raise InputError(where, "intrinsics.hfov_deg", f"{hfov} is not in (1, 179) deg")
        intr = CameraIntrinsics.from_fov(width_px, height_px, hfov)
        return LoadedIntrinsics(intr, True, f"hfov_deg {hfov:g} (approximate)")
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in spec]
    if missing:
        raise InputError(where, "intrinsics", f"missing {', '.join(missing)} (give fx fy cx "
                         "cy, hfov_deg, or a calibration file)")
    fx, fy, cx, cy = (_number(where, f"intrinsics.{k}", spec[k])
                      for k in ("fx", "fy", "cx", "cy"))
    for name, f in (("fx", fx), ("fy", fy)):
        if f <= 0:
            raise InputError(where, f"intrinsics.{name}", f"focal length {f:g} px is not > 0")
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)
    dist = _dist(where, "intrinsics.dist", spec.get("dist", spec.get("D")))
    size = _calib_size(where, spec)
    return _finish(where, K, dist, size, width_px, height_px, "fx fy cx cy")


def _from_file(path: Path, width_px: int, height_px: int) -> LoadedIntrinsics:
    if not path.is_file():
        raise InputError(path, "intrinsics", "file not found")
    text = path.read_text(encoding="utf-8", errors="replace")
    if text.startswith("%YAML:1.0"):  # OpenCV's directive; PyYAML knows only %YAML 1.x
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        data = yaml.load(text, Loader=_CalibLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as e:
        raise InputError(path, "intrinsics", f"not YAML/JSON ({str(e).splitlines()[0]})"
                         ) from None
    except (ValueError, OverflowError, RecursionError) as e:  # a value PyYAML cannot build
        raise InputError(path, "intrinsics", f"not YAML/JSON ({e})") from None
    if not isinstance(data, Mapping):
        raise InputError(path, "intrinsics", "expected a mapping at the top level")
    model = str(data.get("distortion_model", data.get("model", ""))).lower()
    if model in FISHEYE_MODELS:
        raise InputError(path, "distortion_model", f"{model!r} is not supported (OpenCV "
                         "pinhole k1 k2 p1 p2 k3 only)")
    k_key = next((k for k in K_KEYS if k in data), None)
    if k_key is None:
        raise InputError(path, "K", f"no camera matrix (expected one of {', '.join(K_KEYS)})")
    K = _matrix(path, k_key, data[k_key], 9).reshape(3, 3)
    if K[2, 2] == 0 or K[2, 0] != 0 or K[2, 1] != 0:
        raise InputError(path, k_key, "the last row must be 0 0 1")
    K = K / K[2, 2]
    d_key = next((k for k in DIST_KEYS if k in data), None)
    dist = _dist(path, d_key or "dist", data[d_key] if d_key else None)
    return _finish(path, K, dist, _calib_size(path, data), width_px, height_px, str(path))


def _matrix(path: Path, key: str, node, count: int | None = None) -> np.ndarray:
    """The numbers of an OpenCV matrix node, a flat list or a nested list (float64)."""
    if isinstance(node, Mapping):
        if "data" not in node:
            raise InputError(path, key, "matrix node without data")
        values = node["data"]
        rows, cols = node.get("rows"), node.get("cols")
    else:
        values, rows, cols = node, None, None
    try:
        arr = np.asarray(values, dtype=np.float64).ravel()
    except (TypeError, ValueError, OverflowError):
        raise InputError(path, key, "not a list of numbers") from None
    if rows is not None and cols is not None:
        if not all((isinstance(n, int) and not isinstance(n, bool))
                   or (isinstance(n, float) and n.is_integer()) for n in (rows, cols)):
            raise InputError(path, key, f"rows and cols must be integers, got {rows!r}, "
                                        f"{cols!r}")
        if arr.size != rows * cols:
            raise InputError(path, key, f"{arr.size} numbers for {rows}x{cols}")
    if count is not None and arr.size != count:
        raise InputError(path, key, f"expected {count} numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise InputError(path, key, "contains NaN or inf")
    return arr


def _dist(path: Path, key: str, node) -> np.ndarray:
    if node is None:
        return np.zeros(NUM_DIST)
    d = _matrix(path, key, node)
    if d.size not in (4, 5) and d.size < 8:
        raise InputError(path, key, f"{d.size} coefficients (expected 4, 5, 8, 12 or 14)")
    if d.size > NUM_DIST and np.any(d[NUM_DIST:] != 0):
        logger.warning("%s: %s: keeping k1 k2 p1 p2 k3 of %d coefficients (the rest, %s, "
                       "are dropped)", path, key, d.size, d[NUM_DIST:].tolist())
    out = np.zeros(NUM_DIST)
    out[:min(d.size, NUM_DIST)] = d[:NUM_DIST]
    return out


def _calib_size(path: Path, data: Mapping) -> tuple[float, float] | None:
    """The calibration's image size (w, h) when the file names one."""
    for wk, hk in (("image_width", "image_height"), ("width", "height")):
        if wk in data and hk in data:
            return _number(path, wk, data[wk]), _number(path, hk, data[hk])
    for key in ("resolution", "image_size", "imageSize"):
        if key in data:
            wh = _matrix(path, key, data[key], 2)
            return float(wh[0]), float(wh[1])
    return None


def _finish(path: Path, K: np.ndarray, dist: np.ndarray, size: tuple[float, float] | None,
            width_px: int, height_px: int, source: str) -> LoadedIntrinsics:
    if size is not None and (size[0] != width_px or size[1] != height_px):
        cw, ch = size
        if cw <= 0 or ch <= 0:
            raise InputError(path, "image_width", f"calibration size {cw:g}x{ch:g}")
        aspect, video_aspect = cw / ch, width_px / height_px
        if abs(aspect - video_aspect) > ASPECT_RTOL * video_aspect:
            raise InputError(path, "image_width", f"calibrated at {cw:g}x{ch:g} (aspect "
                             f"{aspect:.4f}) but the video is {width_px}x{height_px} (aspect "
                             f"{video_aspect:.4f}; a rotated or cropped video?)")
        s = np.array([width_px / cw, height_px / ch])
        K = K.copy()
        K[0, 0], K[1, 1] = K[0, 0] * s[0], K[1, 1] * s[1]
        K[0, 1] *= s[0]
        K[:2, 2] = (K[:2, 2] + 0.5) * s - 0.5
        source = f"{source} (scaled from {cw:g}x{ch:g})"
    if not (0 < K[0, 2] < width_px and 0 < K[1, 2] < height_px):
        raise InputError(path, "K", f"principal point ({K[0, 2]:g}, {K[1, 2]:g}) is outside "
                         f"the {width_px}x{height_px} image (a calibration at another size?)")
    try:
        intr = CameraIntrinsics(K, dist, int(width_px), int(height_px))
    except ShapeError as e:
        field, _, reason = str(e).partition(": ")
        field = field if field in ("K", "dist") and reason else "K"
        raise InputError(path, field, reason or str(e)) from None
    return LoadedIntrinsics(intr, False, source)
