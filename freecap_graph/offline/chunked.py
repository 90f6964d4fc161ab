"""Long offline sessions as overlapping time chunks, solved independently and stitched.

Pure and executor-agnostic: ``plan_chunks`` cuts the LiDAR state grid, ``slice_problem``
makes one ``GraphProblem`` per chunk, any order-preserving ``map``-like callable solves them
(the built-in ``map``, ``concurrent.futures.Executor.map``, or ``cluster.client_map`` over
a Dask client), and ``stitch`` joins the solutions into one ``GraphSolution``.

Stitching: consecutive chunks share ``overlap`` states. Each chunk's outer quarter of an
overlap is dropped (near its own ends a chunk lacks the evidence beyond them; measured on
the tiny scene, its camera poses there were off by up to 3.8 m for ~3 states), the two
estimates are crossfaded linearly over the overlap's central half, and every other state
comes from the one chunk that covers it. Joints are averaged where finite; camera poses
are blended on SE(3) (rotation along the geodesic, translation linearly) over the chunks
that flag the pose valid.

What differs from one full solve: each chunk estimates bone lengths from its own LiDAR
frames (``factors.problem.bone_lengths_m``: on short chunks this dominates the difference,
and ``build_graph`` takes no session-wide lengths), runs its own outlier pass, and has no
smoothness factor across its ends; a person gets variables in a chunk only with at least
3 states of LiDAR span inside it, so a LiDAR gap that straddles a chunk boundary is left
NaN where the full solve interpolates it. No marginal covariances.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.factors.params import GraphParams
from freecap_graph.factors.problem import GraphProblem
from freecap_graph.offline.solve import GraphSolution, solve_offline

#: ``map_fn(fn, items)``: results of ``fn`` on every item, in order.
MapFn = Callable[[Callable, Sequence], Iterable]


@dataclass(frozen=True)
class ChunkParams:
    """How a long session is cut.

    Attributes:
        chunk_s: longest chunk (s); the chunks are made equally long, at most this (to
            the nearest state).
        overlap_s: time shared by consecutive chunks (s), crossfaded when stitching; less
            than half of ``chunk_s`` so that no state lies in three chunks.
    """

    chunk_s: float = 60.0
    overlap_s: float = 10.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.chunk_s) and self.chunk_s > 0):
            raise ValueError(f"chunk_s must be positive, got {self.chunk_s}")
        if not (0 <= self.overlap_s < self.chunk_s / 2):
            raise ValueError(f"overlap_s must be in [0, chunk_s / 2), got {self.overlap_s} "
                             f"(chunk_s {self.chunk_s})")


@dataclass(frozen=True)
class Chunk:
    """States ``start`` .. ``stop - 1`` of the full problem's grid."""

    start: int
    stop: int

    @property
    def size(self) -> int:
        return self.stop - self.start


DEFAULT_CHUNKS = ChunkParams()
_DEFAULT_GRAPH = GraphParams()


def plan_chunks(timestamps_s: np.ndarray, params: ChunkParams) -> tuple[Chunk, ...]:
    """Cut a state grid of K times into n equal chunks of at most ``chunk_s`` that overlap
    by ``overlap_s`` (converted to states with the grid's median step).

    Returns one chunk covering everything when the grid is no longer than ``chunk_s``.
    Raises ``ValueError`` when a chunk would hold fewer than 3 states.
    """
    K = len(timestamps_s)
    if K == 0:
        return ()
    dt = float(np.median(np.diff(timestamps_s))) if K > 1 else 1.0
    length = round(params.chunk_s / dt)
    overlap = round(params.overlap_s / dt)
    if K <= length:
        return (Chunk(0, K),)
    if length < 3 or length - overlap < 2:
        raise ValueError(f"chunk of {params.chunk_s} s with {params.overlap_s} s overlap is "
                         f"{length} states ({overlap} shared) at {dt:.3g} s a state: too short")
    n = math.ceil((K - overlap) / (length - overlap))
    stride = (K - overlap) / n
    starts = [round(i * stride) for i in range(n)]
    stops = [round((i + 1) * stride) + overlap for i in range(n)]
    stops[-1] = K
    return tuple(Chunk(a, b) for a, b in zip(starts, stops))


def slice_problem(problem: GraphProblem, chunk: Chunk) -> GraphProblem:
    """The problem restricted to the chunk's states (arrays copied, all people and cameras
    kept; a person absent from the chunk simply gets no variables)."""
    s = slice(chunk.start, chunk.stop)
    cams = tuple(replace(c, kp_px=c.kp_px[:, s].copy(), init_wTc=c.init_wTc[s].copy(),
                         init_valid=c.init_valid[s].copy(), active=c.active[s].copy())
                 for c in problem.cameras)
    return replace(problem, timestamps_s=problem.timestamps_s[s].copy(),
                   lidar_kp=problem.lidar_kp[:, s].copy(),
                   lidar_conf=problem.lidar_conf[:, s].copy(),
                   num_points=problem.num_points[:, s].copy(), cameras=cams)


def _ramp(overlap: int) -> np.ndarray:
    """(overlap,) weight of the chunk that *starts* inside an overlap of that many states:
    0 over the first quarter (the chunk's own edge), a linear ramp over the central half,
    1 over the last quarter. The chunk that ends there gets ``1 - ramp``."""
    m = overlap // 4
    n = overlap - 2 * m
    return np.concatenate([np.zeros(m), np.arange(1, n + 1) / (n + 1), np.ones(m)])


def chunk_weights(chunks: Sequence[Chunk], num_states: int) -> np.ndarray:
    """(n, K) stitching weights: 1 in a chunk's own part, crossfaded across each overlap by
    ``_ramp`` (the two chunks' weights sum to 1 there), 0 outside the chunk."""
    w = np.zeros((len(chunks), num_states))
    for i, ch in enumerate(chunks):
        wi = np.ones(ch.size)
        if i > 0 and chunks[i - 1].stop > ch.start:
            o = chunks[i - 1].stop - ch.start
            wi[:o] = _ramp(o)
        if i + 1 < len(chunks) and ch.stop > chunks[i + 1].start:
            o = ch.stop - chunks[i + 1].start
            wi[-o:] = np.minimum(wi[-o:], 1.0 - _ramp(o))
        w[i, ch.start:ch.stop] = wi
    return w


def blend_poses(T_acc: np.ndarray, T_new: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """(n, 4, 4) poses moved a fraction ``alpha`` (n,) of the way from ``T_acc`` to
    ``T_new``: rotation along the geodesic, translation linearly."""
    R0 = Rotation.from_matrix(T_acc[:, :3, :3])
    dR = (R0.inv() * Rotation.from_matrix(T_new[:, :3, :3])).as_rotvec()
    out = np.tile(np.eye(4), (len(alpha), 1, 1))
    out[:, :3, :3] = (R0 * Rotation.from_rotvec(alpha[:, None] * dR)).as_matrix()
    out[:, :3, 3] = (1 - alpha[:, None]) * T_acc[:, :3, 3] + alpha[:, None] * T_new[:, :3, 3]
    return out


def stitch(problem: GraphProblem, chunks: Sequence[Chunk],
           solutions: Sequence[GraphSolution]) -> GraphSolution:
    """Join per-chunk solutions (in chunk order) into one on the full grid."""
    if len(chunks) != len(solutions):
        raise ValueError(f"{len(chunks)} chunks but {len(solutions)} solutions")
    K, P = problem.num_states, problem.num_people
    W = chunk_weights(chunks, K)
    num = np.zeros((P, K, 24, 3))
    den = np.zeros((P, K))
    for ch, sol, w in zip(chunks, solutions, W):
        J = sol.joints.joints_w
        ok = np.isfinite(J).all((-1, -2))
        wk = np.where(ok, w[None, ch.start:ch.stop], 0.0)
        num[:, ch.start:ch.stop] += np.where(ok[..., None, None], J, 0.0) * wk[..., None, None]
        den[:, ch.start:ch.stop] += wk
    with np.errstate(invalid="ignore", divide="ignore"):
        joints = np.where(den[..., None, None] > 0, num / den[..., None, None], np.nan)

    cams, valid = [], []
    for c in range(len(problem.cameras)):
        T = np.tile(np.eye(4), (K, 1, 1))
        acc_w = np.zeros(K)
        best_w = np.zeros(K)
        for ch, sol, w in zip(chunks, solutions, W):
            s = slice(ch.start, ch.stop)
            Tc, vc, wc = sol.cameras[c].wTc, sol.cameras[c].valid, w[s]
            # where no chunk is valid, keep the estimate of the chunk with most weight
            none_valid = acc_w[s] == 0
            take = none_valid & ~vc & (wc > best_w[s])
            T[s][take] = Tc[take]
            best_w[s] = np.where(take, wc, best_w[s])
            # valid poses: running weighted blend
            use = vc & (wc > 0)
            first = use & none_valid
            T[s][first] = Tc[first]
            more = use & ~none_valid
            if more.any():
                alpha = wc[more] / (acc_w[s][more] + wc[more])
                T[s][more] = blend_poses(T[s][more], Tc[more], alpha)
            acc_w[s] += np.where(use, wc, 0.0)
        cams.append(T)
        valid.append(acc_w > 0)

    dropped = tuple(dict.fromkeys(d for sol in solutions for d in sol.dropped_associations))
    per_chunk = [dict(sol.stats, start=ch.start, stop=ch.stop)
                 for ch, sol in zip(chunks, solutions)]
    stats = {"chunks": len(chunks),
             "iterations": int(sum(s.get("iterations", 0) for s in per_chunk)),
             "build_s": float(sum(s.get("build_s", 0.0) for s in per_chunk)),
             "solve_s": float(sum(s.get("solve_s", 0.0) for s in per_chunk)),
             "variables": int(sum(s.get("variables", 0) for s in per_chunk)),
             "per_chunk": per_chunk}
    return GraphSolution.on_grid(problem.timestamps_s, problem.track_ids,
                                 tuple(c.camera_id for c in problem.cameras), joints, cams, valid,
                                 None, None, dropped, stats)


def solve_chunked(problem: GraphProblem, params: GraphParams = _DEFAULT_GRAPH,
                  chunking: ChunkParams = DEFAULT_CHUNKS, map_fn: MapFn = map) -> GraphSolution:
    """``solve_offline`` on overlapping chunks, solved through ``map_fn``, then stitched.

    Args:
        problem: the full problem.
        params: graph parameters (the same for every chunk).
        chunking: chunk and overlap lengths.
        map_fn: ``map_fn(fn, items)`` returning ``fn(item)`` for each item in order; the
            built-in ``map`` solves in this process, an executor's ``map`` in parallel.
    """
    chunks = plan_chunks(problem.timestamps_s, chunking)
    pieces = [slice_problem(problem, ch) for ch in chunks]
    solutions = list(map_fn(functools.partial(solve_offline, params=params), pieces))
    return stitch(problem, chunks, solutions)
