"""Write one export format for a whole result folder.

Formats and the files they write under the output folder:

- ``bvh``: ``track_<id>.bvh`` per person with an SMPL fit (``amass.npz``); Y-up, metres,
  SMPL joint names (conventions in ``freecap_graph.export.bvh``). A BVH needs joint
  rotations: a track with joint positions only is skipped (logged), and a result in which
  no track has an SMPL fit is an ``InputError`` (CLI exit 2) that points to ``csv``.
- ``amass``: ``track_<id>_poses.npz``, each track's ``amass.npz`` checked and copied byte
  for byte (AMASS keys: ``poses``, ``betas``, ``trans``, ``mocap_framerate``, ``gender``...).
- ``tum``: ``<camera>.tum``, each camera's TUM trajectory checked and copied.
- ``csv``: ``track_<id>_joints.csv`` and ``camera_<id>.csv`` (``freecap_graph.export.tables``).

Every file is written atomically.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from freecap_graph.export import EXPORT_FORMATS
from freecap_graph.export.bvh import smpl_to_bvh
from freecap_graph.export.result import RunResult, read_amass
from freecap_graph.export.tables import camera_csv, joints_csv
from freecap_graph.io.atomic import atomic_write_bytes, atomic_write_text
from freecap_graph.io.bvh import write_bvh
from freecap_graph.io.errors import InputError

logger = logging.getLogger(__name__)

DEFAULT_BODY_MODEL = "anny24"


@dataclass(frozen=True)
class ExportSummary:
    """What an export wrote.

    Attributes:
        format: one of ``EXPORT_FORMATS``.
        out_dir: the output folder.
        files: written files, in order.
        skipped: one line per item that was left out, with the reason.
    """

    format: str
    out_dir: Path
    files: tuple[Path, ...]
    skipped: tuple[str, ...]


class _ModelCache:
    """Body models by name or path, loaded once; ``override`` wins over the files' names."""

    def __init__(self, override: str | None) -> None:
        self.override = override
        self._models: dict[str, object] = {}

    def get(self, file_model: str | None, source: Path):
        from freecap_graph.body.model import BUILTIN_MODELS, BodyModelError, load_body_model

        name = self.override or file_model or DEFAULT_BODY_MODEL
        if self.override is None and name not in BUILTIN_MODELS:
            raise InputError(source, "model", f"body model {name!r} is not built in "
                                              f"({sorted(BUILTIN_MODELS)}); pass its SMPL-format "
                                              "file with --body-model PATH")
        if self.override and file_model and file_model != self.override:
            logger.warning("%s: fitted with %r, exporting with --body-model %s", source,
                           file_model, self.override)
        if name not in self._models:
            try:
                self._models[name] = load_body_model(name)
            except BodyModelError as e:
                raise InputError(name, "body model", str(e)) from None
        return self._models[name]


def export_result(result: RunResult, fmt: str, out_dir: str | Path,
                  body_model: str | None = None) -> ExportSummary:
    """Write ``result`` in format ``fmt`` into ``out_dir`` (created).

    Args:
        result: a result folder read by ``freecap_graph.export.result.read_result``.
        fmt: one of ``EXPORT_FORMATS``.
        out_dir: output folder.
        body_model: bvh only: a built-in model name or an SMPL-format file; by default the
            model named in each ``amass.npz`` (``anny24`` when it names none).

    Raises:
        InputError: nothing to export in that format, or a malformed input file.
    """
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; known: {EXPORT_FORMATS}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    writer = {"bvh": _export_bvh, "amass": _export_amass, "tum": _export_tum,
              "csv": _export_csv}[fmt]
    files, skipped = writer(result, out, body_model) if fmt == "bvh" else writer(result, out)
    for s in skipped:
        logger.warning("%s", s)
    return ExportSummary(fmt, out, tuple(files), tuple(skipped))


def _export_bvh(result: RunResult, out: Path, body_model: str | None
                ) -> tuple[list[Path], list[str]]:
    fitted = [p for p in result.people if p.amass_path is not None]
    if not fitted:
        raise InputError(result.root, "people/track_*/amass.npz",
                         "no SMPL fit in this result (the run wrote joint positions only); BVH "
                         "needs joint rotations: export the joints with --format csv")
    models = _ModelCache(body_model)
    files, skipped = [], []
    for p in result.people:
        if p.amass_path is None:
            skipped.append(f"track {p.track_id}: no amass.npz (joint positions only), no BVH")
            continue
        amass = read_amass(p.amass_path)
        model = models.get(amass.model, amass.path)
        rest = model.rest_joints(amass.betas)
        bvh, _ = smpl_to_bvh(amass.poses, amass.trans, rest, amass.fps)
        path = out / f"track_{p.track_id}.bvh"
        _atomic_write_bvh(path, bvh)
        logger.info("%s: %d frames at %.6g fps", path, amass.num_frames, amass.fps)
        files.append(path)
    return files, skipped


def _atomic_write_bvh(path: Path, bvh) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write_bvh(tmp, bvh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _export_amass(result: RunResult, out: Path) -> tuple[list[Path], list[str]]:
    files, skipped = [], []
    for p in result.people:
        if p.amass_path is None:
            skipped.append(f"track {p.track_id}: no amass.npz (joint positions only)")
            continue
        read_amass(p.amass_path)  # validates keys, shapes and values
        path = out / f"track_{p.track_id}_poses.npz"
        atomic_write_bytes(path, p.amass_path.read_bytes())
        files.append(path)
    if not files:
        raise InputError(result.root, "people/track_*/amass.npz",
                         "no SMPL fit in this result (the run wrote joint positions only): "
                         "export the joints with --format csv")
    return files, skipped


def check_tum(path: Path) -> int:
    """Validate a TUM trajectory file; returns its number of poses.

    Each non-blank, non-``#`` line must hold 8 finite numbers ``t tx ty tz qx qy qz qw`` with
    a unit quaternion (to 1e-3) and times increasing.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, "path", "file not found") from None
    except UnicodeDecodeError:
        raise InputError(path, "file", "not UTF-8 text") from None
    n, last_t = 0, -math.inf
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        tok = line.split()
        try:
            vals = np.array([float(v) for v in tok])
        except ValueError:
            raise InputError(path, f"line {lineno}", f"not a number in {line.strip()[:60]!r}"
                             ) from None
        if len(vals) != 8 or not np.all(np.isfinite(vals)):
            raise InputError(path, f"line {lineno}", "expected 8 finite numbers "
                                                     "'t tx ty tz qx qy qz qw'")
        if abs(np.linalg.norm(vals[4:]) - 1.0) > 1e-3:
            raise InputError(path, f"line {lineno}", "quaternion is not of unit norm")
        if vals[0] <= last_t:
            raise InputError(path, f"line {lineno}", "timestamps must increase")
        last_t = vals[0]
        n += 1
    return n


def _export_tum(result: RunResult, out: Path) -> tuple[list[Path], list[str]]:
    files, skipped = [], []
    for c in result.cameras:
        if c.tum_path is None:
            skipped.append(f"camera {c.camera_id}: no TUM file in the result")
            continue
        n = check_tum(c.tum_path)
        if n == 0:
            skipped.append(f"camera {c.camera_id}: no valid pose (its TUM file is empty); "
                           "copied anyway")
        path = out / f"{c.camera_id}.tum"
        atomic_write_bytes(path, c.tum_path.read_bytes())
        files.append(path)
    if not files:
        raise InputError(result.root, "cameras/*.tum", "no camera trajectory in this result")
    return files, skipped


def _export_csv(result: RunResult, out: Path) -> tuple[list[Path], list[str]]:
    files, skipped = [], []
    for p in result.people:
        path = out / f"track_{p.track_id}_joints.csv"
        joints = np.where(p.valid[:, None, None], p.joints_w, np.nan)
        atomic_write_text(path, joints_csv(p.timestamps_s, joints))
        files.append(path)
    for c in result.cameras:
        tr = c.trajectory
        if not tr.valid.any():
            skipped.append(f"camera {c.camera_id}: no valid pose (header-only CSV)")
        path = out / f"camera_{c.camera_id}.csv"
        atomic_write_text(path, camera_csv(tr.timestamps_s, c.time_offset_s, tr.wTc, tr.valid))
        files.append(path)
    if not files:
        raise InputError(result.root, "files", "no people and no cameras in this result")
    return files, skipped
