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
                                   (``evaluation.plausibility``; no ground truth needed)
  result.json                      manifest of the above; written last (a run is complete
                                   only when it exists)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.core.types import CameraTrajectory
from freecap_graph.evaluation.plausibility import PlausibilityParams, cameras_plausibility
from freecap_graph.io.atomic import atomic_savez, atomic_write_text
from freecap_graph.io.jsonio import to_jsonable
from freecap_graph.pipeline.stages import PipelineResult

RESULT_MANIFEST = "result.json"
RESULT_FORMAT = "freecap-result"
RESULT_VERSION = 1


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


def camera_path_report(trajectories: dict[str, CameraTrajectory],
                       params: PlausibilityParams = PlausibilityParams()) -> dict:
    """The report's ``camera_paths`` (camera id -> path length, peak speed, height range,
    ...) and ``warnings`` (one line per implausible camera path; empty when all look
    plausible)."""
    checks = cameras_plausibility(trajectories, params)
    return {"camera_paths": {c.camera_id: c.as_dict() for c in checks},
            "warnings": [f"camera {c.camera_id}: {w}" for c in checks for w in c.warnings]}


def write_result(result: PipelineResult, session, out_dir: str | Path,
                 report: dict | None = None,
                 plausibility: PlausibilityParams = PlausibilityParams()) -> Path:
    smpl_fits, uncertainty = result.smpl, result.uncertainty
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    J = result.joints
    for p, tid in enumerate(J.track_ids):
        arrays = {"timestamps_s": J.timestamps_s, "joints_w": J.joints_w[p],
                  "valid": np.isfinite(J.joints_w[p]).all((-1, -2))}
        if result.joints_newest is not None:
            arrays["joints_newest_w"] = result.joints_newest.joints_w[p]
        if uncertainty is not None and int(tid) in uncertainty:
            arrays["joint_sigma_m"] = uncertainty[int(tid)]
        rel = f"people/track_{int(tid)}/joints.npz"
        atomic_savez(out / rel, **arrays)
        files.append(rel)
        if smpl_fits and int(tid) in smpl_fits:
            rel = f"people/track_{int(tid)}/amass.npz"
            atomic_savez(out / rel, **smpl_fits[int(tid)].amass_arrays())
            files.append(rel)
    for cid, traj in result.camera_trajectories.items():
        off = result.time_offsets_s.get(cid, 0.0)
        rel = f"cameras/{cid}.tum"
        atomic_write_text(out / rel, tum_lines(traj.timestamps_s + off, traj.wTc, traj.valid))
        files.append(rel)
        rel = f"cameras/{cid}_all.npz"
        atomic_savez(out / rel, timestamps_s=traj.timestamps_s, wTc=traj.wTc, valid=traj.valid,
                     time_offset_s=np.float64(off))
        files.append(rel)
    assoc = {cid: [{"lidar_track": int(a.lidar_track), "camera_track": int(a.camera_track),
                    "cost": float(a.cost), "confidence": float(a.confidence)} for a in lst]
             for cid, lst in result.associations.items()}
    atomic_write_text(out / "associations.json", json.dumps(assoc, indent=2))
    files.append("associations.json")
    if uncertainty is not None:
        atomic_savez(out / "uncertainty.npz", track_ids=J.track_ids,
                     joint_sigma_m=np.stack([uncertainty.get(int(t), np.full(J.joints_w.shape[1:3], np.nan))
                                             for t in J.track_ids]) if len(J.track_ids) else np.zeros((0, 0, 24)))
        files.append("uncertainty.npz")
    if result.latency_ms is not None:
        atomic_savez(out / "latency.npz", latency_ms=result.latency_ms)
        files.append("latency.npz")
    rep = {"session": session.name, "mode": result.mode, "timings_s": result.timings_s,
           "graph_stats": to_jsonable(result.graph_stats),
           **camera_path_report(result.camera_trajectories, plausibility)}
    if report:
        rep["metrics"] = report
    atomic_write_text(out / "report.json", json.dumps(to_jsonable(rep), indent=2))
    atomic_write_text(out / "report.md", report_markdown(rep))
    files += ["report.json", "report.md"]
    manifest = {"format": RESULT_FORMAT, "version": RESULT_VERSION, "session": session.name,
                "mode": result.mode, "files": files}
    atomic_write_text(out / RESULT_MANIFEST, json.dumps(manifest, indent=2))
    return out




def report_markdown(rep: dict) -> str:
    lines = [f"# freecap-graph report: {rep['session']} ({rep['mode']})", ""]
    if rep.get("warnings"):
        lines += ["## Warnings", ""] + [f"- {w}" for w in rep["warnings"]] + [""]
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


def _camera_path_row(cid: str, c: dict) -> str:
    def f(v, fmt):
        return "-" if v is None or v != v else format(v, fmt)
    return (f"| {cid} | {f(c['path_length_m'], '.1f')} | {f(c['peak_speed_mps'], '.1f')} | "
            f"{f(c['height_min_m'], '.2f')}-{f(c['height_max_m'], '.2f')} | "
            f"{f(c['turn_max_deg'], '.0f')} | {'yes' if c['plausible'] else 'NO'} |")


def write_windows_result(stitched, results, out_dir: str | Path, name: str = "windows") -> Path:
    """A stitched long-session result (``pipeline.windows``): per track
    ``people/track_<id>/joints.npz`` (``timestamps_s`` (n,), ``joints_w`` (n, 24, 3) over
    the track's own span, ``valid`` (n,)), per camera ``cameras/<id>.tum`` (valid poses on
    the LiDAR grid), and ``report.json`` / ``report.md`` (MPJPE over each window's owned
    frames, per-window timings); ``result.json`` lists the files and is written last."""
    out = Path(out_dir)
    files = []
    for tid, tr in sorted(stitched.tracks.items()):
        a, J = tr.first_index, tr.joints_w
        rel = f"people/track_{int(tid)}/joints.npz"
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        atomic_savez(out / rel, timestamps_s=stitched.timestamps_s[a:a + len(J)],
                     joints_w=J, valid=np.isfinite(J).all((-1, -2)))
        files.append(rel)
    for cid, traj in sorted(stitched.cameras.items()):
        rel = f"cameras/{cid}.tum"
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / rel, tum_lines(traj.timestamps_s, traj.wTc, traj.valid))
        files.append(rel)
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
    atomic_write_text(out / "report.json", json.dumps(to_jsonable(rep), indent=2))
    atomic_write_text(out / "report.md", report_markdown(rep))
    files += ["report.json", "report.md"]
    atomic_write_text(out / "result.json", json.dumps({"mode": "offline_windows", "files": files},
                                                      indent=2))
    return out
