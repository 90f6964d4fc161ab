"""Writing a run's results in the formats the field uses (atomically).

RESULT_DIR/
  people/track_<id>/joints.npz     timestamps_s (K,), joints_w (K,24,3) m, valid (K,)
                                   [+ joints_newest_w online], joint_sigma_m (K,24) if known
  people/track_<id>/amass.npz      AMASS-style SMPL parameters (when the SMPL solver ran)
  cameras/<id>.tum                 TUM trajectory: timestamp tx ty tz qx qy qz qw (valid frames,
                                   LiDAR clock), readable by evo
  cameras/<id>_all.npz             every camera frame: timestamps_s (camera clock), wTc, valid
  associations.json                per camera: LiDAR track <-> camera track, cost, confidence
  uncertainty.npz                  per-joint marginal sigma (m), when computed
  report.json / report.md          metrics (when the session has ground truth), timings, each
                                   camera's path check (``camera_paths``) and ``warnings``
                                   (``evaluation.plausibility``; no ground truth needed), and
                                   the quality flags (below)
  result.json                      manifest of the above: ``files``, the ``sha256`` of
                                   each, ``session_sha256`` (``session_content_hash`` of the
                                   session folder the run read), the quality flags; written
                                   last

The quality flags (``evaluation.quality``), in result.json and report.json:
``camera_status`` (camera id -> ``status`` ok / degraded / dropped, ``reasons``,
``valid_frac``, ``confidence``, ...; every camera of the session, a dropped one included)
and ``track_confidence`` (LiDAR track id -> camera id -> its association confidence).

A result folder is written whole or not at all (``io.atomic.replace_folder``): into a sibling
``.RESULT_DIR.fc-<hex>.tmp`` folder, renamed into place, one writer at a time (the lock
``.RESULT_DIR.lock``). A rerun keeps the result it replaces as ``RESULT_DIR.prev`` (one level;
an older ``.prev`` is removed), so a rerun never destroys a result and a killed rerun leaves
the old one. An existing folder holding anything but ``RESULT_ENTRIES`` is refused.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.core.types import CameraTrajectory
from freecap_graph.evaluation.plausibility import PlausibilityParams, cameras_plausibility
from freecap_graph.evaluation.quality import QualityParams, cameras_quality, track_confidences
from freecap_graph.io.atomic import (
    atomic_write_bytes,
    atomic_write_text,
    npz_bytes,
    replace_folder,
)
from freecap_graph.io.errors import InputError
from freecap_graph.io.jsonio import to_jsonable
from freecap_graph.io.session import MANIFEST as SESSION_MANIFEST
from freecap_graph.io.session import check_camera_id
from freecap_graph.io.session import read_manifest as read_session_manifest
from freecap_graph.pipeline.stages import PipelineResult

RESULT_MANIFEST = "result.json"
RESULT_FORMAT = "freecap-result"
RESULT_VERSION = 1
# every name write_result puts in a result folder, and those 'freecap export' / 'freecap
# view' add by default: a rerun moves a folder of these (only) to RESULT.prev
RESULT_ENTRIES = frozenset({"people", "cameras", "associations.json", "uncertainty.npz",
                            "latency.npz", "report.json", "report.md", RESULT_MANIFEST,
                            "export", "view"})


def tum_lines(timestamps_s: np.ndarray, wTc: np.ndarray, valid: np.ndarray) -> str:
    """TUM format text: one ``timestamp tx ty tz qx qy qz qw`` line per valid pose."""
    q = Rotation.from_matrix(wTc[:, :3, :3]).as_quat()  # x, y, z, w
    rows = []
    for i in np.flatnonzero(valid):
        t = wTc[i, :3, 3]
        rows.append(f"{timestamps_s[i]:.6f} {t[0]:.6f} {t[1]:.6f} {t[2]:.6f} "
                    f"{q[i, 0]:.9f} {q[i, 1]:.9f} {q[i, 2]:.9f} {q[i, 3]:.9f}")
    return "\n".join(rows) + ("\n" if rows else "")


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Parse a TUM file: (timestamps (N,), wTc (N, 4, 4))."""
    data = np.loadtxt(path, ndmin=2)
    T = np.tile(np.eye(4), (len(data), 1, 1))
    T[:, :3, 3] = data[:, 1:4]
    T[:, :3, :3] = Rotation.from_quat(data[:, 4:8]).as_matrix()
    return data[:, 0], T


def camera_file(camera_id: str, suffix: str) -> str:
    """``cameras/<id><suffix>``, a camera's file in the result folder; ``InputError``
    unless the id is a plain file name, so that no camera writes outside the folder
    (``read_session`` checks the ids already; this guards a session built in code)."""
    return f"cameras/{check_camera_id(camera_id, 'cameras', 'camera id')}{suffix}"


def camera_path_report(trajectories: dict[str, CameraTrajectory],
                       params: PlausibilityParams = PlausibilityParams()) -> dict:
    """The report's ``camera_paths`` (camera id -> path length, peak speed, height range,
    ...) and ``warnings`` (one line per implausible camera path; empty when all look
    plausible)."""
    checks = cameras_plausibility(trajectories, params)
    return {"camera_paths": {c.camera_id: c.as_dict() for c in checks},
            "warnings": [f"camera {c.camera_id}: {w}" for c in checks for w in c.warnings]}


def quality_report(result: PipelineResult, camera_ids: list[str] | tuple[str, ...],
                   params: QualityParams = QualityParams()) -> dict:
    """The quality flags of ``result``: ``camera_status`` (camera id -> status, reasons,
    valid fraction, best association confidence, ...; for each of ``camera_ids``, then any
    other camera of the result) and ``track_confidence`` (LiDAR track id, as a string ->
    camera id -> association confidence)."""
    ids = list(camera_ids) + [c for c in (*result.camera_trajectories, *result.dropped_cameras)
                              if c not in camera_ids]
    ids = list(dict.fromkeys(ids))
    q = cameras_quality(ids, result.camera_trajectories, result.associations, params,
                        result.dropped_cameras)
    return {"camera_status": {c.camera_id: c.as_dict() for c in q},
            "track_confidence": {str(t): row
                                 for t, row in track_confidences(result.associations).items()}}


class _FolderWriter:
    """Files written into one (temporary) result folder, with the sha256 of each."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.files: list[str] = []
        self.sha256: dict[str, str] = {}

    def bytes(self, rel: str, data: bytes) -> None:
        atomic_write_bytes(self.root / rel, data)
        self.files.append(rel)
        self.sha256[rel] = hashlib.sha256(data).hexdigest()

    def text(self, rel: str, text: str) -> None:
        self.bytes(rel, text.encode("utf-8"))

    def savez(self, rel: str, **arrays: np.ndarray) -> None:
        self.bytes(rel, npz_bytes(True, **arrays))

    def manifest(self, **fields) -> None:
        """``result.json``, last: the files, their sha256 and ``fields``."""
        m = {"format": RESULT_FORMAT, "version": RESULT_VERSION, **fields,
             "files": self.files, "sha256": self.sha256}
        atomic_write_text(self.root / RESULT_MANIFEST, json.dumps(m, indent=2))


def session_content_hash(session_dir: str | Path) -> str:
    """sha256 (hex) over a session folder's ``session.yaml`` and every file it names (LiDAR
    people and scans, camera observations, ground truth), streamed; each file enters as
    its relative path, its size and its bytes, in sorted order.

    Raises:
        InputError: no readable ``session.yaml``, or a file it names is missing.
    """
    root = Path(session_dir)
    m = read_session_manifest(root)
    lid = m.get("lidar") if isinstance(m.get("lidar"), dict) else {}
    named = [lid.get("people"), lid.get("scans"), m.get("ground_truth")]
    cams = m.get("cameras") if isinstance(m.get("cameras"), list) else []
    named += [c.get("observations") for c in cams if isinstance(c, dict)]
    rels = [SESSION_MANIFEST] + sorted({str(r) for r in named if r})
    h = hashlib.sha256()
    for rel in rels:
        path = root / rel
        try:
            with open(path, "rb") as f:
                h.update(f"{rel}\0{os.fstat(f.fileno()).st_size}\0".encode())
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
        except OSError as e:
            raise InputError(path, "session hash", f"cannot read ({e.strerror})") from None
    return h.hexdigest()


def write_result(result: PipelineResult, session, out_dir: str | Path,
                 report: dict | None = None,
                 plausibility: PlausibilityParams = PlausibilityParams(),
                 session_sha256: str | None = None,
                 quality: QualityParams = QualityParams()) -> Path:
    """Write ``result`` to ``out_dir`` whole or not at all (``io.atomic.replace_folder``:
    a sibling temporary folder renamed into place, under the folder's lock; an existing
    result is kept as ``out_dir.prev``). ``session_sha256`` (``session_content_hash`` of
    the session folder) goes into ``result.json``, for ``freecap eval`` to check;
    ``quality``: the rules of the camera statuses (``quality_report``)."""
    with replace_folder(out_dir, RESULT_ENTRIES) as tmp:
        _write_result_files(_FolderWriter(tmp), result, session, report, plausibility,
                            session_sha256, quality)
    return Path(os.path.abspath(out_dir))


def _write_result_files(w: _FolderWriter, result: PipelineResult, session, report,
                        plausibility: PlausibilityParams, session_sha256: str | None,
                        quality: QualityParams = QualityParams()) -> None:
    smpl_fits, uncertainty = result.smpl, result.uncertainty
    J = result.joints
    for p, tid in enumerate(J.track_ids):
        arrays = {"timestamps_s": J.timestamps_s, "joints_w": J.joints_w[p],
                  "valid": np.isfinite(J.joints_w[p]).all((-1, -2))}
        if result.joints_newest is not None:
            arrays["joints_newest_w"] = result.joints_newest.joints_w[p]
        if uncertainty is not None and int(tid) in uncertainty:
            arrays["joint_sigma_m"] = uncertainty[int(tid)]
        w.savez(f"people/track_{int(tid)}/joints.npz", **arrays)
        if smpl_fits and int(tid) in smpl_fits:
            w.savez(f"people/track_{int(tid)}/amass.npz", **smpl_fits[int(tid)].amass_arrays())
    for cid, traj in result.camera_trajectories.items():
        off = result.time_offsets_s.get(cid, 0.0)
        w.text(camera_file(cid, ".tum"),
               tum_lines(traj.timestamps_s + off, traj.wTc, traj.valid))
        w.savez(camera_file(cid, "_all.npz"), timestamps_s=traj.timestamps_s, wTc=traj.wTc,
                valid=traj.valid, time_offset_s=np.float64(off))
    assoc = {cid: [{"lidar_track": int(a.lidar_track), "camera_track": int(a.camera_track),
                    "cost": float(a.cost), "confidence": float(a.confidence)} for a in lst]
             for cid, lst in result.associations.items()}
    w.text("associations.json", json.dumps(assoc, indent=2))
    if uncertainty is not None:
        nan = np.full(J.joints_w.shape[1:3], np.nan)
        w.savez("uncertainty.npz", track_ids=J.track_ids,
                joint_sigma_m=np.stack([uncertainty.get(int(t), nan) for t in J.track_ids])
                if len(J.track_ids) else np.zeros((0, 0, 24)))
    if result.latency_ms is not None:
        w.savez("latency.npz", latency_ms=result.latency_ms)
    rep = {"session": session.name, "mode": result.mode, "timings_s": result.timings_s,
           "graph_stats": to_jsonable(result.graph_stats),
           **camera_path_report(result.camera_trajectories, plausibility)}
    flags = to_jsonable(quality_report(
        result, [c.camera_id for c in getattr(session, "cameras", ())], quality))
    rep.update(flags)
    if report:
        rep["metrics"] = report
    w.text("report.json", json.dumps(to_jsonable(rep), indent=2))
    w.text("report.md", report_markdown(rep))
    extra = {"session_sha256": session_sha256} if session_sha256 else {}
    w.manifest(session=session.name, mode=result.mode, **extra, **flags)


def report_markdown(rep: dict) -> str:
    lines = [f"# freecap-graph report: {rep['session']} ({rep['mode']})", ""]
    if rep.get("warnings"):
        lines += ["## Warnings", ""] + [f"- {w}" for w in rep["warnings"]] + [""]
    if rep.get("camera_status"):
        lines += _status_lines(rep["camera_status"], rep.get("track_confidence", {}))
    m = rep.get("metrics")
    if m:
        j = m.get("joints", {})
        lines += ["## Joints", "", "| metric | value |", "|---|---|"]
        for k in ("mpjpe_ps_mm", "mpjpe_pst_mm", "accel_err_mps2", "coverage", "false_tracks"):
            if k in j:
                v = j[k]
                lines.append(f"| {k} | {v:.2f} |" if isinstance(v, float) else f"| {k} | {v} |")
        cams = m.get("cameras", {})
        if cams:
            lines += ["", "## Cameras", "", "| camera | trans median (cm) | rot median (deg) | valid |",
                      "|---|---|---|---|"]
            for cid, c in cams.items():
                lines.append(f"| {cid} | {c['trans_median_cm']:.1f} | {c['rot_median_deg']:.2f} | "
                             f"{c['valid_fraction']:.0%} |")
    paths = rep.get("camera_paths")
    if paths:
        lines += ["", "## Camera paths (no ground truth needed)", "",
                  "| camera | path (m) | peak speed (m/s) | height (m) | turns (deg) | plausible |",
                  "|---|---|---|---|---|---|"]
        for cid, c in paths.items():
            lines.append(_camera_path_row(cid, c))
    lines += ["", "## Timings", "", "| stage | seconds |", "|---|---|"]
    for k, v in rep.get("timings_s", {}).items():
        lines.append(f"| {k} | {v:.2f} |")
    return "\n".join(lines) + "\n"


def _status_lines(status: dict, tracks: dict) -> list[str]:
    """report.md's camera statuses and track confidences."""
    def f(v, fmt):
        return "-" if v is None or v != v else format(v, fmt)
    lines = ["## Camera status", "", "| camera | status | valid | confidence | reasons |",
             "|---|---|---|---|---|"]
    for cid, c in status.items():
        lines.append(f"| {cid} | {c['status']} | {f(c['valid_frac'], '.0%')} | "
                     f"{f(c['confidence'], '.2f')} | {'; '.join(c['reasons']) or '-'} |")
    if tracks:
        cams = list(status) or sorted({c for row in tracks.values() for c in row})
        lines += ["", "## Association confidence per track", "",
                  "| track | " + " | ".join(cams) + " |", "|---|" + "---|" * len(cams)]
        for tid, row in tracks.items():
            lines.append(f"| {tid} | " + " | ".join(f(row.get(c), ".2f") for c in cams) + " |")
    return lines + [""]


def _camera_path_row(cid: str, c: dict) -> str:
    def f(v, fmt):
        return "-" if v is None or v != v else format(v, fmt)
    return (f"| {cid} | {f(c['path_length_m'], '.1f')} | {f(c['peak_speed_mps'], '.1f')} | "
            f"{f(c['height_min_m'], '.2f')}-{f(c['height_max_m'], '.2f')} | "
            f"{f(c['turn_max_deg'], '.0f')} | {'yes' if c['plausible'] else 'NO'} |")


def write_windows_result(stitched, results, out_dir: str | Path, name: str = "windows",
                         session_sha256: str | None = None) -> Path:
    """A stitched long-session result (``pipeline.windows``): per track
    ``people/track_<id>/joints.npz`` (``timestamps_s`` (n,), ``joints_w`` (n, 24, 3) over
    the track's own span, ``valid`` (n,)), per camera ``cameras/<id>.tum`` (valid poses on
    the LiDAR grid), and ``report.json`` / ``report.md`` (MPJPE over each window's owned
    frames, per-window timings); ``result.json`` lists the files and is written last. The
    folder is written whole or not at all, as by ``write_result``."""
    with replace_folder(out_dir, RESULT_ENTRIES) as tmp:
        _write_windows_files(_FolderWriter(tmp), stitched, results, name, session_sha256)
    return Path(os.path.abspath(out_dir))


def _write_windows_files(w: _FolderWriter, stitched, results, name: str,
                         session_sha256: str | None) -> None:
    for tid, tr in sorted(stitched.tracks.items()):
        a, J = tr.first_index, tr.joints_w
        w.savez(f"people/track_{int(tid)}/joints.npz",
                timestamps_s=stitched.timestamps_s[a:a + len(J)], joints_w=J,
                valid=np.isfinite(J).all((-1, -2)))
    for cid, traj in sorted(stitched.cameras.items()):
        w.text(camera_file(cid, ".tum"), tum_lines(traj.timestamps_s, traj.wTc, traj.valid))
    totals: dict[str, float] = {}
    for r in results:
        for k, v in r.timings_s.items():
            totals[k] = totals.get(k, 0.0) + float(v)
    rep = {"session": name, "mode": "offline, windows", "windows": len(results),
           "window_names": [r.name for r in results], "timings_s": totals,
           "window_timings_s": [r.timings_s for r in results],
           "graph_stats": {"tracks": len(stitched.tracks)},
           **camera_path_report(stitched.cameras)}
    if np.isfinite(stitched.mpjpe_ps_mm):
        rep["metrics"] = {"joints": {"mpjpe_ps_mm": stitched.mpjpe_ps_mm,
                                     "mpjpe_pst_mm": stitched.mpjpe_pst_mm,
                                     "coverage": stitched.coverage}}
    w.text("report.json", json.dumps(to_jsonable(rep), indent=2))
    w.text("report.md", report_markdown(rep))
    extra = {"session_sha256": session_sha256} if session_sha256 else {}
    w.manifest(session=name, mode="offline_windows", **extra)
