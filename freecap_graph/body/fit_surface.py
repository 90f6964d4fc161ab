"""The body surface for the point terms of the SMPL fit: skinned vertices and normals, a
coarse-to-fine vertex set for nearest-vertex matching, and the per-frame LiDAR points."""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from freecap_graph.body.fit_types import NUM_BETAS, FitInputError
from freecap_graph.body.so3 import bmv

if TYPE_CHECKING:
    from freecap_graph.body.model import BodyModel


@dataclass(frozen=True, eq=False)
class Surface:
    """The model surface for point terms: full-resolution vertex data plus a coarse,
    evenly spread vertex subset for the first stage of the nearest-vertex search."""

    v_template: np.ndarray   # (V, 3)
    shapedirs: np.ndarray    # (V, 3, 10)
    weights: np.ndarray      # (V, 24)
    dominant: np.ndarray     # (V,) joint with the largest skinning weight
    normals: np.ndarray      # (V, 3) rest normals
    coarse: np.ndarray       # (S,) coarse vertex indices
    candidates: np.ndarray   # (S, K) full vertices nearest to each coarse one (rest pose)


def vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals of a mesh (V, 3) with faces (F, 3)."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.zeros_like(v)
    for c in range(3):
        np.add.at(out, f[:, c], n)
    return out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)


CANDIDATES_PER_COARSE = 32


_SURFACES: weakref.WeakKeyDictionary[BodyModel, dict[int, Surface]] = \
    weakref.WeakKeyDictionary()


def point_surface(model: BodyModel, num: int) -> Surface:
    """The (cached) point-matching surface of ``model`` with ``num`` coarse vertices."""
    per_model = _SURFACES.setdefault(model, {})
    if num not in per_model:
        per_model[num] = _build_surface(model, num)
    return per_model[num]


def _build_surface(model: BodyModel, num: int) -> Surface:
    from scipy.spatial import cKDTree

    V = model.num_vertices
    rng = np.random.default_rng(0)
    # Even coverage: one vertex per voxel, then a fixed random subset of those.
    v = model.v_template
    idx = np.arange(V)
    for voxel in (0.02, 0.03, 0.04, 0.06, 0.09):
        key = np.floor(v / voxel).astype(np.int64)
        _, first = np.unique(key, axis=0, return_index=True)
        idx = np.sort(first)
        if len(idx) <= 2 * num:
            break
    if len(idx) > num:
        idx = np.sort(rng.choice(idx, num, replace=False))
    k = min(CANDIDATES_PER_COARSE, V)
    cand = cKDTree(v).query(v[idx], k=k)[1].reshape(len(idx), k)
    return Surface(v, model.shapedirs[..., :NUM_BETAS], model.weights,
                   np.argmax(model.weights, axis=1), vertex_normals(v, model.faces), idx,
                   cand.astype(np.int64))


def skin_vertices(surf: Surface, G: np.ndarray, p: np.ndarray, J_rest: np.ndarray,
                  beta: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Posed vertices and normals (normal turned by the dominant joint) of ``idx``.

    Args:
        idx: (S,) vertex indices shared by all frames, or (F, ...) per frame.
    Returns:
        (F, ..., 3) vertices and unit normals.
    """
    t = p - np.einsum("fjab,jb->fja", G, J_rest)                 # (F, 24, 3)
    A = np.concatenate([G.reshape(*G.shape[:2], 9), t], axis=-1)  # (F, 24, 12)
    v_rest = surf.v_template[idx] + surf.shapedirs[idx] @ beta
    if idx.ndim == 1:
        B = np.matmul(surf.weights[idx], A)                       # (F, S, 12)
        Gd = G[:, surf.dominant[idx]]
        v_rest = np.broadcast_to(v_rest, B.shape[:-1] + (3,))
        n_rest = surf.normals[idx]
    else:
        F = G.shape[0]
        flat = idx.reshape(F, -1)
        B = np.matmul(surf.weights[flat], A).reshape(idx.shape + (12,))
        fi = np.arange(F).reshape((F,) + (1,) * (idx.ndim - 1))
        Gd = G[fi, surf.dominant[idx]]
        n_rest = surf.normals[idx]
    Rb = B[..., :9].reshape(B.shape[:-1] + (3, 3))
    verts = bmv(Rb, v_rest) + B[..., 9:]
    normals = bmv(Gd, np.broadcast_to(n_rest, Gd.shape[:-1]))
    return verts, normals


def prepare_points(points: Sequence[np.ndarray | None] | None, F: int, max_n: int
                   ) -> tuple[np.ndarray, np.ndarray] | None:
    """Dense (F, M, 3) points and (F, M) validity, evenly subsampled to at most max_n."""
    if points is None:
        return None
    if len(points) != F:
        raise FitInputError(f"points: expected a list of {F} arrays (one per frame) or None, "
                            f"got {len(points)}")
    sub = []
    for f, pts in enumerate(points):
        if pts is None:
            sub.append(np.zeros((0, 3)))
            continue
        a = np.asarray(pts, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 3:
            raise FitInputError(f"points[{f}]: expected (N, 3), got {a.shape}")
        a = a[np.all(np.isfinite(a), axis=1)]
        if len(a) > max_n:
            a = a[np.linspace(0, len(a) - 1, max_n).astype(np.int64)]
        sub.append(a)
    M = max((len(a) for a in sub), default=0)
    if M == 0:
        return None
    X = np.zeros((F, M, 3))
    ok = np.zeros((F, M), bool)
    for f, a in enumerate(sub):
        X[f, :len(a)] = a
        ok[f, :len(a)] = True
    return X, ok
