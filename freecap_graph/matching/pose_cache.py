"""Per-frame camera poses of sets of pairs, memoised per (frame, pairs present, refined).

A decision poses the same frames with the same pairs many times (gate, rejection,
completion, contests; and again at the next re-check of a stream), so every per-frame
pose is computed once (:func:`~freecap_graph.matching.posing.frame_poses`) and kept as a
:class:`PoseRecord` under its :data:`PoseKey`. A record is a pure function of its key and of
the frames held, so records computed elsewhere (a forked re-check) can be merged in
(:meth:`PoseCache.merge`); the records of forgotten frames are dropped with them.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from freecap_graph.matching.frame_store import FrameStore, Pair
from freecap_graph.matching.params import PcmParams
from freecap_graph.matching.posing import FramePoses, PosingResult, frame_poses

#: (frame index, the pairs present there (sorted), LM refinement)
PoseKey = tuple[int, tuple[Pair, ...], bool]


class FramePose(NamedTuple):
    """The pose of one frame from the n pairs present there, as the streaming matcher reads it.

    Attributes:
        status: pose status (0 ok, see :data:`~freecap_graph.matching.posing.STATUS_CODES`).
        R_cw: (3, 3), t_cw: (3,) world-to-camera pose (NaN unless ok).
        rms_px: RMS reprojection error of the used keypoints, pixels.
        mean_err_m: mean error of the used pairs, metres at depth.
        pair_err_m: (n,) each pair's error (NaN where not usable), used or not.
    """

    status: int
    R_cw: np.ndarray
    t_cw: np.ndarray
    rms_px: float
    mean_err_m: float
    pair_err_m: np.ndarray


@dataclass(frozen=True, eq=False)
class PoseRecord:
    """The pose of one frame from the n pairs of its key present there, with the PnP's flags.

    Attributes:
        pose: the frame's pose and errors.
        pair_used: (n,) bool. pair_flipped: (n,) bool (mirrored keypoints fit better).
    """

    pose: FramePose
    pair_used: np.ndarray
    pair_flipped: np.ndarray


@dataclass(frozen=True, eq=False)
class PairEval:
    """Per-frame poses for a set of pairs and each pair's per-frame error.

    Attributes:
        pairs: the (n,) sorted pairs.
        poses: the F frames' poses; ``status`` is -1 where no pair is present (or the
            frame was not posed), ``pair_err_m`` (n, F) is NaN where a pair is absent or
            unusable.

    F is the number of frames the core holds: entry j is frame ``first_frame + j`` of its
    :class:`~freecap_graph.matching.frame_store.FrameStore` (all frames, from 0, unless
    some were forgotten).
    """

    pairs: tuple[Pair, ...]
    poses: FramePoses


class PoseCache:
    """The memoised per-frame poses of one camera's core.

    Args:
        K: (3, 3) the camera's intrinsic matrix.
        params: PCM parameters.

    Attributes:
        records: every pose computed, in insertion order (:meth:`mark`).
    """

    def __init__(self, K: np.ndarray, params: PcmParams) -> None:
        self.K = K
        self.params = params
        self.records: dict[PoseKey, PoseRecord] = {}
        self._params_other: PcmParams | None = None

    def copy(self) -> PoseCache:
        """A copy whose records later additions here do not reach (records are shared)."""
        c = copy.copy(self)
        c.records = dict(self.records)
        return c

    def forget_before(self, f: int) -> None:
        """Drop the records of frames < ``f``."""
        self.records = {k: v for k, v in self.records.items() if k[0] >= f}

    def mark(self) -> int:
        """A mark for :meth:`since` (the cache only grows while a decision runs, in
        insertion order)."""
        return len(self.records)

    def since(self, mark: int) -> list[tuple[PoseKey, PoseRecord]]:
        """The records added since ``mark``, as (key, record) pairs."""
        return list(itertools.islice(self.records.items(), mark, None))

    def merge(self, records: list[tuple[PoseKey, PoseRecord]], first_frame: int) -> None:
        """Add records computed elsewhere (a record already here is the same); those of
        frames before ``first_frame`` (forgotten meanwhile) are dropped."""
        f0 = first_frame
        for key, rec in records:
            if not (f0 and key[0] < f0):
                self.records.setdefault(key, rec)

    def _params_for(self, refine: bool) -> PcmParams:
        if refine == self.params.pnp.refine_lm:
            return self.params
        if self._params_other is None:
            self._params_other = dataclasses.replace(self.params, pnp=dataclasses.replace(
                self.params.pnp, refine_lm=refine))
        return self._params_other

    def evaluate(self, store: FrameStore, pairs: list[Pair], lids: np.ndarray,
                 cids: np.ndarray, pl: np.ndarray, pc: np.ndarray,
                 frames: np.ndarray | None = None, refine: bool | None = None) -> PairEval:
        """Per-frame poses of ``pairs`` and each pair's per-frame error (metres).

        Only ``frames`` (sorted frame indices; default all held) are posed; the others come
        back with status -1 and NaN. ``refine`` (default ``pnp.refine_lm``) runs the LM
        refinement; the decision's intermediate evaluations skip it and only the final one
        refines. ``pl``, ``pc`` and the result are over the frames ``store`` holds (see
        :meth:`~freecap_graph.matching.frame_store.FrameStore.presence`).
        """
        refine = self.params.pnp.refine_lm if refine is None else bool(refine)
        pairs_t = tuple(sorted(pairs))
        f0 = store.first_frame
        F = store.num_frames - f0
        n = len(pairs_t)
        status = np.full(F, -1, np.int8)
        R = np.full((F, 3, 3), np.nan)
        t = np.full((F, 3), np.nan)
        rms = np.full(F, np.nan)
        mean_err = np.full(F, np.nan)
        err = np.full((n, F), np.nan)
        if n == 0:
            return PairEval(pairs_t, FramePoses(status, R, t, rms, mean_err, err))
        r = np.searchsorted(lids, [a for a, _ in pairs_t])
        c = np.searchsorted(cids, [b for _, b in pairs_t])
        present = pl[r] & pc[c]                                             # (n, F)
        fr = np.arange(f0, f0 + F) if frames is None else np.asarray(frames, np.int64)
        store.check_held(fr)
        fr = fr[present[:, fr - f0].any(axis=0)]
        keys, missing = {}, []
        for f in fr.tolist():
            key = (f, tuple(pairs_t[k] for k in np.flatnonzero(present[:, f - f0]).tolist()),
                   refine)
            keys[f] = key
            if key not in self.records:
                missing.append(f)
        if missing:
            missing_a = np.asarray(missing, np.int64)
            self.compute(store, pairs_t, missing_a, present[:, missing_a - f0], keys, refine)
        for f, key in keys.items():
            pose = self.records[key].pose
            j = f - f0
            status[j], R[j], t[j], rms[j], mean_err[j] = (pose.status, pose.R_cw, pose.t_cw,
                                                          pose.rms_px, pose.mean_err_m)
            err[present[:, j], j] = pose.pair_err_m
        return PairEval(pairs_t, FramePoses(status, R, t, rms, mean_err, err))

    def compute(self, store: FrameStore, pairs_t: tuple[Pair, ...], frames: np.ndarray,
                pres: np.ndarray, keys: dict[int, PoseKey], refine: bool) -> None:
        """Pose ``frames`` for ``pairs_t`` and cache each frame under ``keys[f]``
        (``pres``: (n, len(frames)) which pairs are present at each), over the pairs
        present at that frame. A refined pose starts from the cached unrefined one of the
        same frame and pairs where there is one (exactly the same result, one PnP and the
        flip/outlier steps fewer)."""
        Xp, xp, xfp = store.gather(pairs_t, frames)
        groups = [(np.arange(len(frames)), None)]
        if refine:
            base = [(f, keys[f][1], False) for f in frames.tolist()]
            has = np.array([b in self.records for b in base], bool)
            if has.any():
                n = len(pairs_t)
                st = np.zeros(int(has.sum()), np.int8)
                R0 = np.full((len(st), 3, 3), np.nan)
                t0 = np.full((len(st), 3), np.nan)
                use0 = np.zeros((n, len(st)), bool)
                flip0 = np.zeros((n, len(st)), bool)
                for i, j in enumerate(np.flatnonzero(has).tolist()):
                    rec = self.records[base[j]]
                    sel = pres[:, j]
                    st[i], R0[i], t0[i] = rec.pose.status, rec.pose.R_cw, rec.pose.t_cw
                    use0[sel, i], flip0[sel, i] = rec.pair_used, rec.pair_flipped
                init = PosingResult(FramePoses(st, R0, t0, np.zeros(len(st)),
                                               np.zeros(len(st)), np.zeros((n, len(st)))),
                                    use0, flip0)
                groups = [(np.flatnonzero(has), init), (np.flatnonzero(~has), None)]
        params = self._params_for(refine)
        for idx, init in groups:
            if len(idx) == 0:
                continue
            res = frame_poses(Xp[:, idx], xp[:, idx], xfp[:, idx], pres[:, idx], self.K,
                              params, init=init)
            fp = res.poses
            for i, j in enumerate(idx.tolist()):
                f = int(frames[j])
                sel = pres[:, j]
                self.records[keys[f]] = PoseRecord(
                    FramePose(int(fp.status[i]), fp.R_cw[i], fp.t_cw[i], float(fp.rms_px[i]),
                              float(fp.mean_err_m[i]), fp.pair_err_m[sel, i]),
                    res.pair_used[sel, i], res.pair_flipped[sel, i])

    def frame_pose(self, store: FrameStore, f: int, pairs: list[Pair]
                   ) -> tuple[tuple[Pair, ...], FramePose] | None:
        """Pose of frame ``f`` from those ``pairs`` present in it (cached, like
        :meth:`evaluate`): ``(present_pairs, pose)`` or None when no pair is present."""
        ls = set(store.lidar_presence.ids_at(f).tolist())
        cs = set(store.camera_presence.ids_at(f).tolist())
        sub = tuple(sorted((a, b) for a, b in pairs if a in ls and b in cs))
        if not sub:
            return None
        refine = self.params.pnp.refine_lm
        key = (f, sub, refine)
        if key not in self.records:
            self.compute(store, sub, np.array([f], np.int64), np.ones((len(sub), 1), bool),
                         {f: key}, refine)
        return sub, self.records[key].pose
