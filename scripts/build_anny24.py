"""Build ``freecap_graph/body/assets/anny24.npz``: an open SMPL-format body model from Anny.

Anny (NAVER Labs, code Apache-2.0) is a parametric body model built on the MakeHuman assets
(CC0). This tooling script turns Anny's own MakeHuman topology and skeleton into a file with
the key layout of the official SMPL ``.npz`` release, so that ``freecap_graph.body.model``
reads it and a user's real ``SMPL_NEUTRAL.npz`` with the same code. The runtime never
imports anny; only this script does.

It deliberately never touches Anny's ``smpl``/``smplx`` topologies or its SMPL conversion
helpers: those download non-commercial data.

Run it in a separate tooling venv (anny pulls torch, warp-lang, roma)::

    python3.11 -m venv /work/anny_venv
    /work/anny_venv/bin/pip install torch==2.13.0   # CPU build first
    /work/anny_venv/bin/pip install anny scipy
    ANNY_CACHE_DIR=/work/anny_cache /work/anny_venv/bin/python scripts/build_anny24.py

What the script does (each step is a function below):

1. Shapes. ``N`` adult phenotypes are sampled from Anny's ``SimpleShapeDistribution``
   (WHO-calibrated height/weight/muscle/proportions given age) with the morphological age
   uniform in [18, 70] years and gender uniform in [0, 1]. For each, Anny gives the rest
   (A-pose) vertices and bone heads.
2. T-pose. The A-pose is brought to an SMPL-like T-pose with linear blend skinning on Anny's
   own skinning weights: each upper arm is rotated about the shoulder joint (minimal rotation)
   so that shoulder->elbow points along the body's lateral axis, then each forearm about the
   elbow so that elbow->wrist does too. Legs, spine and head keep Anny's rest pose (legs stay
   ~5 deg apart). The rotations are computed per shape, so every sample is in the same pose.
3. Axes. Anny is z-up, facing -y, left = +x. The asset uses SMPL's canonical axes: y-up,
   facing +z, left = +x, i.e. ``(x, y, z)_smpl = (x, z, -y)_anny`` (a rotation, det +1).
   Metres; the origin is Anny's root bone head (between the hip joints).
4. Mesh. Anny's default topology (13718 vertices) has four closed components: the body, two
   eyeballs and the tongue. Only the body is kept (13348 vertices, watertight).
5. ``v_template`` / ``shapedirs``: PCA over the T-posed sample meshes; ``v_template`` is the
   sample mean, ``shapedirs[..., k] = sigma_k * u_k`` so that ``beta ~ N(0, I)`` reproduces
   the sampled population's first 10 principal components. Signs: component 0 grows stature,
   the others have their largest-magnitude entry positive.
6. Joints (SMPL-24 tree of ``freecap_graph.core.skeleton``). Each SMPL joint is an Anny bone
   head (or a mean of heads), see ``SMPL_JOINT_FROM_ANNY``. Over the samples the joints are
   regressed linearly on the shape coefficients, which defines the model's joint at every
   beta. ``J_regressor`` row j is then a sparse combination of the vertices around joint j
   (the triangles that rays cast from the joint hit first, grown by two rings) that sums to
   one and reproduces that linear joint on the template and along every shape direction to
   ``--tol-mm`` per coordinate, with the least total |w| (a linear programme). A convex
   combination cannot do it for every joint (the logs print the best convex fit: up to
   ~10 mm off at spine3, ~7 mm at the knees), so some rows carry a little negative mass
   (logged per joint, at most ~3). Extremities come out convex.
7. ``weights``: Anny's per-vertex bone weights summed onto SMPL joints through
   ``SMPL_WEIGHTS_FROM_ANNY`` (every Anny bone goes to the SMPL joint whose rotation moves it).
8. ``coco17_regressor``: the first 17 keypoints of Anny's shipped COCO regressor
   (``anny/data/keypoints/coco.pth``; its first 17 labels are COCO-17's, in order). The eye
   rows, which put weight on the removed eyeball vertices, are refitted on body vertices
   within 4 cm as in step 6.
9. ``posedirs``: zeros of the SMPL shape (V, 3, 207). Anny has no pose-corrective blend
   shapes (plain LBS); the loader sees an all-zero ``posedirs`` and skips the pose blend.
"""

from __future__ import annotations

import argparse
import fnmatch
import importlib.util
import logging
import pathlib
import sys

import numpy as np
from scipy.optimize import nnls

logger = logging.getLogger("build_anny24")

REPO = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_OUT = REPO / "freecap_graph" / "body" / "assets" / "anny24.npz"

# (x, y, z)_smpl = A_SMPL_FROM_ANNY @ (x, y, z)_anny
A_SMPL_FROM_ANNY = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

# SMPL joint -> Anny bone heads averaged to give its position ("{s}" = side L/R).
SMPL_JOINT_FROM_ANNY: dict[str, tuple[str, ...]] = {
    "pelvis": ("root",),
    "hip": ("upperleg01.{s}",),
    "spine1": ("spine03",),
    "knee": ("lowerleg01.{s}",),
    "spine2": ("spine02",),
    "ankle": ("foot.{s}",),
    "spine3": ("spine01",),
    "foot": tuple(f"toe{k}-1.{{s}}" for k in range(1, 6)),  # toe bases (ball of the foot)
    "neck": ("neck01",),
    "collar": ("clavicle.{s}",),  # sternoclavicular end of the clavicle
    "head": ("neck03",),  # top of the cervical chain, ear level (skull rotation centre)
    "shoulder": ("upperarm01.{s}",),
    "elbow": ("lowerarm01.{s}",),
    "wrist": ("wrist.{s}",),
    "hand": tuple(f"finger{k}-1.{{s}}" for k in range(2, 6)),  # knuckles of fingers 2-5
}

# SMPL joint -> Anny bones whose skinning weight it takes (fnmatch patterns; a centre joint
# takes both sides of a sided pattern). Every Anny bone must be claimed exactly once.
SMPL_WEIGHTS_FROM_ANNY: dict[str, tuple[str, ...]] = {
    "pelvis": ("root", "pelvis.{s}", "spine05", "spine04"),
    "hip": ("upperleg01.{s}", "upperleg02.{s}"),
    "spine1": ("spine03",),
    "knee": ("lowerleg01.{s}", "lowerleg02.{s}"),
    "spine2": ("spine02",),
    "ankle": ("foot.{s}",),
    "spine3": ("spine01",),
    "foot": ("toe*.{s}",),
    "neck": ("neck01", "neck02"),
    "collar": ("clavicle.{s}", "shoulder01.{s}"),
    "head": ("neck03", "head", "eye.{s}"),
    "shoulder": ("upperarm01.{s}", "upperarm02.{s}"),
    "elbow": ("lowerarm01.{s}", "lowerarm02.{s}"),
    "wrist": ("wrist.{s}", "metacarpal*.{s}", "finger1-*.{s}"),  # the thumb stays with the wrist
    "hand": ("finger2-*.{s}", "finger3-*.{s}", "finger4-*.{s}", "finger5-*.{s}"),
}

NUM_BETAS = 10
LICENSE_NOTE = (
    "anny24: derived from Anny (NAVER Labs; code Apache-2.0) and its MakeHuman assets (CC0 "
    "1.0). No SMPL data was used. See LICENSE_anny24.md."
)


def _load_skeleton():
    """SMPL-24 names/parents from the repo, without importing the freecap_graph package."""
    spec = importlib.util.spec_from_file_location(
        "_skeleton", REPO / "freecap_graph" / "core" / "skeleton.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["_skeleton"] = mod  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod.SMPL24, mod.COCO17


def _smpl_side(name: str) -> tuple[str, str | None]:
    """('left_knee') -> ('knee', 'L'); ('spine1') -> ('spine1', None)."""
    for prefix, side in (("left_", "L"), ("right_", "R")):
        if name.startswith(prefix):
            return name[len(prefix):], side
    return name, None


def bone_to_joint_map(bone_labels: list[str], smpl_names: tuple[str, ...]) -> np.ndarray:
    """(num_bones,) SMPL joint index that takes each Anny bone's skinning weight."""
    out = np.full(len(bone_labels), -1, dtype=np.int64)
    for j, name in enumerate(smpl_names):
        base, side = _smpl_side(name)
        for pat in SMPL_WEIGHTS_FROM_ANNY[base]:
            # a centre joint (side None) takes both sides of a sided pattern (pelvis.L/R)
            for s in ([side] if side else ["L", "R"]):
                for b, label in enumerate(bone_labels):
                    if fnmatch.fnmatchcase(label, pat.format(s=s)):
                        if out[b] >= 0 and out[b] != j:
                            raise RuntimeError(f"Anny bone {label} claimed by two SMPL joints")
                        out[b] = j
    missing = [bone_labels[b] for b in np.flatnonzero(out < 0)]
    if missing:
        raise RuntimeError(f"Anny bones not mapped to an SMPL joint: {missing}")
    return out


def joint_head_sets(bone_labels: list[str], smpl_names: tuple[str, ...]) -> list[list[int]]:
    """Per SMPL joint, the Anny bone indices whose heads are averaged."""
    out = []
    for name in smpl_names:
        base, side = _smpl_side(name)
        idx = [bone_labels.index(p.format(s=side) if side else p)
               for p in SMPL_JOINT_FROM_ANNY[base]]
        out.append(idx)
    return out


# --- Anny side (torch) ------------------------------------------------------------------


def load_anny():
    import anny
    import torch

    torch.set_default_dtype(torch.float64)
    model = anny.Anny(rig="anny", topology="anny", skinning_method="lbs")
    coco = anny.KeypointsRegressor.coco(model)
    return model, coco


def sample_phenotypes(model, n: int, seed: int) -> dict[str, np.ndarray]:
    import torch
    from anny.shape_distribution import SimpleShapeDistribution

    torch.manual_seed(seed)
    age = torch.distributions.Uniform(torch.tensor(18.0, dtype=torch.float64),
                                      torch.tensor(70.0, dtype=torch.float64))
    dist = SimpleShapeDistribution(model, morphological_age_distribution=age)
    _, pheno = dist.sample(n)
    return {k: v.numpy().copy() for k, v in pheno.items()}


def anny_rest(model, pheno: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Rest (A-pose) vertices (B, V, 3) and bone heads (B, nb, 3) in Anny's frame."""
    import torch

    with torch.no_grad():
        out = model(phenotype_kwargs={k: torch.as_tensor(v) for k, v in pheno.items()})
    return out["rest_vertices"].numpy(), out["rest_bone_heads"].numpy()


def anny_dense_weights(model) -> np.ndarray:
    idx = model.vertex_bone_indices.numpy().astype(np.int64)
    w = model.vertex_bone_weights.numpy()
    dense = np.zeros((idx.shape[0], model.bone_count))
    np.add.at(dense, (np.arange(idx.shape[0])[:, None], idx), w)
    return dense


def check_against_anny(model, pheno, G: np.ndarray, posed: np.ndarray) -> float:
    """Max |our LBS - Anny's own skinning| for the same bone transforms (first sample)."""
    import torch

    p1 = {k: torch.as_tensor(v[:1]) for k, v in pheno.items()}
    with torch.no_grad():
        rest = model(phenotype_kwargs=p1)["rest_bone_poses"]
        W = torch.as_tensor(G[:1]) @ rest  # 'world' parameterization: the posed bone poses
        out = model(pose_parameters=W, phenotype_kwargs=p1, pose_parameterization="world")
    return float(np.abs(out["vertices"].numpy()[0] - posed[0]).max())


# --- T-pose (numpy) ---------------------------------------------------------------------


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) minimal rotation taking direction a to direction b."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    K = np.zeros(a.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + K + (K @ K) / (1.0 + c)[..., None, None]


def tpose_transforms(heads: np.ndarray, parents: list[int], labels: list[str]) -> np.ndarray:
    """(B, nb, 4, 4) world rigid transforms of Anny's bones taking the A-pose to a T-pose.

    Rotations are world-aligned about each rotated bone's rest head; every other bone
    follows its parent.
    """
    B, nb, _ = heads.shape
    local = np.tile(np.eye(4), (B, nb, 1, 1))
    L = labels.index
    for side, sign in (("L", 1.0), ("R", -1.0)):
        x_lat = np.array([sign, 0.0, 0.0])
        sh, el, wr = (heads[:, L(f"upperarm01.{side}")], heads[:, L(f"lowerarm01.{side}")],
                      heads[:, L(f"wrist.{side}")])
        D1 = rotation_between(el - sh, np.broadcast_to(x_lat, sh.shape))
        # The forearm is rotated after D1: its world direction is D1 D2 f, aim it at x_lat.
        D2 = rotation_between(wr - el, np.einsum("bji,j->bi", D1, x_lat))
        for name, D, pivot in ((f"upperarm01.{side}", D1, sh), (f"lowerarm01.{side}", D2, el)):
            b = L(name)
            local[:, b, :3, :3] = D
            local[:, b, :3, 3] = pivot - np.einsum("bij,bj->bi", D, pivot)
    G = np.empty_like(local)
    for b in range(nb):  # Anny's bone order lists parents first
        p = parents[b]
        G[:, b] = local[:, b] if p < 0 else G[:, p] @ local[:, b]
    return G


def skin(verts: np.ndarray, weights: np.ndarray, G: np.ndarray) -> np.ndarray:
    """LBS: (B, V, 3) rest vertices, (V, nb) weights, (B, nb, 4, 4) transforms."""
    blend = np.einsum("vn,knij->kvij", weights, G[..., :3, :], optimize=True)
    return np.einsum("kvij,kvj->kvi", blend[..., :3], verts) + blend[..., 3]


def posed_heads(heads: np.ndarray, G: np.ndarray, parents: list[int]) -> np.ndarray:
    """A bone head moves with its parent's transform (the root with its own)."""
    par = np.array([p if p >= 0 else i for i, p in enumerate(parents)])
    Gp = G[:, par]
    return np.einsum("bnij,bnj->bni", Gp[..., :3, :3], heads) + Gp[..., :3, 3]


# --- fitting (numpy) --------------------------------------------------------------------


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) near-uniform unit directions."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def first_hit(triangles: np.ndarray, origin: np.ndarray, dirs: np.ndarray,
              chunk: int = 16) -> np.ndarray:
    """Index of the first triangle (F, 3, 3) hit by each ray origin + t dirs (t > 0), or -1
    (Moller-Trumbore, all pairs)."""
    v0, e1, e2 = triangles[:, 0], triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    out = np.full(len(dirs), -1, dtype=np.int64)
    for r0 in range(0, len(dirs), chunk):
        d = dirs[r0:r0 + chunk, None, :]  # (R, 1, 3)
        p = np.cross(d, e2[None])
        det = np.sum(e1[None] * p, axis=-1)
        inv = 1.0 / np.where(np.abs(det) < 1e-12, np.nan, det)
        tv = origin - v0
        u = np.sum(tv[None] * p, axis=-1) * inv
        q = np.cross(tv, e1)
        v = np.sum(d * q[None], axis=-1) * inv
        t = np.sum(e2 * q, axis=-1)[None] * inv
        ok = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        t = np.where(ok, t, np.inf)
        best = np.argmin(t, axis=1)
        hit = np.isfinite(t[np.arange(len(best)), best])
        out[r0:r0 + chunk] = np.where(hit, best, -1)
    return out


def shell_vertices(mesh_vertices: np.ndarray, faces: np.ndarray, center: np.ndarray,
                   num_rays: int = 256) -> np.ndarray:
    """Vertices of the first triangles hit by rays cast from ``center`` in all directions:
    the shell of surface that surrounds an interior point, whose convex hull contains it."""
    dirs = fibonacci_sphere(num_rays)
    tri = first_hit(mesh_vertices[faces], center, dirs)
    tri = tri[tri >= 0]
    return np.unique(faces[tri].reshape(-1))


def dilate(vertices: np.ndarray, faces: np.ndarray, num_vertices: int, rings: int) -> np.ndarray:
    """``vertices`` plus their ``rings``-ring neighbourhood on the mesh."""
    from scipy.sparse import coo_matrix

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adj = coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                     shape=(num_vertices,) * 2).tocsr()
    mask = np.zeros(num_vertices)
    mask[vertices] = 1.0
    for _ in range(rings):
        mask = mask + adj @ mask
    return np.flatnonzero(mask > 0)


def _system(basis: np.ndarray, target: np.ndarray, cand: np.ndarray):
    k = len(cand)
    A = basis[:, cand, :].transpose(0, 2, 1).reshape(-1, k)  # rows (config, xyz)
    return np.vstack([A, np.ones((1, k))]), np.concatenate([target.reshape(-1), [1.0]])


def fit_regressor(basis: np.ndarray, target: np.ndarray, cand: np.ndarray,
                  tol_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Sparse vertex weights w, sum 1, reproducing ``target`` on every configuration of
    ``basis`` to ``tol_m`` per coordinate, with the least total |w| (equivalently the least
    negative mass: a convex combination whenever one is within tolerance). A linear
    programme (HiGHS).

    Args:
        basis: (C, V, 3) configurations; for a linear shape space, the template followed by
            the shape directions at one standard deviation.
        target: (C, 3) the point on the template, then its displacement along each direction.
        cand: (K,) candidate vertex indices.
        tol_m: allowed |error| per coordinate and configuration, metres.
    Returns:
        idx: vertex indices with w != 0; w: their weights.
    """
    from scipy.optimize import linprog

    A, b = _system(basis, target, cand)
    k = len(cand)
    Apm = np.hstack([A[:-1], -A[:-1]])
    res = linprog(np.ones(2 * k), A_ub=np.vstack([Apm, -Apm]),
                  b_ub=np.concatenate([b[:-1] + tol_m, tol_m - b[:-1]]),
                  A_eq=np.hstack([A[-1:], -A[-1:]]), b_eq=b[-1:], bounds=(0, None),
                  method="highs")
    if res.status != 0:
        raise RuntimeError(f"regressor LP failed: {res.message}")
    w = res.x[:k] - res.x[k:]
    nz = np.abs(w) > 1e-9
    w = w[nz] / w[nz].sum()
    return cand[nz], w


def best_convex_error(basis: np.ndarray, target: np.ndarray, cand: np.ndarray) -> float:
    """Diagnostic: largest residual (m) over the configuration rows of the best convex
    (w >= 0, sum 1) combination of the candidates (non-negative least squares)."""
    A, b = _system(basis, target, cand)
    A[-1] *= 1e3
    b[-1] *= 1e3
    w, _ = nnls(A, b, maxiter=20 * len(cand))
    return float(np.abs((A @ w - b)[:-1]).reshape(-1, 3).max())


def pca_shapes(X: np.ndarray, num: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean (V, 3), directions (V, 3, num) scaled to unit-variance coefficients, var ratios."""
    S = X.shape[0]
    mean = X.mean(axis=0, dtype=np.float64)
    Xc = (X.reshape(S, -1) - mean.reshape(1, -1)).astype(np.float64)
    gram = Xc @ Xc.T
    evals, evecs = np.linalg.eigh(gram)
    order = np.argsort(evals)[::-1]
    evals, evecs = evals[order], evecs[:, order]
    s = np.sqrt(np.maximum(evals[:num], 0.0))
    U = (Xc.T @ evecs[:, :num]) / s  # (3V, num) orthonormal
    sigma = s / np.sqrt(S - 1)
    dirs = (U * sigma).reshape(mean.shape[0], 3, num)
    ratio = evals[:num] / evals.sum()
    return mean, dirs, ratio


def fix_signs(mean: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Deterministic PCA signs: +beta_0 makes the body taller (top vertex up relative to the
    bottom one); every other direction has its largest-magnitude entry positive."""
    dirs = dirs.copy()
    top, bottom = np.argmax(mean[:, 1]), np.argmin(mean[:, 1])
    for k in range(dirs.shape[-1]):
        if k == 0:
            flip = dirs[top, 1, 0] - dirs[bottom, 1, 0] < 0
        else:
            d = dirs[..., k].reshape(-1)
            flip = d[np.argmax(np.abs(d))] < 0
        if flip:
            dirs[..., k] *= -1
    return dirs


def _body_faces(faces_all: np.ndarray, keep: np.ndarray, num_vertices: int) -> np.ndarray:
    remap = -np.ones(num_vertices, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    faces = remap[faces_all]
    return faces[(faces >= 0).all(axis=1)]


def largest_component(faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """Vertex indices of the largest edge-connected component."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(num_vertices,) * 2)
    _, lab = connected_components(g, directed=False)
    big = np.argmax(np.bincount(lab))
    return np.flatnonzero(lab == big)


# --- main -------------------------------------------------------------------------------


def build(num_samples: int, seed: int, batch: int, out: pathlib.Path,
          tol_m: float = 1e-4) -> pathlib.Path:
    smpl24, coco17 = _load_skeleton()
    model, coco = load_anny()
    labels, parents = list(model.bone_labels), list(model.bone_parents)
    assert all(p < i for i, p in enumerate(parents)), "Anny bones are not parent-first"
    faces_all = model.faces.numpy().astype(np.int64)
    W_anny = anny_dense_weights(model)
    V_all = W_anny.shape[0]
    keep = largest_component(faces_all, V_all)
    logger.info("Anny: %d vertices, %d faces, %d bones; body component %d vertices",
                V_all, len(faces_all), len(labels), len(keep))

    pheno = sample_phenotypes(model, num_samples, seed)
    X = np.empty((num_samples, len(keep), 3), dtype=np.float32)
    heads_t = np.empty((num_samples, len(labels), 3))
    coco_full = np.empty((num_samples, 17, 3))
    Wc = coco.regression_weights.numpy()[:17]
    max_check = None
    for s0 in range(0, num_samples, batch):
        sl = slice(s0, min(s0 + batch, num_samples))
        pb = {k: v[sl] for k, v in pheno.items()}
        verts, heads = anny_rest(model, pb)
        G = tpose_transforms(heads, parents, labels)
        posed = skin(verts, W_anny, G)
        if max_check is None:
            max_check = check_against_anny(model, pb, G, posed)
            logger.info("own LBS vs Anny skinning: max diff %.2e m", max_check)
            if max_check > 1e-6:
                raise RuntimeError("T-pose LBS disagrees with Anny's skinning")
        ph = posed_heads(heads, G, parents)
        X[sl] = (posed[:, keep] @ A_SMPL_FROM_ANNY.T).astype(np.float32)
        heads_t[sl] = ph @ A_SMPL_FROM_ANNY.T
        coco_full[sl] = np.einsum("kv,bvi->bki", Wc, posed) @ A_SMPL_FROM_ANNY.T
        logger.info("shapes %d/%d", sl.stop, num_samples)

    # joints
    head_sets = joint_head_sets(labels, smpl24.joint_names)
    J = np.stack([heads_t[:, h].mean(axis=1) for h in head_sets], axis=1)  # (S, 24, 3)

    # PCA
    X = X.astype(np.float64)
    v_template, shapedirs, ratio = pca_shapes(X, NUM_BETAS)
    shapedirs = fix_signs(v_template, shapedirs)
    height = X[..., 1].max(axis=1) - X[..., 1].min(axis=1)
    logger.info("sample statures %.2f-%.2f m (mean %.2f)", height.min(), height.max(),
                height.mean())
    logger.info("PCA explained variance ratio: %s (sum %.4f)", np.round(ratio, 4), ratio.sum())

    # Shape coefficients of every sample, and the joints as a linear function of them.
    beta = np.einsum("svi,vik->sk", X - v_template, shapedirs) / np.einsum(
        "vik,vik->k", shapedirs, shapedirs)
    X_model = v_template + np.einsum("vik,sk->svi", shapedirs, beta)  # projected samples
    design = np.hstack([np.ones((num_samples, 1)), beta])

    def linear_in_beta(P: np.ndarray) -> np.ndarray:
        """(S, n, 3) sample points -> (1 + NUM_BETAS, n, 3): value at beta=0, then per beta."""
        coef = np.linalg.lstsq(design, P.reshape(num_samples, -1), rcond=None)[0]
        return coef.reshape(1 + NUM_BETAS, -1, 3)

    basis = np.concatenate([v_template[None], shapedirs.transpose(2, 0, 1)])
    faces = _body_faces(faces_all, keep, V_all)
    J_lin = linear_in_beta(J)
    J_regressor = np.zeros((24, len(keep)))
    for j, name in enumerate(smpl24.joint_names):
        cand = dilate(shell_vertices(v_template, faces, J_lin[0, j]), faces, len(keep), 2)
        idx, w = fit_regressor(basis, J_lin[:, j], cand, tol_m)
        J_regressor[j, idx] = w
        logger.info("joint %-15s %4d candidates -> %3d weights, negative mass %.2f "
                    "(best convex fit: %.1f mm off)", name, len(cand), len(idx),
                    -w[w < 0].sum(), 1e3 * best_convex_error(basis, J_lin[:, j], cand))
    J_model = np.einsum("jv,svi->sji", J_regressor, X_model)
    J_model_lin = np.einsum("sk,kji->sji", design, J_lin)
    err_model = np.linalg.norm(J_model - J_model_lin, axis=-1)
    err_anny = np.linalg.norm(J_model - J, axis=-1)
    err_full = np.linalg.norm(np.einsum("jv,svi->sji", J_regressor, X) - J, axis=-1)
    logger.info("J_regressor on model shapes vs the model's linear joints: mean %.3f mm, "
                "max %.3f mm", 1e3 * err_model.mean(), 1e3 * err_model.max())
    logger.info("model joints vs Anny's joints (10-beta truncation): mean %.2f mm, max %.2f mm",
                1e3 * err_anny.mean(), 1e3 * err_anny.max())
    logger.info("J_regressor on Anny's full meshes vs Anny's joints: mean %.2f mm, max %.2f mm",
                1e3 * err_full.mean(), 1e3 * err_full.max())

    # COCO-17: Anny's regressor, refitted where it uses removed (eyeball) vertices
    Wc_body = Wc[:, keep]
    coco_regressor = np.zeros((17, len(keep)))
    refit = []
    for k in range(17):
        if 1.0 - Wc_body[k].sum() < 1e-6:
            coco_regressor[k] = Wc_body[k]
            continue
        c_lin = linear_in_beta(coco_full[:, k:k + 1])[:, 0]
        near = np.flatnonzero(np.linalg.norm(v_template - c_lin[0], axis=1) < 0.04)
        idx, w = fit_regressor(basis, c_lin, near, tol_m)
        coco_regressor[k, idx] = w
        refit.append(coco17.joint_names[k])
    c_err = np.linalg.norm(np.einsum("kv,svi->ski", coco_regressor, X_model) - coco_full, axis=-1)
    logger.info("COCO-17: refitted %s (eyeballs removed); model vs Anny keypoints: mean %.2f mm,"
                " max %.2f mm", refit, 1e3 * c_err.mean(), 1e3 * c_err.max())

    # skinning weights
    b2j = bone_to_joint_map(labels, smpl24.joint_names)
    weights = np.zeros((V_all, 24))
    for b in range(len(labels)):
        weights[:, b2j[b]] += W_anny[:, b]
    weights = weights[keep]
    weights /= weights.sum(axis=1, keepdims=True)

    kintree = np.stack([np.array(smpl24.parents, dtype=np.int64), np.arange(24)])
    kintree[0, 0] = 4294967295  # as in the official SMPL files (uint32 -1)
    meta = {
        "model_name": "anny24",
        "joint_convention": "smpl24",
        "axes": "y-up, facing +z, left +x, metres (SMPL canonical); (x,y,z)=(x,z,-y) of Anny",
        "rest_pose": "T-pose (arms along +-x); legs ~5 deg apart as in Anny's rest pose",
        "posedirs_note": "all zeros: Anny has no pose-corrective blend shapes (plain LBS)",
        "license": LICENSE_NOTE,
        "source": f"anny {_anny_version()} default MakeHuman topology and 'anny' rig; "
                  f"{num_samples} adult shapes (seed {seed}); scripts/build_anny24.py",
    }
    arrays = dict(
        v_template=v_template.astype(np.float32),
        f=faces.astype(np.int32),
        shapedirs=shapedirs.astype(np.float32),
        posedirs=np.zeros((len(keep), 3, 207), dtype=np.float32),
        J_regressor=J_regressor.astype(np.float32),
        weights=weights.astype(np.float32),
        kintree_table=kintree,
        coco17_regressor=coco_regressor.astype(np.float32),
        joint_error_vs_anny_mm=np.float32(1e3 * err_anny.max()),
        shape_explained_variance=ratio.astype(np.float32),
        **{k: np.array(v) for k, v in meta.items()},
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **arrays)
    logger.info("wrote %s (%.2f MB)", out, out.stat().st_size / 1e6)
    return out


def _anny_version() -> str:
    import anny
    return anny.__version__


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=pathlib.Path, default=DEFAULT_OUT)
    ap.add_argument("--num-samples", type=int, default=1500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=50)
    ap.add_argument("--tol-mm", type=float, default=0.1,
                    help="regressor tolerance per coordinate and shape direction")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    build(args.num_samples, args.seed, args.batch, args.out, 1e-3 * args.tol_mm)


if __name__ == "__main__":
    main()
