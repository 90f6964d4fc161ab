"""``freecap eval RESULT_DIR --gt SESSION_DIR [--json OUT.json]``: every metric against the
session's ground truth, and each camera's ATE (evo-style, no alignment and rigid, over the
camera's valid frames).

Result tracks are paired with ground-truth people by their ids when those are the
session's LiDAR tracks (a stand-in run), and by spatio-temporal overlap otherwise (a
learned front-end numbers its own tracks): ``evaluation.pairing``. The pairing used and
its pairs are printed and written to the JSON.

The result must come from the --gt session: its ``result.json`` records the session's content
hash (``pipeline.outputs.session_content_hash``), and a --gt whose hash differs is refused
(exit 2) unless ``--force``. A result written before hashes were recorded is evaluated with a
warning.

Errors are also given by coverage group (``evaluation.coverage``): ``seen`` / ``seen2`` /
``unseen`` from the truth (a person in view of >= 1 / >= 2 of the result's cameras at their
true poses for at least half of their frames; top-level keys of the JSON, when the
truth has the camera poses), and ``by_association`` from the result's own associations (a
track associated with >= 1 / >= 2 cameras).
"""

from __future__ import annotations

import json


def register(sub) -> None:
    from freecap_graph.evaluation.pairing import DEFAULT_MAX_PAIR_DIST_M, PAIRING_METHODS

    p = sub.add_parser("eval", help="evaluate a result folder against a session's ground truth")
    p.add_argument("result", help="result folder written by freecap run")
    p.add_argument("--gt", required=True, help="session folder with ground truth")
    p.add_argument("--json", default=None, help="write the metrics here")
    p.add_argument("--pairing", choices=PAIRING_METHODS, default="auto",
                   help="how result tracks find their ground-truth person: ids (the "
                        "session's LiDAR tracks), overlap (Hungarian on the mean joint "
                        "distance over shared frames), auto (ids when they are the same "
                        "people, else overlap)")
    p.add_argument("--max-pair-m", type=float, default=DEFAULT_MAX_PAIR_DIST_M,
                   help="overlap pairing refuses a track farther than this (mean joint "
                        "distance, metres) from every person")
    p.add_argument("--force", action="store_true",
                   help="evaluate even when --gt is not the session the result was computed "
                        "from (its content hash differs from the one in result.json)")
    p.set_defaults(func=run)


def _check_session_hash(result_dir: str, gt_dir: str, force: bool) -> None:
    """Refuse (``InputError``) a --gt that is not the session the result was computed from,
    unless ``force``."""
    import logging

    from freecap_graph.export.result import read_manifest
    from freecap_graph.io.errors import InputError
    from freecap_graph.pipeline.outputs import session_content_hash

    log = logging.getLogger("freecap.eval")
    want = read_manifest(result_dir).get("session_sha256")
    if not isinstance(want, str):
        log.warning("%s records no session hash (an older result): not checked that --gt %s "
                    "is its session", result_dir, gt_dir)
        return
    got = session_content_hash(gt_dir)
    if got == want:
        return
    msg = (f"content hash {got[:12]} differs from the session the result was computed from "
           f"({want[:12]}, in result.json)")
    if not force:
        raise InputError(gt_dir, "--gt", f"not this result's session: {msg}; --force "
                                         "evaluates anyway")
    log.warning("--force: %s: %s", gt_dir, msg)


def run(args) -> int:
    import numpy as np

    from freecap_graph.evaluation.session_eval import evaluate_tracks, joints_on_frames
    from freecap_graph.export.result import read_result
    from freecap_graph.io.atomic import atomic_write_text
    from freecap_graph.io.errors import InputError
    from freecap_graph.io.jsonio import to_jsonable
    from freecap_graph.io.session import read_session

    if not args.max_pair_m > 0:
        raise InputError("--max-pair-m", str(args.max_pair_m), "must be a positive distance")
    res = read_result(args.result)
    session = read_session(args.gt, load_scans=False)
    _check_session_hash(args.result, args.gt, args.force)
    gt = session.ground_truth
    if gt is None:
        raise InputError(args.gt, "ground_truth",
                         "the session has no ground truth to evaluate against")
    K = gt.joints_w.shape[1]
    lp = session.lidar_people
    grid = lp.timestamps_s if lp is not None and len(lp.timestamps_s) == K else None
    session_tracks = lp.track_ids if lp is not None else None
    track_ids = np.array([p.track_id for p in res.people], np.int64)
    joints = np.stack([joints_on_frames(p.timestamps_s, np.where(p.valid[:, None, None],
                                                                 p.joints_w, np.nan),
                                        grid, K, 0.5 / session.lidar_rate_hz)
                       for p in res.people]) if res.people else np.zeros((0, K, 24, 3))
    trajs = {c.camera_id: c.trajectory for c in res.cameras}
    try:
        metrics, pairing = evaluate_tracks(track_ids, joints, trajs, gt, session.lidar_rate_hz,
                                           session_tracks, args.pairing, args.max_pair_m)
    except ValueError as e:  # --pairing ids on a result whose ids are not the session's
        raise InputError(args.result, "--pairing", str(e)) from None
    print(f"pairing: {pairing.method} ({pairing.reason})")
    for p in pairing.pairs:
        print(f"  track {p.track_id} -> person {p.person_id}: {p.mean_dist_m:.3f} m over "
              f"{p.shared_frames} frames")
    if pairing.unpaired_track_ids:
        print(f"  unpaired tracks: {', '.join(map(str, pairing.unpaired_track_ids))}")
    if len(track_ids) and not pairing.pairs:
        print(f"  no result track lies within {args.max_pair_m:g} m of a ground-truth person "
              "(wrong --gt session?)")
    j = metrics["joints"]
    print(f"MPJPE PS {j['mpjpe_ps_mm']:.1f} mm | PST {j['mpjpe_pst_mm']:.1f} mm | "
          f"accel {j['accel_err_mps2']:.2f} m/s^2 | coverage {j['coverage']:.0%}")
    for cid, row in metrics["camera_ate"].items():
        r = row["none"]
        used = f"{row['frames']}/{row['frames_total']} valid frames"
        if "trans_rmse_cm" in r:
            print(f"camera {cid}: ATE RMSE {r['trans_rmse_cm']:.1f} cm, median rot "
                  f"{r['rot_median_deg']:.2f} deg ({used})")
        else:
            print(f"camera {cid}: no ATE ({r['error']}; {used})")
    metrics.update(_coverage_metrics(res, session, track_ids, joints, pairing.track_person()))
    if "seen" in metrics:
        _print_groups("ground truth", "people", metrics)
    _print_groups("the result's associations", "tracks", metrics["by_association"])
    if args.json:
        atomic_write_text(args.json, json.dumps(to_jsonable(metrics), indent=2))
    return 0


def _print_groups(label: str, unit: str, groups: dict) -> None:
    def one(g: str) -> str:
        r = groups[g]
        if not r["frames"]:
            return f"{g} {r['people']} {unit}, no frame evaluated"
        return (f"{g} {r['people']} {unit} PS {r['mpjpe_ps_mm']:.1f} / PST "
                f"{r['mpjpe_pst_mm']:.1f} mm ({r['frames']} frames)")

    print(f"by coverage ({label}): " + " | ".join(one(g) for g in ("seen", "seen2", "unseen")))


def _coverage_metrics(res, session, track_ids, joints, track_person: dict[int, int]) -> dict:
    """``seen``/``seen2``/``unseen`` from the truth (when it has every result camera's true
    poses) and ``by_association`` from the result's associations: each group's
    ``{mpjpe_ps_mm, mpjpe_pst_mm, frames, people}`` (``people``: tracks for the latter)."""
    import numpy as np

    from freecap_graph.core.types import JointEstimates
    from freecap_graph.evaluation.coverage import GROUPS, association_groups, truth_coverage
    from freecap_graph.evaluation.session_eval import evaluate_joints

    gt = session.ground_truth
    K = gt.joints_w.shape[1]
    lp = session.lidar_people
    times = lp.timestamps_s if lp is not None and len(lp.timestamps_s) == K \
        else np.arange(K) / session.lidar_rate_hz
    est = JointEstimates(times, track_ids, joints)
    dt = 1.0 / session.lidar_rate_hz

    def row(jr, n) -> dict:
        return {"mpjpe_ps_mm": jr.mpjpe_ps_mm, "mpjpe_pst_mm": jr.mpjpe_pst_mm,
                "frames": jr.frames_evaluated, "people": n}

    out: dict = {}
    used = {c.camera_id for c in res.cameras}
    intr = {c.camera_id: c.intrinsics for c in session.cameras
            if c.camera_id in used and c.camera_id in gt.camera_wTc
            and c.camera_id in gt.camera_times_s}
    if len(intr) == len(used):
        cov = truth_coverage(gt, intr, times)
        for g in GROUPS:
            m = cov.mask(g)
            out[g] = row(evaluate_joints(est, gt, dt, track_person, person_mask=m), int(m.sum()))
    tg = association_groups(track_ids, res.associations)
    out["by_association"] = {}
    for g in GROUPS:
        keep = set(tg.ids[tg.mask(g)].tolist())
        tp = {t: p for t, p in track_person.items() if t in keep}
        out["by_association"][g] = row(evaluate_joints(est, gt, dt, tp), len(keep))
    return out
