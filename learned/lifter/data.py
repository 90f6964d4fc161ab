"""2D keypoint tracks for the lifter: normalisation and simulated training data (numpy).

Normalisation (``normalise_keypoints``), per frame: the keypoints with confidence > 0 give
a bounding box; coordinates are centred on its centre and divided by its larger side, so a
whole body spans about [-0.5, 0.5]; image y stays down. Each keypoint contributes
(x, y, confidence); hidden keypoints (confidence 0 or NaN) contribute (0, 0, 0). Frames
with fewer than ``MIN_KEYPOINTS`` keypoints are absent.

Training data (``make_dataset``): scenes of ``freecap_graph.sim`` with moving cameras and
no LiDAR (the simulator's scene, camera and camera front-end stages only), on training seeds
``TRAIN_SEED_BASE + i`` (the benchmark and tests use seeds below 100000). Each scene draws
its own layout (humanm3_like or freemotion_like cameras: follow, orbit, pan, handheld
shake; 8-12 people of every procedural motion kind, sync groups) and, with ``cmu_dir``,
every ``cmu_every``-th scene gives its people the CMU clips of that folder. The 2D
keypoints are the simulator's detector stand-in (noise, occlusion, truncation), the target
is the true local pose of the track's person. With ``perturb_sigma_rad`` most scenes turn
every joint by smooth random offsets (``perturb_scene_poses``), so that the network learns
the 2D-to-pose mapping rather than the handful of procedural motion kinds (without them it
reached 9 mm on held-out procedural scenes but 118 mm on CMU motions). Tracks are cut into runs of consecutive
present frames; the result is cached as an ``.npz`` under ``cache_dir``.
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

from learned.clips import load_cmu_clips, without_sync_groups

logger = logging.getLogger(__name__)

NUM_KEYPOINTS = 17
NUM_FEATURES = NUM_KEYPOINTS * 3
MIN_KEYPOINTS = 4
#: Gaps of up to this many absent frames are bridged inside one run (about 0.2 s at 30 fps).
MAX_GAP_FRAMES = 6
TRAIN_SEED_BASE = 200_000
DEFAULT_CACHE_DIR = Path("/tmp/freecap_lifter")
CACHE_VERSION = "2"


def normalise_keypoints(kp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 17, 3) pixel keypoints (x, y, confidence) -> features (T, 51) float32 and
    present (T,) bool (at least ``MIN_KEYPOINTS`` seen). See the module docs."""
    kp = np.asarray(kp, np.float64)
    if kp.ndim != 3 or kp.shape[1:] != (NUM_KEYPOINTS, 3):
        raise ValueError(f"keypoints must be (T, {NUM_KEYPOINTS}, 3), got {kp.shape}")
    xy, conf = kp[..., :2], kp[..., 2]
    seen = np.isfinite(xy).all(-1) & np.isfinite(conf) & (conf > 0)
    present = seen.sum(-1) >= MIN_KEYPOINTS
    big = np.where(seen[..., None], xy, np.inf)
    small = np.where(seen[..., None], xy, -np.inf)
    lo = np.where(present[:, None], big.min(1), 0.0)
    hi = np.where(present[:, None], small.max(1), 1.0)
    centre = (lo + hi) / 2.0
    scale = np.maximum((hi - lo).max(-1), 1.0)  # pixels
    rel = (xy - centre[:, None]) / scale[:, None, None]
    feat = np.where(seen[..., None], np.concatenate([rel, np.clip(conf, 0, 1)[..., None]], -1),
                    0.0)
    feat[~present] = 0.0
    return feat.reshape(len(kp), NUM_FEATURES).astype(np.float32), present


def present_runs(present: np.ndarray, max_gap: int = 0) -> list[tuple[int, int]]:
    """[(start, stop)] of the runs of True in a (T,) bool array, bridging gaps of at most
    ``max_gap`` False frames (the network sees them as all-hidden frames)."""
    d = np.diff(np.concatenate([[0], present.astype(np.int8), [0]]))
    runs = list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))
    merged: list[tuple[int, int]] = []
    for a, b in runs:
        if merged and a - merged[-1][1] <= max_gap:
            merged[-1] = (merged[-1][0], b)
        else:
            merged.append((a, b))
    return merged


@dataclass(frozen=True)
class GenConfig:
    """Training scenes (hashed into the cache key)."""

    scenes: int = 24
    duration_s: float = 30.0
    seed_base: int = TRAIN_SEED_BASE
    cmu_dir: str | None = None
    cmu_every: int = 4
    #: every ``perturb_every``-th scene has no pose offsets; the others get
    #: ``perturb_sigma_rad`` (see ``perturb_scene_poses``)
    perturb_sigma_rad: float = 0.0
    perturb_every: int = 4


@dataclass(frozen=True)
class LifterSet:
    """Runs of consecutive present frames of true-person camera tracks.

    Attributes:
        features: (N, 51) float32 normalised keypoints of every run frame, runs back to back.
        body_pose: (N, 23, 3) float32 true local axis-angle rotations.
        valid: (N,) bool frames with keypoints (bridged gaps are False: no loss there).
        run_start, run_len: (R,) int64 each run's first row and length.
        run_scene: (R,) int64 scene index of each run.
        info: generation settings and counts.
    """

    features: np.ndarray
    body_pose: np.ndarray
    valid: np.ndarray
    run_start: np.ndarray
    run_len: np.ndarray
    run_scene: np.ndarray
    info: dict


def scene_params(seed: int, duration_s: float, rng: np.random.Generator):
    """Scene parameters of one training scene (see module docs)."""
    from freecap_graph.sim.params import SyncGroupParams, load_scene_params

    base = load_scene_params(str(rng.choice(["humanm3_like", "freemotion_like"])))
    persons = int(rng.integers(8, 13))
    groups = (SyncGroupParams(int(rng.integers(2, 4)),
                              str(rng.choice(["wave", "jump", "crouch", "walk"])), 1.2),) \
        if rng.random() < 0.5 else ()
    kinds = ("walk", "walk", "run", "turn", "wave", "jump", "sit_stand", "crouch", "idle")
    size = float(rng.uniform(12.0, 20.0))
    people = dataclasses.replace(base.people, count=persons, area_size_m=(size, size),
                                 motion_kinds=kinds, beta_sigma=1.0, sync_groups=groups)
    frames = round(duration_s * base.lidar.rate_hz)
    cams = dataclasses.replace(base.cameras, count=int(rng.integers(3, 6)))
    return dataclasses.replace(base, name=f"lifter_train_{seed}", people=people,
                               lidar=dataclasses.replace(base.lidar, frames=frames),
                               cameras=cams)


def perturb_scene_poses(scene, seed: int, sigma_rad: float, corr_time_s: float = 1.0):
    """``scene`` with every person's local joint rotations (joints 1..23) turned by smooth
    random offsets (AR(1), ``sigma_rad`` per axis, correlation time ``corr_time_s``), so
    that training poses leave the few procedural motion kinds. Root, translation and
    paths are kept (feet may slide; only the 2D views matter here)."""
    from scipy.spatial.transform import Rotation

    from freecap_graph.sim.scene import ar1

    people = []
    for person in scene.people:
        rng = np.random.default_rng([seed, person.person_id, 7])
        T = len(person.times_s)
        dt = float(np.median(np.diff(person.times_s))) if T > 1 else 1 / 30
        off = sigma_rad * ar1(rng, T, (23, 3), dt, corr_time_s)
        th = person.theta_w.copy()
        R = Rotation.from_rotvec(th[:, 1:].reshape(-1, 3)) * Rotation.from_rotvec(
            off.reshape(-1, 3))
        th[:, 1:] = R.as_rotvec().reshape(T, 23, 3)
        people.append(dataclasses.replace(person, theta_w=th))
    return dataclasses.replace(scene, people=tuple(people))


def simulate_camera_tracks(params, seed: int, motions=(), model=None,
                           perturb_sigma_rad: float = 0.0
                           ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The scene and camera stages of the simulator (no LiDAR): per true-person camera
    track, (keypoints (F, 17, 3) px with NaN/0 where absent, true body pose (F, 23, 3),
    the simulator's stand-in body pose (F, 23, 3), NaN where absent)."""
    from freecap_graph.sim.cameras import build_cameras
    from freecap_graph.sim.frontends import camera_frontend
    from freecap_graph.sim.posing import Poser
    from freecap_graph.sim.scene import build_scene
    from freecap_graph.sim.simulate import simulate_camera_truth

    if model is None:
        from freecap_graph.body.model import load_body_model

        model = load_body_model("anny24")
    poser = Poser(model)
    scene = build_scene(params, seed, model, motions)
    if perturb_sigma_rad > 0:
        scene = perturb_scene_poses(scene, seed, perturb_sigma_rad)
    out = []
    for cam in build_cameras(params.cameras, scene, params.duration_s, seed):
        truth = simulate_camera_truth(cam, scene, model, poser)
        people, track_person = camera_frontend(params.frontends, cam, truth, seed)
        for m, p in enumerate(track_person):
            if p >= 0:
                out.append((people.keypoints_px[m], truth.theta_local[p], people.body_pose[m]))
    return out


def _cache_path(cfg: GenConfig, cache_dir: Path) -> Path:
    key = json.dumps({"v": CACHE_VERSION, **dataclasses.asdict(cfg)}, sort_keys=True)
    return cache_dir / f"lifter_{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"


def tracks_to_runs(tracks, scene_index: int = 0) -> tuple[list, list, list, list]:
    """Cut (keypoints, body pose) tracks into runs: (features, poses, valid, scene) lists."""
    feats, poses, valids, scenes = [], [], [], []
    for kp, bp, *_ in tracks:
        f, present = normalise_keypoints(kp)
        present &= np.isfinite(bp).all((1, 2))
        for a, b in present_runs(present, MAX_GAP_FRAMES):
            feats.append(f[a:b])
            poses.append(np.where(present[a:b, None, None], bp[a:b], 0.0).astype(np.float32))
            valids.append(present[a:b].copy())
            scenes.append(scene_index)
    return feats, poses, valids, scenes


def make_dataset(cfg: GenConfig, cache_dir: Path | None = DEFAULT_CACHE_DIR) -> LifterSet:
    """Simulate (or load from the cache) the training scenes of ``cfg``."""
    path = None if cache_dir is None else _cache_path(cfg, Path(cache_dir))
    if path is not None and path.is_file():
        z = np.load(path, allow_pickle=False)
        logger.info("lifter training data from cache %s", path)
        return LifterSet(z["features"], z["body_pose"], z["valid"], z["run_start"], z["run_len"],
                         z["run_scene"], json.loads(str(z["info"])))
    from freecap_graph.body.model import load_body_model
    from freecap_graph.sim.scene import PlacementError

    model = load_body_model("anny24")
    cmu = load_cmu_clips(cfg.cmu_dir, model, cfg.cmu_every)
    t0 = time.perf_counter()
    feats, poses, valids, scenes = [], [], [], []
    for i in range(cfg.scenes):
        seed = cfg.seed_base + i
        rng = np.random.default_rng(seed)
        use_cmu = cmu.used_in(i)
        for attempt in range(5):  # a crowded draw may not fit its area: draw again
            params = scene_params(seed, cfg.duration_s, rng)
            if use_cmu:
                params = without_sync_groups(params)
            try:
                sigma = 0.0 if i % cfg.perturb_every == 0 else cfg.perturb_sigma_rad
                tracks = simulate_camera_tracks(params, seed, cmu.motions_for(i), model, sigma)
                break
            except PlacementError:
                logger.info("scene %d: people did not fit (draw %d), drawing again", i, attempt)
        else:
            raise RuntimeError(f"scene {i} (seed {seed}): no placement in 5 draws")
        f, p, v, s = tracks_to_runs(tracks, i)
        feats += f
        poses += p
        valids += v
        scenes += s
        logger.info("scene %d/%d (seed %d, %s, %d tracks%s): %.0f s", i + 1, cfg.scenes, seed,
                    params.source or params.name, len(tracks), ", CMU" if use_cmu else "",
                    time.perf_counter() - t0)
    lens = np.array([len(f) for f in feats], np.int64)
    starts = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
    info = {"gen": dataclasses.asdict(cfg), "sim_s": round(time.perf_counter() - t0, 1),
            "runs": len(feats), "frames": int(lens.sum()),
            "valid_frames": int(sum(int(v.sum()) for v in valids))}
    out = LifterSet(np.concatenate(feats), np.concatenate(poses), np.concatenate(valids),
                    starts, lens,
                    np.asarray(scenes, np.int64), info)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, features=out.features, body_pose=out.body_pose, valid=out.valid,
                 run_start=starts,
                 run_len=lens, run_scene=out.run_scene, info=json.dumps(info))
        tmp.replace(path)
        logger.info("cached lifter training data at %s", path)
    return out
