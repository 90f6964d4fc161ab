"""Body-pose metrics of FreeCap / LiveHPS (numpy and scipy only).

Units: inputs are metres (positions), radians (axis-angle) and seconds; every function
name ends in its output unit (``_m``, ``_deg``, ``_m_s2``). Multiply ``_m`` values by 1000
to compare with the papers' tables, which are in millimetres.

Missing data (NaN-aware): an entry (frame, joint or vertex) whose *ground truth* has a NaN
is excluded from the mean. A NaN in the *prediction* where the ground truth is valid is
not forgiven: it makes the result NaN, so that a missing prediction shows up.

Shapes: positions are ``(..., P, 3)`` with P joints or vertices, leading axes free (frames,
people); a "frame" below is one index of the leading axes.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from freecap_graph.evaluation.trajectory import rotation_angle_deg, umeyama_batch


def _pair(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim < 2 or pred.shape[-1] != 3:
        raise ValueError(f"pred/gt: expected matching (..., P, 3) arrays, got {pred.shape}, "
                         f"{gt.shape}")
    return pred, gt


def _masked_mean(err: np.ndarray, gt_valid: np.ndarray) -> float:
    """Mean of ``err`` over ``gt_valid`` entries; NaN if none or if a used entry is NaN."""
    used = err[gt_valid]
    return float(np.mean(used)) if used.size else float("nan")


def point_errors_m(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per-point Euclidean distance, (..., P), metres; NaN where gt or pred is missing."""
    pred, gt = _pair(pred, gt)
    return np.linalg.norm(pred - gt, axis=-1)


def mpjpe_m(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean per-point position error in the frame the inputs are given in, metres.

    Args:
        pred: (..., P, 3) predicted joints (or vertices).
        gt: (..., P, 3) ground truth, NaN for missing entries.
    """
    pred, gt = _pair(pred, gt)
    return _masked_mean(point_errors_m(pred, gt), np.all(np.isfinite(gt), axis=-1))


def root_centred_error_m(pred: np.ndarray, gt: np.ndarray, pred_root: np.ndarray,
                         gt_root: np.ndarray) -> float:
    """Mean per-point error after subtracting each side's own root position, metres.

    Args:
        pred, gt: (..., P, 3) points (joints or mesh vertices).
        pred_root, gt_root: (..., 3) root (pelvis) positions of each frame. A frame whose
            gt root is missing is excluded.
    """
    pred, gt = _pair(pred, gt)
    pred_root = np.asarray(pred_root, dtype=np.float64)
    gt_root = np.asarray(gt_root, dtype=np.float64)
    if pred_root.shape != pred.shape[:-2] + (3,) or gt_root.shape != pred_root.shape:
        raise ValueError(f"pred_root/gt_root: expected shape {pred.shape[:-2] + (3,)}, got "
                         f"{pred_root.shape}, {gt_root.shape}")
    return mpjpe_m(pred - pred_root[..., None, :], gt - gt_root[..., None, :])


def j_err_ps_m(pred_joints: np.ndarray, gt_joints: np.ndarray, root: int = 0) -> float:
    """J Err (PS): joint error with both skeletons root-centred (translation excluded).

    Args:
        pred_joints, gt_joints: (..., J, 3) joints, metres.
        root: index of the root joint (SMPL pelvis = 0).
    """
    pred, gt = _pair(pred_joints, gt_joints)
    return root_centred_error_m(pred, gt, pred[..., root, :], gt[..., root, :])


def v_err_ps_m(pred_vertices: np.ndarray, gt_vertices: np.ndarray, pred_root: np.ndarray,
               gt_root: np.ndarray) -> float:
    """V Err (PS): vertex error with both meshes centred on their own root *joint*.

    Args:
        pred_vertices, gt_vertices: (..., V, 3) mesh vertices, metres.
        pred_root, gt_root: (..., 3) root joint (pelvis) of each mesh.
    """
    return root_centred_error_m(pred_vertices, gt_vertices, pred_root, gt_root)


def j_err_pst_m(pred_joints: np.ndarray, gt_joints: np.ndarray) -> float:
    """J Err (PST): joint error in the world frame (pose, shape and translation), metres."""
    return mpjpe_m(pred_joints, gt_joints)


def v_err_pst_m(pred_vertices: np.ndarray, gt_vertices: np.ndarray) -> float:
    """V Err (PST): vertex error in the world frame, metres."""
    return mpjpe_m(pred_vertices, gt_vertices)


def _procrustes(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame similarity alignment; returns aligned (B, P, 3) and ok (B,) flattened."""
    P = pred.shape[-2]
    x = pred.reshape(-1, P, 3)
    y = gt.reshape(-1, P, 3)
    w = (np.all(np.isfinite(x), axis=-1) & np.all(np.isfinite(y), axis=-1)).astype(float)
    R, t, s, ok = umeyama_batch(np.where(w[..., None] > 0, x, 0.0),
                                 np.where(w[..., None] > 0, y, 0.0), w, with_scale=True)
    out = s[:, None, None] * np.einsum("bij,bpj->bpi", R, x) + t[:, None, :]
    out[~ok] = np.nan
    return out, ok


def procrustes_align(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Align each frame of ``pred`` to ``gt`` with a similarity transform (scale, R, t).

    The transform of a frame is fitted on the points where both are finite. Frames with
    fewer than 3 such points, or collinear ones, come back all NaN.

    Args:
        pred, gt: (..., P, 3).

    Returns:
        (..., P, 3) aligned prediction.
    """
    pred, gt = _pair(pred, gt)
    return _procrustes(pred, gt)[0].reshape(pred.shape)


def pa_mpjpe_m(pred: np.ndarray, gt: np.ndarray) -> float:
    """PA-MPJPE: mean per-point error after per-frame Procrustes alignment with scale.

    Args:
        pred, gt: (..., P, 3), metres. A frame whose valid gt points cannot fix a
            similarity (fewer than 3, or collinear) is excluded; a NaN prediction at a
            valid gt point makes the result NaN.
    """
    pred, gt = _pair(pred, gt)
    P = pred.shape[-2]
    aligned, ok = _procrustes(pred, gt)
    g = gt.reshape(-1, P, 3)
    gt_valid = np.all(np.isfinite(g), axis=-1)
    pred_valid = np.all(np.isfinite(pred.reshape(-1, P, 3)), axis=-1)
    pred_missing = np.any(gt_valid & ~pred_valid, axis=-1)
    err = np.linalg.norm(aligned - g, axis=-1)
    err[pred_missing] = np.nan
    return _masked_mean(err, gt_valid & (ok | pred_missing)[:, None])


# --- rotations --------------------------------------------------------------------------

def _hat(v: np.ndarray) -> np.ndarray:
    """(..., 3) vectors -> (..., 3, 3) skew-symmetric cross-product matrices."""
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -v[..., 2], v[..., 1]
    K[..., 1, 0], K[..., 1, 2] = v[..., 2], -v[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -v[..., 1], v[..., 0]
    return K


def axis_angle_to_matrix(theta: np.ndarray) -> np.ndarray:
    """Rodrigues: (..., 3) axis-angle (radians) -> (..., 3, 3) rotation matrices."""
    theta = np.asarray(theta, dtype=np.float64)
    angle = np.linalg.norm(theta, axis=-1)
    small = angle < 1e-8
    K = _hat(theta / np.where(small, 1.0, angle)[..., None])
    R = (np.eye(3) + np.sin(angle)[..., None, None] * K
         + (1.0 - np.cos(angle))[..., None, None] * (K @ K))
    # Below 1e-8 rad the first-order form I + [theta]x is exact to double precision.
    return np.where(small[..., None, None], np.eye(3) + _hat(theta), R)


def global_rotations(theta: np.ndarray, parents: Sequence[int]) -> np.ndarray:
    """Compose local joint rotations along the kinematic tree.

    Args:
        theta: (..., J, 3) local axis-angle per joint (root: global orientation), radians.
        parents: (J,) parent index, -1 for the root; parents must precede children.

    Returns:
        (..., J, 3, 3) ``G_j = G_parent(j) @ R_j``.
    """
    theta = np.asarray(theta, dtype=np.float64)
    parents = np.asarray(parents)
    J = theta.shape[-2]
    if theta.shape[-1] != 3 or parents.shape != (J,):
        raise ValueError(f"theta/parents: expected (..., {parents.size}, 3), got {theta.shape}")
    R = axis_angle_to_matrix(theta)
    G = np.empty_like(R)
    for j in range(J):
        p = parents[j]
        if p >= j:
            raise ValueError(f"parents[{j}] = {p}: a parent must precede its child")
        G[..., j, :, :] = R[..., j, :, :] if p < 0 else G[..., p, :, :] @ R[..., j, :, :]
    return G


def ang_err_deg(pred_theta: np.ndarray, gt_theta: np.ndarray, parents: Sequence[int],
                joints: Iterable[int] | None = None) -> float:
    """Ang Err (FreeCap/LiveHPS): mean |angle(G_pred) - angle(G_gt)| over joints, degrees.

    Each joint's local rotations are composed from the root into a global rotation G; the
    metric compares only the *rotation angles* |log G| of prediction and truth, not the
    axes, so it is a lower bound of the geodesic error (``ang_geodesic_err_deg``).

    Args:
        pred_theta, gt_theta: (..., J, 3) local axis-angle (SMPL theta), radians.
        parents: (J,) kinematic tree (``SMPL24.parents``).
        joints: subset of joints to average over (default all J). LiveHPS's released
            evaluation averages over 19 SMPL joints (no feet, head, hands:
            0-9, 12-14, 16-21).

    A joint whose gt rotation (or an ancestor's) is NaN is excluded.
    """
    gp = global_rotations(pred_theta, parents)
    gg = global_rotations(gt_theta, parents)
    if gp.shape != gg.shape:
        raise ValueError(f"pred/gt theta: shapes differ, {gp.shape} vs {gg.shape}")
    err = np.abs(rotation_angle_deg(gp) - rotation_angle_deg(gg))
    valid = np.all(np.isfinite(gg), axis=(-2, -1))
    if joints is not None:
        idx = np.asarray(list(joints), dtype=np.int64)
        err, valid = err[..., idx], valid[..., idx]
    return _masked_mean(err, valid)


def ang_geodesic_err_deg(pred_theta: np.ndarray, gt_theta: np.ndarray,
                         parents: Sequence[int], joints: Iterable[int] | None = None
                         ) -> float:
    """Mean geodesic angle ``angle(G_gt^T G_pred)`` of global joint rotations, degrees.

    The stricter companion of ``ang_err_deg`` (it also sees a wrong rotation axis).
    Arguments as for ``ang_err_deg``.
    """
    gp = global_rotations(pred_theta, parents)
    gg = global_rotations(gt_theta, parents)
    if gp.shape != gg.shape:
        raise ValueError(f"pred/gt theta: shapes differ, {gp.shape} vs {gg.shape}")
    err = rotation_angle_deg(np.swapaxes(gg, -1, -2) @ gp)
    valid = np.all(np.isfinite(gg), axis=(-2, -1))
    if joints is not None:
        idx = np.asarray(list(joints), dtype=np.int64)
        err, valid = err[..., idx], valid[..., idx]
    return _masked_mean(err, valid)


# --- acceleration -----------------------------------------------------------------------

def _second_difference(x: np.ndarray) -> np.ndarray:
    return x[2:] - 2.0 * x[1:-1] + x[:-2]


def accel_err_m_s2(pred: np.ndarray, gt: np.ndarray, dt_s: float) -> float:
    """Accel Err: mean |a_pred - a_gt| with ``a = (x[t+1] - 2 x[t] + x[t-1]) / dt^2``, m/s^2.

    This *is* divided by dt^2, so it is a physical acceleration. The HMR/VIBE/WHAM
    convention (``accel_err_mm_per_frame2``) is not; the two relate by
    ``m/s^2 = mm/frame^2 * 1e-3 / dt_s^2`` (a factor 0.1 at 10 fps). Which one produced
    the FreeCap table (values ~5-12 at 10 fps, labelled m/s^2) is not stated there.

    Args:
        pred, gt: (F, P, 3) positions over F >= 3 consecutive frames, metres.
        dt_s: frame period in seconds.

    A second difference touching a missing gt frame is excluded.
    """
    if not dt_s > 0:
        raise ValueError(f"dt_s: must be positive, got {dt_s}")
    pred, gt = _pair(pred, gt)
    if pred.ndim != 3 or pred.shape[0] < 3:
        raise ValueError(f"pred/gt: expected (F>=3, P, 3), got {pred.shape}")
    a_pred = _second_difference(pred) / dt_s**2
    a_gt = _second_difference(gt) / dt_s**2
    return _masked_mean(np.linalg.norm(a_pred - a_gt, axis=-1),
                        np.all(np.isfinite(a_gt), axis=-1))


def accel_err_mm_per_frame2(pred: np.ndarray, gt: np.ndarray) -> float:
    """Accel error in the HMR/VIBE/WHAM convention: second differences, not divided by dt^2.

    Args:
        pred, gt: (F, P, 3) positions, metres (the result is converted to mm/frame^2).
    """
    pred, gt = _pair(pred, gt)
    if pred.ndim != 3 or pred.shape[0] < 3:
        raise ValueError(f"pred/gt: expected (F>=3, P, 3), got {pred.shape}")
    d = _second_difference(pred) - _second_difference(gt)
    return 1000.0 * _masked_mean(np.linalg.norm(d, axis=-1),
                                 np.all(np.isfinite(_second_difference(gt)), axis=-1))


# --- SUCD: point cloud to mesh ----------------------------------------------------------

def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
                          ) -> np.ndarray:
    """Closest points on triangles (a, b, c) to points p; all (N, 3). Ericson, RTCD 5.1.5."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    out = np.empty_like(p)
    done = np.zeros(p.shape[0], dtype=bool)

    def put(mask: np.ndarray, value: np.ndarray) -> None:
        m = mask & ~done
        out[m] = value[m]
        done[m] = True

    with np.errstate(divide="ignore", invalid="ignore"):
        put((d1 <= 0) & (d2 <= 0), a)                                  # vertex a
        put((d3 >= 0) & (d4 <= d3), b)                                 # vertex b
        put((d6 >= 0) & (d5 <= d6), c)                                 # vertex c
        v = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + v[:, None] * ab)    # edge ab
        w = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + w[:, None] * ac)    # edge ac
        u = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),
            b + u[:, None] * (c - b))                                  # edge bc
        denom = va + vb + vc
        vv = vb / denom
        ww = vc / denom
        put(np.ones_like(done), a + vv[:, None] * ab + ww[:, None] * ac)  # face interior
    return out


def point_to_mesh_distances_m(points: np.ndarray, vertices: np.ndarray,
                              faces: np.ndarray | None = None) -> np.ndarray:
    """Distance from each point to a triangle mesh (exact) or to its nearest vertex.

    Args:
        points: (N, 3) query points, metres.
        vertices: (V, 3) mesh vertices.
        faces: (T, 3) int vertex indices; None measures to the nearest vertex.

    Returns:
        (N,) distances, metres.
    """
    pts = np.asarray(points, dtype=np.float64)
    verts = np.asarray(vertices, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"points/vertices: expected (N, 3) and (V, 3), got {pts.shape}, "
                         f"{verts.shape}")
    if verts.shape[0] == 0:
        raise ValueError("vertices: empty mesh")
    d_vertex, _ = cKDTree(verts).query(pts)
    if faces is None or pts.shape[0] == 0:
        return d_vertex
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.size == 0:
        raise ValueError(f"faces: expected (T, 3), got {faces.shape}")
    if faces.min() < 0 or faces.max() >= verts.shape[0]:
        raise ValueError("faces: vertex index out of range")
    tri = verts[faces]                                  # (T, 3, 3)
    centroid = tri.mean(axis=1)
    radius = np.linalg.norm(tri - centroid[:, None], axis=-1).max(axis=1)
    # A triangle is at least |p - centroid| - radius away; only those that can beat the
    # nearest vertex (an upper bound) are candidates.
    cands = cKDTree(centroid).query_ball_point(pts, d_vertex + radius.max() + 1e-12)
    counts = np.fromiter((len(c) for c in cands), dtype=np.int64, count=len(cands))
    point_idx = np.repeat(np.arange(pts.shape[0]), counts)
    tri_idx = np.fromiter((t for c in cands for t in c), dtype=np.int64, count=counts.sum())
    best = d_vertex.copy()
    chunk = 1 << 20
    for s in range(0, point_idx.size, chunk):
        pi, ti = point_idx[s:s + chunk], tri_idx[s:s + chunk]
        q = _closest_on_triangles(pts[pi], tri[ti, 0], tri[ti, 1], tri[ti, 2])
        d = np.linalg.norm(pts[pi] - q, axis=-1)
        np.fmin.at(best, pi, d)  # fmin: a degenerate triangle's NaN loses
    return best


def sucd_m(points: np.ndarray, pred_vertices: np.ndarray,
           pred_faces: np.ndarray | None = None) -> float:
    """SUCD: mean one-directional distance from the LiDAR points to the predicted mesh.

    Points and mesh must be in the same frame (FreeCap subtracts the predicted translation
    from the points, i.e. compares in the body frame; passing both in world coordinates
    gives the same number). Non-finite points are ignored.

    Note: LiveHPS's released code reports pytorch3d ``chamfer_distance`` to the mesh
    *vertices* (squared distances, both directions, x1000); this function is the plain
    mean distance in metres the FreeCap text describes, so values are not comparable.

    Args:
        points: (N, 3) the person's LiDAR points, metres.
        pred_vertices: (V, 3) predicted mesh vertices.
        pred_faces: (T, 3) faces for the exact point-to-triangle distance; None for the
            point-to-nearest-vertex distance (an upper bound of it).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points: expected (N, 3), got {pts.shape}")
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.shape[0] == 0:
        return float("nan")
    return float(np.mean(point_to_mesh_distances_m(pts, pred_vertices, pred_faces)))


# --- matching ---------------------------------------------------------------------------

@dataclass(frozen=True)
class MatchingAccuracy:
    """Cross-sensor matching accuracy for one camera (and one frame or sequence).

    Attributes:
        accuracy: num_correct / num_total, in [0, 1] (x100 for the papers' %); NaN when
            num_total is 0.
        num_correct: evaluation units judged correct.
        num_total: evaluation units = true pairs + LiDAR-only people + camera-only people.
        num_pairs_correct, num_pairs: the true pairs recovered exactly, and their number.

    Sum ``num_correct`` and ``num_total`` over frames or cameras for a pooled accuracy.
    """

    accuracy: float
    num_correct: int
    num_total: int
    num_pairs_correct: int
    num_pairs: int


def _pairs_dict(pairs, lidar_ids: set, camera_ids: set, name: str) -> dict:
    out: dict = {}
    seen_c: set = set()
    for pair in pairs:
        l, c = tuple(pair)
        if l not in lidar_ids or c not in camera_ids:
            raise ValueError(f"{name}: pair ({l}, {c}) names an id not in lidar_ids/camera_ids")
        if l in out or c in seen_c:
            raise ValueError(f"{name}: ids must be matched at most once, ({l}, {c}) repeats one")
        out[l] = c
        seen_c.add(c)
    return out


def matching_accuracy(pred_pairs: Iterable[tuple[int, int]], gt_pairs: Iterable[tuple[int, int]],
                      lidar_ids: Iterable[int], camera_ids: Iterable[int]) -> MatchingAccuracy:
    """Accuracy of LiDAR-camera person matching, counting "no match" where it is right.

    Every ground-truth person seen by at least one of the two sensors is one unit:
    - a person seen by both (a gt pair ``(l, c)``) is correct iff ``(l, c)`` is predicted;
    - a person seen only by the LiDAR (``l`` in no gt pair) is correct iff ``l`` is left
      unmatched in the prediction;
    - likewise a person seen only by the camera.
    accuracy = correct units / all units. A wrong pair can thus cost up to three units
    (its true pair(s) and a wrongly matched solo person). With no solo people this is
    the papers' "correct pairs over all pairs".

    Args:
        pred_pairs: predicted (lidar_id, camera_id) pairs, one-to-one.
        gt_pairs: true pairs, one-to-one.
        lidar_ids: ids of every person the LiDAR sees (tracks) in the evaluated window.
        camera_ids: ids of every person the camera sees.

    Raises:
        ValueError: a pair names an unknown id or reuses one.
    """
    L, C = set(lidar_ids), set(camera_ids)
    pred = _pairs_dict(pred_pairs, L, C, "pred_pairs")
    gt = _pairs_dict(gt_pairs, L, C, "gt_pairs")
    pred_c = set(pred.values())
    gt_c = set(gt.values())
    pairs_ok = sum(1 for l, c in gt.items() if pred.get(l) == c)
    lidar_solo = L - set(gt)
    camera_solo = C - gt_c
    solo_ok = sum(1 for l in lidar_solo if l not in pred) + \
        sum(1 for c in camera_solo if c not in pred_c)
    total = len(gt) + len(lidar_solo) + len(camera_solo)
    correct = pairs_ok + solo_ok
    return MatchingAccuracy(correct / total if total else float("nan"), correct, total,
                            pairs_ok, len(gt))
