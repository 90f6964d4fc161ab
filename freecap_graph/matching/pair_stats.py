"""Per track pair sums over every frame a PCM core has seen.

For each (LiDAR track, camera track) pair the core keeps, in a :class:`Grid`, the quantised
sums of body-pose similarity (Eq. 1), OptMatch's votes and co-presence counts, and the
mirrored body-pose similarity of the frames it has forgotten. Sums are exact integers
(:func:`~freecap_graph.matching.similarity.quantise_sum`), so they are the same however
the frames arrived in chunks and whichever frames were freed: :class:`PairStats` is what
lets a stream forget old frames and still decide as if it held them all.
"""

from __future__ import annotations

import numpy as np

from freecap_graph.core.skeleton import NUM_BODY_POSE_JOINTS
from freecap_graph.matching.alignment import CameraFrames
from freecap_graph.matching.frame_store import Pair
from freecap_graph.matching.optmatch import FrameMatch
from freecap_graph.matching.similarity import (
    frame_cosine_similarity,
    mean_similarity,
    mirror_unit_pose,
    normalise_body_pose,
    paired_cosine_similarity,
    quantise_sum,
)


def mirror_units(lidar_bp: np.ndarray, camera_bp: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(P, F, 69) mirrored unit LiDAR body poses and (M, F, 69) unit camera ones of
    (P, F, 23, 3), (M, F, 23, 3) body poses, C-contiguous (the inputs made C-contiguous
    first: each row is then normalised the same way, whatever array it came in)."""
    lu = mirror_unit_pose(normalise_body_pose(np.ascontiguousarray(lidar_bp)))
    cu = normalise_body_pose(np.ascontiguousarray(camera_bp))
    return np.ascontiguousarray(lu), np.ascontiguousarray(cu)


def mirror_sums(cf: CameraFrames, pairs: list[Pair]) -> tuple[np.ndarray, np.ndarray]:
    """(n,) quantised sums and counts over ``cf``'s frames of the cosine similarity of
    each pair's body poses with the LiDAR one mirrored left/right (0 for a pair whose
    tracks ``cf`` does not hold). The same bit for bit however the frames are split into
    chunks and however many pairs are asked for
    (:func:`~freecap_graph.matching.similarity.paired_cosine_similarity`), so
    :meth:`PairStats.fold_mirror` can sum the frames a core frees ahead of time."""
    mq = np.zeros(len(pairs), np.int64)
    mn = np.zeros(len(pairs), np.int64)
    lrow = {int(v): k for k, v in enumerate(cf.lidar_ids)}
    crow = {int(v): k for k, v in enumerate(cf.camera_ids)}
    sel = [k for k, (a, b) in enumerate(pairs) if a in lrow and b in crow]
    if sel:
        r, ri = np.unique([lrow[pairs[k][0]] for k in sel], return_inverse=True)
        c, ci = np.unique([crow[pairs[k][1]] for k in sel], return_inverse=True)
        lu, cu = mirror_units(cf.lidar_bp[r], cf.camera_bp[c])
        sim, valid = paired_cosine_similarity(lu[ri], cu[ci])                 # (s, F)
        q, n = quantise_sum(sim.T[:, :, None], valid.T[:, :, None])        # (s, 1)
        mq[sel], mn[sel] = q[:, 0], n[:, 0]
    return mq, mn


class Grid:
    """int64 matrices over (LiDAR id, camera id) that grow as new ids appear."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self._l: dict[int, int] = {}
        self._c: dict[int, int] = {}
        self._a = {n: np.zeros((0, 0), np.int64) for n in names}

    def _rows(self, ids, table: dict[int, int]) -> np.ndarray:
        out = np.empty(len(ids), np.int64)
        for k, v in enumerate(np.asarray(ids).tolist()):
            r = table.get(v)
            if r is None:
                r = table[v] = len(table)
            out[k] = r
        return out

    def _fit(self) -> None:
        P, M = len(self._l), len(self._c)
        for n, a in self._a.items():
            if a.shape != (P, M):
                b = np.zeros((max(P, a.shape[0]), max(M, a.shape[1])), np.int64)
                b[:a.shape[0], :a.shape[1]] = a
                self._a[n] = b

    def add(self, name: str, lids, cids, values: np.ndarray) -> None:
        """Add a (len(lids), len(cids)) matrix."""
        r, c = self._rows(lids, self._l), self._rows(cids, self._c)
        self._fit()
        if len(r) and len(c):
            self._a[name][np.ix_(r, c)] += values

    def add_pairs(self, name: str, lids, cids) -> None:
        """Add 1 at each (lids[k], cids[k])."""
        r, c = self._rows(lids, self._l), self._rows(cids, self._c)
        self._fit()
        np.add.at(self._a[name], (r, c), 1)

    def get_pairs(self, name: str, lids, cids) -> np.ndarray:
        """(n,) values at each (lids[k], cids[k]), 0 for ids never added."""
        a = self._a[name]
        r = np.array([self._l.get(v, -1) for v in np.asarray(lids).tolist()], np.int64)
        c = np.array([self._c.get(v, -1) for v in np.asarray(cids).tolist()], np.int64)
        ok = (r >= 0) & (c >= 0)
        out = np.zeros(len(r), np.int64)
        out[ok] = a[r[ok], c[ok]]
        return out

    def copy(self) -> Grid:
        g = Grid(())
        g._l, g._c = dict(self._l), dict(self._c)
        g._a = {n: a.copy() for n, a in self._a.items()}
        return g

    def get(self, name: str, lids, cids) -> np.ndarray:
        """(len(lids), len(cids)) values, 0 for ids never added."""
        a = self._a[name]
        r = np.array([self._l.get(v, -1) for v in np.asarray(lids).tolist()], np.int64)
        c = np.array([self._c.get(v, -1) for v in np.asarray(cids).tolist()], np.int64)
        out = np.zeros((len(r), len(c)), np.int64)
        rr, cc = r >= 0, c >= 0
        if rr.any() and cc.any():
            out[np.ix_(rr, cc)] = a[np.ix_(r[rr], c[cc])]
        return out


class PairStats:
    """The per-pair sums of one core, and the mirrored similarity it derives from them.

    Attributes:
        grid: the sums over every frame seen: ``sim_q`` / ``sim_n`` (body-pose
            similarity), ``votes`` and ``copresent`` (OptMatch), ``mirror_q`` /
            ``mirror_n`` (mirrored similarity of the frames forgotten).
    """

    def __init__(self) -> None:
        self.grid = Grid(("sim_q", "sim_n", "votes", "copresent", "mirror_q", "mirror_n"))
        self._mirror: dict[tuple, float] = {}   # ((lidar, camera), frames) -> similarity

    def copy(self) -> PairStats:
        s = PairStats()
        s.grid = self.grid.copy()
        s._mirror = dict(self._mirror)
        return s

    @property
    def mirror_memo_size(self) -> int:
        """How many mirrored similarities are memoised."""
        return len(self._mirror)

    def add_similarity(self, cf: CameraFrames) -> None:
        """Add the body-pose similarity sums of ``cf``'s frames."""
        sim, valid = frame_cosine_similarity(normalise_body_pose(cf.lidar_bp),
                                             normalise_body_pose(cf.camera_bp))
        q, n = quantise_sum(sim, valid)
        self.grid.add("sim_q", cf.lidar_ids, cf.camera_ids, q)
        self.grid.add("sim_n", cf.lidar_ids, cf.camera_ids, n)

    def add_optmatch(self, fm: FrameMatch) -> None:
        """Count one OptMatch frame: its co-visible candidates and its winning pairs."""
        if len(fm.candidates):
            self.grid.add_pairs("copresent", fm.candidates[:, 0], fm.candidates[:, 1])
        if len(fm.pairs):
            self.grid.add_pairs("votes", fm.pairs[:, 0], fm.pairs[:, 1])

    def similarity(self, lids, cids, min_common_frames: int) -> np.ndarray:
        """(P, M) mean body-pose similarity (NaN with fewer common frames)."""
        return mean_similarity(self.grid.get("sim_q", lids, cids),
                               self.grid.get("sim_n", lids, cids), min_common_frames)

    def votes(self, lids, cids) -> tuple[np.ndarray, np.ndarray]:
        """(P, M) int64 OptMatch votes and co-presence counts."""
        return self.grid.get("votes", lids, cids), self.grid.get("copresent", lids, cids)

    def mirrored_similarity(self, pairs: list[Pair], chunks: list[CameraFrames],
                            num_frames: int, min_common_frames: int) -> np.ndarray:
        """(n,) mean cosine similarity of each pair's body poses with one of them mirrored
        left/right, over the frames forgotten (summed in ``grid``) and the ``chunks`` held
        (NaN with fewer than ``min_common_frames`` common frames). Computed on demand and
        memoised per ``num_frames`` (the frames seen so far)."""
        todo = [pr for pr in dict.fromkeys(pairs) if (pr, num_frames) not in self._mirror]
        if todo:
            la, ca = [a for a, _ in todo], [b for _, b in todo]
            mq = self.grid.get_pairs("mirror_q", la, ca)     # (frames forgotten)
            mn = self.grid.get_pairs("mirror_n", la, ca)
            for cf in chunks:
                q, n = mirror_sums(cf, todo)
                mq += q
                mn += n
            sf = mean_similarity(mq, mn, min_common_frames)
            for pr, v in zip(todo, sf.tolist()):
                self._mirror[(pr, num_frames)] = v
        return np.array([self._mirror[(pr, num_frames)] for pr in pairs], np.float64)

    def forget_memo(self, num_frames: int) -> None:
        """Drop the memoised mirrored similarities of other frame counts than
        ``num_frames`` (only the newest can be used again)."""
        self._mirror = {k: v for k, v in self._mirror.items() if k[1] == num_frames}

    def fold_mirror(self, freed: list[CameraFrames]) -> None:
        """Add the mirrored body-pose similarity sums of the ``freed`` frames, every pair of
        their tracks at once (the same values as :func:`mirror_sums`: each frame's value
        only depends on the two poses), to the grid."""
        if not freed:
            return
        lids = np.unique(np.concatenate([cf.lidar_ids for cf in freed]))
        cids = np.unique(np.concatenate([cf.camera_ids for cf in freed]))
        P, M, F = len(lids), len(cids), sum(cf.num_frames for cf in freed)
        if P == 0 or M == 0:
            return
        # the freed frames as one chunk over the union of their tracks (NaN: absent)
        lbp = np.full((P, F, NUM_BODY_POSE_JOINTS, 3), np.nan)
        cbp = np.full((M, F, NUM_BODY_POSE_JOINTS, 3), np.nan)
        t = 0
        for cf in freed:
            lbp[np.searchsorted(lids, cf.lidar_ids), t:t + cf.num_frames] = cf.lidar_bp
            cbp[np.searchsorted(cids, cf.camera_ids), t:t + cf.num_frames] = cf.camera_bp
            t += cf.num_frames
        q = np.zeros((P, M), np.int64)
        n = np.zeros((P, M), np.int64)
        step = max(1, 2 ** 14 // (P * M))                # (bounded temporaries)
        for t0 in range(0, F, step):
            lu, cu = mirror_units(lbp[:, t0:t0 + step], cbp[:, t0:t0 + step])
            sim, valid = paired_cosine_similarity(lu[:, None], cu[None])     # (P, M, f)
            dq, dn = quantise_sum(sim.transpose(2, 0, 1), valid.transpose(2, 0, 1))
            q += dq
            n += dn
        self.grid.add("mirror_q", lids, cids, q)
        self.grid.add("mirror_n", lids, cids, n)
