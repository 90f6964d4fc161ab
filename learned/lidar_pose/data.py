"""Per-person point sets from LiDAR sweeps, their normalisation, and simulated training data.

Shared by training and inference (numpy only):

- ``extract_tracks(scans, labels)``: the points of every label (a LiDAR track id or a true
  person id) in every sweep, NaN/inf points dropped and counted -> ``TrackClouds``.
- ``resample_indices`` / ``view_frame_points``: LiveHPS's normalisation (resample to N
  points, centre on the centroid) plus the view-frame turn of ``net`` (+x away from the
  LiDAR).

Training data (``make_dataset``): sessions of ``freecap_graph.sim`` without cameras, on
training seeds only (``TRAIN_SEED_BASE + i``; the benchmark and tests use seeds below
100000). Each session draws its own layout (people 1.2-45 m from the LiDAR in a random
direction), LiDAR (128 or 64 beams, mount 1.5-2.0 m, 1-3 cm range noise), clutter, people
(8-12, every procedural motion kind, sync groups) and, with ``cmu_dir``, every fourth
session gives its people the CMU clips of that folder instead. Points are segmented with
the true per-point person ids. The result is cached as an ``.npz`` under ``cache_dir``
(default ``/tmp/freecap_lidar_pose``), keyed by a hash of the generation settings.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from freecap_graph.core.types import LidarScans
from learned.clips import load_cmu_clips, without_sync_groups

logger = logging.getLogger(__name__)

#: Frames with fewer finite points than this are absent (NaN outputs, confidence 0).
MIN_POINTS = 5
TRAIN_SEED_BASE = 100_000
DEFAULT_CACHE_DIR = Path("/tmp/freecap_lidar_pose")
CACHE_VERSION = "2"


@dataclass(frozen=True)
class TrackClouds:
    """Segmented points of K tracks over F sweeps (ragged).

    Attributes:
        track_ids: (K,) int64 label of each track (LiDAR track id or person id).
        timestamps_s: (F,) sweep times.
        points_w: (N, 3) float32 finite world points, grouped by (track, frame).
        start: (K, F) int64 first index into ``points_w`` of each (track, frame).
        count: (K, F) int64 number of points of each (track, frame) (0 where absent).
        num_nonfinite: NaN/inf points with a track label that were dropped.
    """

    track_ids: np.ndarray
    timestamps_s: np.ndarray
    points_w: np.ndarray
    start: np.ndarray
    count: np.ndarray
    num_nonfinite: int = 0

    def points(self, k: int, f: int) -> np.ndarray:
        s = int(self.start[k, f])
        return self.points_w[s:s + int(self.count[k, f])]

    def centroids(self) -> np.ndarray:
        """(K, F, 3) float64 centroid of each (track, frame); NaN where no points."""
        K, F = self.count.shape
        flat = self.count.reshape(-1)
        seg = np.repeat(np.arange(K * F), flat)
        sums = np.zeros((K * F, 3))
        np.add.at(sums, seg, self.points_w.astype(np.float64))
        with np.errstate(invalid="ignore", divide="ignore"):
            c = sums / flat[:, None]
        c[flat == 0] = np.nan
        return c.reshape(K, F, 3)


def extract_tracks(scans: LidarScans, labels: np.ndarray | None = None) -> TrackClouds:
    """Group the points of every sweep by label.

    Args:
        scans: raw sweeps.
        labels: optional (N,) per-point labels replacing ``scans.labels`` (e.g. the true
            ``GroundTruth.point_person_ids`` or ``track_scans(...).scans.labels``); -1 and
            other negative labels are background.
    Returns:
        TrackClouds over the labels >= 0 that occur (sorted).
    """
    lab = np.asarray(scans.labels if labels is None else labels).astype(np.int64)
    if lab.shape != (len(scans.points_w),):
        raise ValueError(f"labels: expected ({len(scans.points_w)},), got {lab.shape}")
    F = scans.num_frames
    frame = np.repeat(np.arange(F), np.diff(scans.offsets))
    finite = np.all(np.isfinite(scans.points_w), axis=1)
    person = lab >= 0
    num_bad = int(np.sum(person & ~finite))
    if num_bad:
        logger.warning("dropped %d NaN/inf points with a track label", num_bad)
    keep = np.flatnonzero(person & finite)
    track_ids = np.unique(lab[keep])
    K = len(track_ids)
    k_of = np.searchsorted(track_ids, lab[keep])
    key = k_of * F + frame[keep]
    order = np.argsort(key, kind="stable")
    pts = scans.points_w[keep[order]].astype(np.float32)
    count = np.bincount(key, minlength=K * F).reshape(K, F).astype(np.int64)
    flat = count.reshape(-1)
    start = (np.cumsum(flat) - flat).reshape(K, F)
    return TrackClouds(track_ids.astype(np.int64), np.asarray(scans.timestamps_s, float), pts,
                       start.astype(np.int64), count, num_bad)


def resample_indices(n: int, num: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """(num,) indices into n >= 1 points: a random subset (or all points plus random
    repeats) with ``rng``; evenly strided over the scan order without (deterministic)."""
    if rng is None:
        return (np.arange(num) * n) // num
    if n >= num:
        return rng.choice(n, num, replace=False)
    return np.concatenate([np.arange(n), rng.integers(0, n, num - n)])


def view_frame_points(points_w: np.ndarray, centroid_w: np.ndarray) -> np.ndarray:
    """(..., N, 3) world points -> view frame (centred, turned by -azimuth of the centroid).

    Args:
        points_w: (..., N, 3).
        centroid_w: (..., 3).
    """
    psi = np.arctan2(centroid_w[..., 1], centroid_w[..., 0])
    c, s = np.cos(psi)[..., None], np.sin(psi)[..., None]
    d = points_w - centroid_w[..., None, :]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1],
                     d[..., 2]], axis=-1)


def world_from_view(v: np.ndarray, centroid_w: np.ndarray) -> np.ndarray:
    """Inverse of ``view_frame_points``: (..., J, 3) view-frame points -> world."""
    psi = np.arctan2(centroid_w[..., 1], centroid_w[..., 0])
    c, s = np.cos(psi)[..., None], np.sin(psi)[..., None]
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1],
                     v[..., 2]], axis=-1) + centroid_w[..., None, :]


def frame_point_sets(clouds: TrackClouds, rows: np.ndarray, num: int,
                     rng: np.random.Generator | None = None) -> np.ndarray:
    """(M, num, 3) float32 view-frame points of (track, frame) pairs ``rows`` (M, 2).

    Pairs with no points get zeros (callers mask them out)."""
    out = np.zeros((len(rows), num, 3), np.float32)
    cen = clouds.centroids()
    for i, (k, f) in enumerate(rows):
        n = int(clouds.count[k, f])
        if n == 0:
            continue
        p = clouds.points(k, f)[resample_indices(n, num, rng)]
        out[i] = view_frame_points(p.astype(np.float64), cen[k, f])
    return out


# --- simulated training data ------------------------------------------------------------

@dataclass(frozen=True)
class TrainingSet:
    """Per-person tracks of simulated sessions with ground truth (K tracks, F frames).

    Attributes:
        clouds: segmented points (true person ids), K = tracks of all sessions.
        joints_w: (K, F, 24, 3) float32 true joints, metres.
        body_pose: (K, F, 23, 3) float32 true local axis-angle of joints 1..23.
        session: (K,) int64 index of the session a track comes from.
        info: generation settings and timings (JSON-able).
    """

    clouds: TrackClouds
    joints_w: np.ndarray
    body_pose: np.ndarray
    session: np.ndarray
    info: dict


@dataclass(frozen=True)
class GenConfig:
    """Settings of ``make_dataset`` (hashed into the cache key)."""

    sessions: int = 24
    frames: int = 120
    seed_base: int = TRAIN_SEED_BASE
    cmu_dir: str = ""
    cmu_every: int = 4


def session_params(seed: int, frames: int, rng: np.random.Generator):
    """Scene parameters of one training session (see module docs)."""
    from freecap_graph.sim.params import SyncGroupParams, load_scene_params

    base = load_scene_params("humanm3_like")
    dist = float(rng.choice([5.0, 8.0, 14.0, 20.0, 28.0, 34.0]) + rng.uniform(-2, 2))
    az = rng.uniform(-np.pi, np.pi)
    size = float(rng.uniform(12.0, 20.0))
    persons = int(rng.integers(8, 13))
    groups = (SyncGroupParams(int(rng.integers(2, 4)),
                              str(rng.choice(["wave", "jump", "crouch", "walk"])), 1.2),) \
        if rng.random() < 0.5 else ()
    kinds = ("walk", "walk", "run", "turn", "wave", "jump", "sit_stand", "crouch", "idle")
    people = dataclasses.replace(
        base.people, count=persons, area_center_m=(dist * np.cos(az), dist * np.sin(az)),
        area_size_m=(size, size), motion_kinds=kinds, beta_sigma=1.0, sync_groups=groups,
        lidar_clearance_m=1.2)
    beams = 128 if rng.random() < 0.75 else 64
    lidar = dataclasses.replace(
        base.lidar, frames=frames, beams=beams, azimuth_steps=2048 if beams == 128 else 1024,
        mount_height_m=float(rng.uniform(1.5, 2.0)),
        range_noise_sigma_m=float(rng.uniform(0.01, 0.03)))
    clutter = dataclasses.replace(base.clutter, count=int(rng.integers(0, 7)))
    cams = dataclasses.replace(base.cameras, count=0)
    return dataclasses.replace(base, name=f"lidar_pose_train_{seed}", people=people,
                               lidar=lidar, clutter=clutter, cameras=cams)


def simulate_tracks(params, seed: int, motions=(), model=None):
    """Simulate a session and cut it into true-person tracks.

    Returns:
        (session, TrackClouds over person ids, joints (P, F, 24, 3), body pose (P, F, 23, 3)).
    """
    from freecap_graph.sim.simulate import simulate

    s = simulate(params, seed, motions=motions, model=model)
    gt = s.ground_truth
    clouds = extract_tracks(s.scans, gt.point_person_ids)
    P, F = len(gt.person_ids), s.scans.num_frames
    count = np.zeros((P, F), np.int64)
    start = np.zeros((P, F), np.int64)
    count[clouds.track_ids] = clouds.count
    start[clouds.track_ids] = clouds.start
    full = TrackClouds(np.arange(P, dtype=np.int64), clouds.timestamps_s, clouds.points_w,
                       start, count, clouds.num_nonfinite)
    bp = np.stack([sp.theta[:, 1:] for sp in gt.smpl]).astype(np.float32)
    return s, full, gt.joints_w.astype(np.float32), bp


def _cache_path(cfg: GenConfig, cache_dir: Path) -> Path:
    key = json.dumps({"v": CACHE_VERSION, **dataclasses.asdict(cfg)}, sort_keys=True)
    return cache_dir / f"train_{hashlib.sha256(key.encode()).hexdigest()[:12]}.npz"


def make_dataset(cfg: GenConfig, cache_dir: Path | None = DEFAULT_CACHE_DIR) -> TrainingSet:
    """Simulate (or load from the cache) the training sessions of ``cfg``."""
    path = None if cache_dir is None else _cache_path(cfg, Path(cache_dir))
    if path is not None and path.is_file():
        z = np.load(path, allow_pickle=False)
        logger.info("training data from cache %s", path)
        clouds = TrackClouds(z["track_ids"], z["timestamps_s"], z["points_w"], z["start"],
                             z["count"])
        return TrainingSet(clouds, z["joints_w"], z["body_pose"], z["session"],
                           json.loads(str(z["info"])))
    from freecap_graph.body.model import load_body_model

    model = load_body_model("anny24")
    cmu = load_cmu_clips(cfg.cmu_dir, model, cfg.cmu_every)
    t0 = time.perf_counter()
    parts = []
    for i in range(cfg.sessions):
        seed = cfg.seed_base + i
        rng = np.random.default_rng(seed)
        use_cmu = cmu.used_in(i)
        frames = min(cfg.frames, 80) if use_cmu else cfg.frames
        params = session_params(seed, frames, rng)
        if use_cmu:
            params = without_sync_groups(params)
        _, clouds, joints, bp = simulate_tracks(params, seed, cmu.motions_for(i), model)
        parts.append((clouds, joints, bp))
        logger.info("session %d/%d (seed %d, %d people, %d beams%s): %.0f s", i + 1,
                    cfg.sessions, seed, len(joints), params.lidar.beams,
                    ", CMU" if use_cmu else "", time.perf_counter() - t0)
    ds = _concat(parts, cfg.frames)
    info = {"gen": dataclasses.asdict(cfg), "sim_s": round(time.perf_counter() - t0, 1),
            "tracks": len(ds[1]), "person_frames": int((ds[0].count >= MIN_POINTS).sum())}
    out = TrainingSet(ds[0], ds[1], ds[2], ds[3], info)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        c = out.clouds
        np.savez(tmp, track_ids=c.track_ids, timestamps_s=c.timestamps_s, points_w=c.points_w,
                 start=c.start, count=c.count, joints_w=out.joints_w, body_pose=out.body_pose,
                 session=out.session, info=json.dumps(info))
        tmp.replace(path)
        logger.info("cached training data at %s", path)
    return out


def _concat(parts, F: int):
    """Concatenate per-session tracks, padding shorter sessions to F frames (absent)."""
    pts, starts, counts, joints, bps, sess = [], [], [], [], [], []
    base = 0
    for i, (c, j, b) in enumerate(parts):
        K, Fi = c.count.shape
        st = np.zeros((K, F), np.int64)
        ct = np.zeros((K, F), np.int64)
        st[:, :Fi] = c.start + base
        ct[:, :Fi] = c.count
        jj = np.full((K, F, 24, 3), np.nan, np.float32)
        bb = np.full((K, F, 23, 3), np.nan, np.float32)
        jj[:, :Fi], bb[:, :Fi] = j, b
        pts.append(c.points_w)
        starts.append(st)
        counts.append(ct)
        joints.append(jj)
        bps.append(bb)
        sess.append(np.full(K, i, np.int64))
        base += len(c.points_w)
    count = np.concatenate(counts)
    clouds = TrackClouds(np.arange(len(count), dtype=np.int64), np.arange(F) / 10.0,
                         np.concatenate(pts), np.concatenate(starts), count)
    return clouds, np.concatenate(joints), np.concatenate(bps), np.concatenate(sess)
