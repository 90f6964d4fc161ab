"""``freecap eval RESULT_DIR --gt SESSION_DIR [--json OUT.json]``: every metric against the
session's ground truth, and each camera's ATE (evo-style, no alignment and rigid)."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a result folder against a session's ground truth")
    p.add_argument("result", help="result folder written by freecap run")
    p.add_argument("--gt", required=True, help="session folder with ground truth")
    p.add_argument("--json", default=None, help="write the metrics here")
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np

    from freecap_graph.core.types import JointEstimates
    from freecap_graph.evaluation.session_eval import evaluate_result
    from freecap_graph.evaluation.trajectory import ate
    from freecap_graph.export.result import read_result
    from freecap_graph.io.atomic import atomic_write_text
    from freecap_graph.io.errors import InputError
    from freecap_graph.io.jsonio import to_jsonable
    from freecap_graph.io.session import read_session

    res = read_result(args.result)
    session = read_session(args.gt, load_scans=False)
    gt = session.ground_truth
    if gt is None:
        raise InputError(args.gt, "ground_truth", "the session has no ground truth to evaluate against")
    lp = session.lidar_people
    K = len(lp.timestamps_s)
    joints = np.full((len(lp.track_ids), K, 24, 3), np.nan)
    index = {int(t): i for i, t in enumerate(lp.track_ids)}
    for person in res.people:
        if person.track_id not in index:
            raise InputError(args.result, f"people/track_{person.track_id}",
                             "track id not in the session's LiDAR tracks (wrong --gt session?)")
        n = min(K, len(person.joints_w))
        joints[index[person.track_id], :n] = person.joints_w[:n]
    trajs = {c.camera_id: c.trajectory for c in res.cameras}
    metrics = evaluate_result(JointEstimates(lp.timestamps_s, lp.track_ids, joints), trajs, gt,
                              session.lidar_rate_hz)
    metrics["camera_ate"] = {}
    for cid, traj in trajs.items():
        if cid not in gt.camera_wTc:
            continue
        est = np.where(traj.valid[:, None, None], traj.wTc, np.nan)
        n = min(len(est), len(gt.camera_wTc[cid]))
        row = {}
        for align in ("none", "rigid"):
            try:
                errs = ate(est[:n], gt.camera_wTc[cid][:n], align=align).errors
                row[align] = {"trans_rmse_cm": errs.trans_rmse_m * 100,
                              "trans_median_cm": errs.trans_median_m * 100,
                              "rot_median_deg": errs.rot_median_deg}
            except ValueError as e:
                row[align] = {"error": str(e)}
        metrics["camera_ate"][cid] = row
    j = metrics["joints"]
    print(f"MPJPE PS {j['mpjpe_ps_mm']:.1f} mm | PST {j['mpjpe_pst_mm']:.1f} mm | "
          f"accel {j['accel_err_mps2']:.2f} m/s^2 | coverage {j['coverage']:.0%}")
    for cid, row in metrics["camera_ate"].items():
        r = row.get("none", {})
        if "trans_rmse_cm" in r:
            print(f"camera {cid}: ATE RMSE {r['trans_rmse_cm']:.1f} cm, median rot {r['rot_median_deg']:.2f} deg")
    if args.json:
        atomic_write_text(args.json, json.dumps(to_jsonable(metrics), indent=2))
    return 0
