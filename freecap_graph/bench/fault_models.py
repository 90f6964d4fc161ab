"""The faults of ``freecap bench faults``: pure, seeded ``(Session, seed) -> Session``
functions over a simulated session. Each changes the observations it names, and the ground
truth only where the truth itself changes (frames that no longer exist, new track ids, a
person who has left). ``FAULTS`` lists them with the JSON key and the track pairing each
needs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

from freecap_graph.core.types import CameraPeople, CameraStream, LidarPeople, LidarScans, Session

# --- helpers over sessions ----------------------------------------------------------------

def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), sum(map(ord, name))])


def _pick_camera(session: Session, rng: np.random.Generator) -> str:
    return session.cameras[int(rng.integers(len(session.cameras)))].camera_id


def _with_camera(session: Session, cid: str, people: CameraPeople, track_person=None,
                 gt_frames: np.ndarray | None = None) -> Session:
    """``session`` with camera ``cid``'s people replaced; its truth's track persons
    (``track_person``) and frames (``gt_frames``, a keep mask) where given."""
    cams = tuple(dataclasses.replace(c, people=people) if c.camera_id == cid else c
                 for c in session.cameras)
    gt = session.ground_truth
    if gt is not None and (track_person is not None or gt_frames is not None):
        ctp, wTc, times = dict(gt.camera_track_person), dict(gt.camera_wTc), \
            dict(gt.camera_times_s)
        if track_person is not None:
            ctp[cid] = np.asarray(track_person, np.int64)
        if gt_frames is not None:
            wTc[cid], times[cid] = wTc[cid][gt_frames], times[cid][gt_frames]
        gt = dataclasses.replace(gt, camera_track_person=ctp, camera_wTc=wTc,
                                 camera_times_s=times)
    return dataclasses.replace(session, cameras=cams, ground_truth=gt)


def _people(p: CameraPeople, **kw) -> CameraPeople:
    """A copy of ``p`` with fields replaced; body poses NaN where a track is absent."""
    q = dataclasses.replace(p, **kw)
    bp = q.body_pose.copy()
    bp[~q.present] = np.nan
    return dataclasses.replace(q, body_pose=bp)


def _camera_track_person(session: Session, cid: str, M: int) -> np.ndarray:
    gt = session.ground_truth
    tp = gt.camera_track_person.get(cid) if gt is not None else None
    return np.full(M, -1, np.int64) if tp is None else np.asarray(tp, np.int64).copy()


def _clear(kp: np.ndarray, mask: np.ndarray) -> None:
    """Mark keypoints ``kp[mask]`` (any leading index) missing: x, y NaN, confidence 0."""
    kp[mask, ..., :2] = np.nan
    kp[mask, ..., 2] = 0.0


def _keep_tracks(session: Session, cid: str, people: CameraPeople, track_person: np.ndarray,
                 gt_frames: np.ndarray | None = None) -> Session:
    """Camera ``cid`` with ``people`` minus the tracks left with no present frame."""
    keep = people.present.any(axis=1)
    people = dataclasses.replace(people, track_ids=people.track_ids[keep],
                                 keypoints_px=people.keypoints_px[keep],
                                 body_pose=people.body_pose[keep])
    return _with_camera(session, cid, people, track_person[keep], gt_frames)


def _window(rng: np.random.Generator, num: int, length: int) -> int:
    """A start frame for ``length`` frames of ``num``, in the middle 80 % of the slack."""
    slack = max(num - length, 0)
    return int(rng.integers(int(0.1 * slack), int(0.9 * slack) + 1))


def _lidar_frames(session: Session, keep: np.ndarray) -> Session:
    """``session`` with only the LiDAR sweeps ``keep`` (F,) bool, its truth alike; tracks
    left with no observation are removed."""
    lp = session.lidar_people
    alive = lp.present[:, keep].any(axis=1)
    lp2 = LidarPeople(lp.timestamps_s[keep], lp.track_ids[alive], lp.keypoints_w[alive][:, keep],
                      lp.keypoint_conf[alive][:, keep], lp.body_pose[alive][:, keep],
                      lp.num_points[alive][:, keep])
    scans, gt = session.scans, session.ground_truth
    point_keep = None
    if scans is not None:
        sizes = np.diff(scans.offsets)
        point_keep = np.repeat(keep, sizes)
        scans = LidarScans(scans.timestamps_s[keep], scans.points_w[point_keep],
                           np.concatenate([[0], np.cumsum(sizes[keep])]).astype(np.int64),
                           scans.labels[point_keep])
    if gt is not None:
        smpl = tuple(dataclasses.replace(s, theta=s.theta[keep], trans=s.trans[keep])
                     for s in gt.smpl)
        ppi = gt.point_person_ids
        if ppi is not None and point_keep is not None and len(ppi) == len(point_keep):
            ppi = ppi[point_keep]
        ltp = gt.lidar_track_person[alive] if len(gt.lidar_track_person) == len(alive) \
            else gt.lidar_track_person
        gt = dataclasses.replace(gt, joints_w=gt.joints_w[:, keep], smpl=smpl,
                                 lidar_track_person=ltp, point_person_ids=ppi)
    return dataclasses.replace(session, lidar_people=lp2, scans=scans, ground_truth=gt)


# --- the faults ---------------------------------------------------------------------------

def false_camera_detections(session: Session, seed: int, share: float = 0.2,
                            duration_min_s: float = 0.5, duration_max_s: float = 3.0) -> Session:
    """False camera tracks until they hold ``share`` of every camera's track-frames.

    A false track is a stretch of a real track's keypoints taken from another time and
    moved to a random place in the image (a poster, a reflection): person-like, and no
    LiDAR person's. Keypoints that leave the image are missing. Its truth person is -1.
    """
    rng = _rng(seed, "false")
    for cam in session.cameras:
        p = cam.people
        M, F = p.keypoints_px.shape[:2]
        tp = _camera_track_person(session, cam.camera_id, M)
        pres = p.present
        real = np.flatnonzero((tp >= 0) & pres.any(1))
        need = share / (1 - share) * pres[tp >= 0].sum() - pres[tp < 0].sum()
        rows_kp, rows_bp, added = [], [], 0
        dt = 1.0 / cam.rate_hz
        w, h = cam.intrinsics.width_px, cam.intrinsics.height_px
        for _ in range(1000):
            if added >= need or not len(real) or F < 2:
                break
            src = int(rng.choice(real))
            n = min(F - 1, max(1, int(rng.uniform(duration_min_s, duration_max_s) / dt)))
            idx = np.flatnonzero(pres[src])
            s_src = int(rng.choice(idx))
            s_dst = int(rng.integers(F - n + 1))
            kp = np.full((F,) + p.keypoints_px.shape[2:], np.nan)
            kp[..., 2] = 0.0
            seg = p.keypoints_px[src, s_src:s_src + n].copy()
            ok = seg[..., 2] > 0
            if not ok.any():
                continue
            first = seg[np.flatnonzero(ok.any(-1))[0]]
            centre = np.nanmean(first[first[..., 2] > 0, :2], axis=0)
            seg[..., :2] += np.array([rng.uniform(0.15, 0.85) * w,
                                      rng.uniform(0.4, 0.7) * h]) - centre
            out = ~((seg[..., 0] >= 0) & (seg[..., 0] < w) & (seg[..., 1] >= 0)
                    & (seg[..., 1] < h)) | ~ok
            seg[out, :2], seg[out, 2] = np.nan, 0.0
            kp[s_dst:s_dst + len(seg)] = seg
            present = (kp[..., 2] > 0).any(-1)
            if not present.any():
                continue
            bp = np.full(p.body_pose.shape[1:], np.nan)
            bp[s_dst:s_dst + len(seg)] = p.body_pose[src, s_src:s_src + n]
            rows_kp.append(kp)
            rows_bp.append(bp)
            added += int(present.sum())
        if not rows_kp:
            continue
        start = int(p.track_ids.max()) + 1 if M else 0
        people = _people(p, track_ids=np.concatenate([p.track_ids, start + np.arange(
            len(rows_kp), dtype=np.int64)]),
            keypoints_px=np.concatenate([p.keypoints_px, np.stack(rows_kp)]),
            body_pose=np.concatenate([p.body_pose, np.stack(rows_bp)]))
        session = _with_camera(session, cam.camera_id, people,
                               np.concatenate([tp, np.full(len(rows_kp), -1, np.int64)]))
    return session


def camera_id_switches(session: Session, seed: int, rate_per_min: float = 10.0) -> Session:
    """Every camera track is cut at random (``rate_per_min`` per track-minute, between
    consecutive detections) and continues under a new id; the truth follows the person."""
    rng = _rng(seed, "idsw")
    for cam in session.cameras:
        p = cam.people
        M = len(p.track_ids)
        tp = _camera_track_person(session, cam.camera_id, M)
        kp, bp = p.keypoints_px.copy(), p.body_pose.copy()
        new_kp, new_bp, new_tp = [], [], []
        prob = rate_per_min / 60.0 / cam.rate_hz
        for m in range(M):
            idx = np.flatnonzero(p.present[m])
            cuts = idx[1:][rng.random(max(len(idx) - 1, 0)) < prob]
            for a, b in zip(cuts, list(cuts[1:]) + [kp.shape[1]]):
                piece = np.zeros(kp.shape[1], bool)
                piece[a:b] = True
                k2 = np.full_like(kp[m], np.nan)
                k2[..., 2] = 0.0
                k2[piece] = kp[m, piece]
                b2 = np.full_like(bp[m], np.nan)
                b2[piece] = bp[m, piece]
                new_kp.append(k2)
                new_bp.append(b2)
                new_tp.append(tp[m])
            if len(cuts):
                _clear(kp[m], np.arange(kp.shape[1]) >= cuts[0])
        if not new_kp:
            continue
        start = int(p.track_ids.max()) + 1
        people = _people(p, track_ids=np.concatenate([p.track_ids, start + np.arange(
            len(new_kp), dtype=np.int64)]),
            keypoints_px=np.concatenate([kp, np.stack(new_kp)]),
            body_pose=np.concatenate([bp, np.stack(new_bp)]))
        session = _with_camera(session, cam.camera_id, people,
                               np.concatenate([tp, np.array(new_tp, np.int64)]))
    return session


def camera_dropout(session: Session, seed: int, duration_s: float = 2.0) -> Session:
    """One camera (seeded) delivers no frame for ``duration_s`` (at most half of it) in
    the middle of the session: those frames are gone, from its truth too."""
    rng = _rng(seed, "dropout")
    cid = _pick_camera(session, rng)
    p = session.camera(cid).people
    F = len(p.timestamps_s)
    n = min(int(round(duration_s * session.camera(cid).rate_hz)), F // 2)
    s = _window(rng, F, n)
    keep = np.ones(F, bool)
    keep[s:s + n] = False
    people = dataclasses.replace(p, timestamps_s=p.timestamps_s[keep],
                                 keypoints_px=p.keypoints_px[:, keep],
                                 body_pose=p.body_pose[:, keep])
    gt = session.ground_truth
    frames = keep if gt is not None and cid in gt.camera_wTc else None
    return _keep_tracks(session, cid, people, _camera_track_person(session, cid, len(p.track_ids)),
                        frames)


def lidar_sweeps_lost(session: Session, seed: int, share: float = 0.1) -> Session:
    """``share`` of the LiDAR sweeps (seeded, never the first or the last) are lost: their
    frames are gone, from the raw sweeps and the truth too."""
    rng = _rng(seed, "sweeps")
    F = len(session.lidar_people.timestamps_s)
    n = min(int(round(share * F)), max(F - 2, 0))
    keep = np.ones(F, bool)
    keep[1 + rng.choice(max(F - 2, 0), n, replace=False)] = False
    return _lidar_frames(session, keep)


def wrong_association(session: Session, seed: int, duration_s: float = 3.0) -> Session:
    """In one camera (seeded), two tracks of different people swap their keypoints for
    ``duration_s`` (where both are seen most): each track is the wrong person there."""
    rng = _rng(seed, "swap")
    cid = _pick_camera(session, rng)
    cam = session.camera(cid)
    p = cam.people
    M, F = p.keypoints_px.shape[:2]
    tp = _camera_track_person(session, cid, M)
    n = max(1, min(int(round(duration_s * cam.rate_hz)), F))
    best, pair = -1, None
    for a in range(M):
        for b in range(a + 1, M):
            if tp[a] == tp[b] and tp[a] >= 0:
                continue
            both = p.present[a] & p.present[b]
            c = int(np.convolve(both, np.ones(n), "valid").max()) if F >= n else 0
            if c > best:
                best, pair = c, (a, b, both)
    if pair is None or best <= 0:
        return session
    a, b, both = pair
    sums = np.convolve(both, np.ones(n), "valid")
    s = int(rng.choice(np.flatnonzero(sums >= 0.9 * sums.max())))
    kp, bp = p.keypoints_px.copy(), p.body_pose.copy()
    kp[[a, b], s:s + n] = kp[[b, a], s:s + n]
    bp[[a, b], s:s + n] = bp[[b, a], s:s + n]
    return _with_camera(session, cid, _people(p, keypoints_px=kp, body_pose=bp))


def camera_clock_offset(session: Session, seed: int, offset_s: float = 0.5) -> Session:
    """One camera's (seeded) stamps run ``offset_s`` late; its true times stay."""
    cid = _pick_camera(session, _rng(seed, "clock"))
    p = session.camera(cid).people
    return _with_camera(session, cid, dataclasses.replace(p, timestamps_s=p.timestamps_s
                                                          + offset_s))


def nan_keypoints(session: Session, seed: int, share: float = 0.05) -> Session:
    """``share`` of every camera's detected keypoints get NaN x, y with their confidence
    kept (a front-end that emits NaN coordinates)."""
    rng = _rng(seed, "nan")
    for cam in session.cameras:
        kp = cam.people.keypoints_px.copy()
        idx = np.flatnonzero(kp[..., 2].ravel() > 0)
        hit = rng.choice(idx, int(round(share * len(idx))), replace=False)
        flat = kp.reshape(-1, 3)
        flat[hit, :2] = np.nan
        session = _with_camera(session, cam.camera_id,
                               dataclasses.replace(cam.people, keypoints_px=kp))
    return session


def frozen_frames(session: Session, seed: int, duration_s: float = 1.0) -> Session:
    """One camera's (seeded) video freezes for ``duration_s``: every frame of the run
    repeats the keypoints (and body poses) of its first frame; stamps advance."""
    rng = _rng(seed, "frozen")
    cid = _pick_camera(session, rng)
    cam = session.camera(cid)
    p = cam.people
    F = len(p.timestamps_s)
    n = max(2, min(int(round(duration_s * cam.rate_hz)), F // 2))
    s = _window(rng, F, n)
    kp, bp = p.keypoints_px.copy(), p.body_pose.copy()
    kp[:, s + 1:s + n] = kp[:, s:s + 1]
    bp[:, s + 1:s + n] = bp[:, s:s + 1]
    return _with_camera(session, cid, _people(p, keypoints_px=kp, body_pose=bp))


def reenter_new_id(session: Session, seed: int, gap_s: float = 2.0) -> Session:
    """One person (seeded) leaves for ``gap_s`` (at most a third of the session) and comes
    back under a new LiDAR track id: no sensor sees them in the gap (their truth joints are
    NaN there), their LiDAR track and the camera tracks that span the gap continue under
    new ids, and their raw points are gone in the gap."""
    rng = _rng(seed, "reenter")
    lp, gt = session.lidar_people, session.ground_truth
    F = len(lp.timestamps_s)
    n = max(1, min(int(round(gap_s * session.lidar_rate_hz)), F // 3))
    s = int(rng.integers(int(0.3 * F), max(int(0.6 * F), int(0.3 * F) + 1)))
    s = min(s, max(F - n - 1, 1))
    e = s + n
    ltp = gt.lidar_track_person if gt is not None and len(gt.lidar_track_person) == \
        len(lp.track_ids) else np.full(len(lp.track_ids), -1, np.int64)
    pres = lp.present
    cand = [i for i in range(len(lp.track_ids)) if ltp[i] >= 0 and pres[i, :s].any()
            and pres[i, e:].any()]
    if not cand:
        return session
    i = int(rng.choice(cand))
    tid, person, new_tid = int(lp.track_ids[i]), int(ltp[i]), int(lp.track_ids.max()) + 1

    def split(arr, absent):
        old, new = arr[i].copy(), arr[i].copy()
        old[s:], new[:e] = absent, absent
        return np.concatenate([arr, new[None]]), old

    arrs = []
    for arr, absent in ((lp.keypoints_w, np.nan), (lp.keypoint_conf, 0.0),
                        (lp.body_pose, np.nan), (lp.num_points, 0)):
        out, old = split(arr, absent)
        out[i] = old
        arrs.append(out)
    lp2 = LidarPeople(lp.timestamps_s, np.append(lp.track_ids, new_tid), *arrs)
    t_gap = (lp.timestamps_s[s], lp.timestamps_s[e])
    scans = session.scans
    ppi = gt.point_person_ids if gt is not None else None
    if scans is not None:
        frame = np.repeat(np.arange(scans.num_frames), np.diff(scans.offsets))
        labels = scans.labels.copy()
        drop = (frame >= s) & (frame < e) & (labels == tid)
        if ppi is not None and len(ppi) == len(labels):
            drop |= (frame >= s) & (frame < e) & (ppi == person)
            ppi = ppi[~drop]
        labels[(frame >= e) & (labels == tid)] = new_tid
        sizes = np.bincount(frame[~drop], minlength=scans.num_frames)
        scans = LidarScans(scans.timestamps_s, scans.points_w[~drop],
                           np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
                           labels[~drop])
    session = dataclasses.replace(session, lidar_people=lp2, scans=scans)
    if gt is not None:
        joints = gt.joints_w.copy()
        joints[list(gt.person_ids).index(person), s:e] = np.nan
        session = dataclasses.replace(session, ground_truth=dataclasses.replace(
            gt, joints_w=joints, lidar_track_person=np.append(ltp, person),
            point_person_ids=ppi))
    for cam in session.cameras:
        session = _camera_leaves(session, cam, person, t_gap)
    return session


def _camera_leaves(session: Session, cam: CameraStream, person: int, t_gap) -> Session:
    """Camera ``cam`` without ``person`` in the LiDAR-clock window ``t_gap``; a track of
    theirs seen before and after it continues under a new id."""
    gt = session.ground_truth
    if gt is None or cam.camera_id not in gt.camera_times_s:
        return session
    p = cam.people
    tp = _camera_track_person(session, cam.camera_id, len(p.track_ids))
    t = gt.camera_times_s[cam.camera_id]
    gap, after = (t >= t_gap[0]) & (t < t_gap[1]), t >= t_gap[1]
    kp, bp = p.keypoints_px.copy(), p.body_pose.copy()
    ids, new_tp = list(p.track_ids), list(tp)
    extra_kp, extra_bp = [], []
    for m in np.flatnonzero(tp == person):
        _clear(kp[m], gap)
        seen = (kp[m, ..., 2] > 0).any(-1)
        if (seen & ~after & ~gap).any() and (seen & after).any():
            k2, b2 = kp[m].copy(), bp[m].copy()
            _clear(k2, ~after)
            _clear(kp[m], after)
            extra_kp.append(k2)
            extra_bp.append(b2)
            ids.append(max(ids) + 1)
            new_tp.append(person)
    if extra_kp:
        kp, bp = np.concatenate([kp, np.stack(extra_kp)]), np.concatenate([bp, np.stack(extra_bp)])
    people = _people(p, track_ids=np.array(ids, np.int64), keypoints_px=kp, body_pose=bp)
    return _keep_tracks(session, cam.camera_id, people, np.array(new_tp, np.int64))


@dataclass(frozen=True)
class Fault:
    """One injected fault.

    Attributes:
        name: its key in the JSON.
        apply: ``apply(session, seed) -> Session``.
        pairing: how its tracks are paired with the truth (``ids`` / ``overlap``).
    """

    name: str
    apply: Callable[[Session, int], Session]
    pairing: str = "ids"


FAULTS: tuple[Fault, ...] = (
    Fault("false_detections_20pct", false_camera_detections),
    Fault("id_switches_10_per_min", camera_id_switches),
    Fault("camera_dropout_2s", partial(camera_dropout, duration_s=2.0)),
    Fault("camera_dropout_10s", partial(camera_dropout, duration_s=10.0)),
    Fault("lidar_sweeps_lost_10pct", lidar_sweeps_lost),
    Fault("wrong_association", wrong_association),
    Fault("camera_clock_0.5s", camera_clock_offset),
    Fault("nan_keypoints_5pct", nan_keypoints),
    Fault("frozen_frames_1s", frozen_frames),
    Fault("reenter_new_id", reenter_new_id, pairing="overlap"),
)
FAULT_NAMES = tuple(f.name for f in FAULTS)
