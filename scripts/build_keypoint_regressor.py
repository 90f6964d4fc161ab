"""Build ``freecap_graph/body/assets/coco17_from_smpl24_<model>.npz``: each COCO-17 keypoint
as an affine combination of at most two SMPL-24 joints, fitted on posed bodies of the model.

Detector keypoints are surface landmarks, SMPL joints are rotation centres; the graph
models each observed keypoint as ``c_k = sum_i w_ki J_i`` (weights sum to 1, so the
relation is equivariant to rigid motion) with a residual sigma ``sigma_m[k]``. Usage:

    python scripts/build_keypoint_regressor.py [--model anny24|PATH] [--samples 4000]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from freecap_graph.body.model import load_body_model
from freecap_graph.body.procedural import PROCEDURAL_KINDS, procedural_motion
from freecap_graph.core.skeleton import COCO17, SMPL24

# For each COCO keypoint: the SMPL joints its combination may use (at most two are chosen).
SUPPORT = {
    "nose": ("head", "neck", "spine3"),
    "left_eye": ("head", "neck", "spine3"), "right_eye": ("head", "neck", "spine3"),
    "left_ear": ("head", "neck", "spine3"), "right_ear": ("head", "neck", "spine3"),
    "left_shoulder": ("left_shoulder", "left_collar", "neck", "left_elbow"),
    "right_shoulder": ("right_shoulder", "right_collar", "neck", "right_elbow"),
    "left_elbow": ("left_elbow", "left_shoulder", "left_wrist"),
    "right_elbow": ("right_elbow", "right_shoulder", "right_wrist"),
    "left_wrist": ("left_wrist", "left_elbow", "left_hand"),
    "right_wrist": ("right_wrist", "right_elbow", "right_hand"),
    "left_hip": ("left_hip", "pelvis", "left_knee", "spine1"),
    "right_hip": ("right_hip", "pelvis", "right_knee", "spine1"),
    "left_knee": ("left_knee", "left_hip", "left_ankle"),
    "right_knee": ("right_knee", "right_hip", "right_ankle"),
    "left_ankle": ("left_ankle", "left_knee", "left_foot"),
    "right_ankle": ("right_ankle", "right_knee", "right_foot"),
}


def fit(model, samples: int, seed: int):
    rng = np.random.default_rng(seed)
    J_all, C_all = [], []
    per_kind = max(1, samples // (len(PROCEDURAL_KINDS) * 4))
    for kind in PROCEDURAL_KINDS:
        for s in range(4):
            beta = rng.normal(size=10)
            m = procedural_motion(kind, per_kind / 30.0 + 0.1, fps=30.0, seed=1000 + s, model=model)
            out = model.forward(m.theta[:per_kind], beta, m.trans[:per_kind], return_vertices=True)
            J_all.append(out.joints)
            C_all.append(model.coco17(out.vertices))
    J = np.concatenate(J_all)
    C = np.concatenate(C_all)
    W = np.zeros((17, 24))
    sigma = np.zeros(17)
    import itertools
    for k, name in enumerate(COCO17.joint_names):
        support = [SMPL24.index(n) for n in SUPPORT[name]]
        # At most two joints: the graph's linear factor (landmark, J_a, J_b) is a 3-key
        # JacobianFactor. Pick the pair (or single joint) with the smallest residual.
        best = None
        for idx in [[i] for i in support] + [list(pr) for pr in itertools.permutations(support, 2)]:
            if len(idx) == 1:
                w_row = np.zeros(24)
                w_row[idx[0]] = 1.0
            else:
                base = J[:, idx[0]]
                A = (J[:, idx[1]] - base).reshape(-1, 1)
                b = (C[:, k] - base).reshape(-1)
                w, *_ = np.linalg.lstsq(A, b, rcond=None)
                w_row = np.zeros(24)
                w_row[idx[0]] = 1.0 - w[0]
                w_row[idx[1]] = w[0]
            res = C[:, k] - np.einsum("j,njd->nd", w_row, J)
            sig = float(np.sqrt(np.mean(np.sum(res ** 2, -1)) / 3))
            if best is None or sig < best[0] - 1e-6:
                best = (sig, w_row)
        sigma[k], W[k] = best
    raw = np.sqrt(np.mean(np.sum((C - J[:, [SMPL24.index(SUPPORT[n][0]) for n in COCO17.joint_names]]) ** 2, -1), 0))
    return W, sigma, raw, len(J)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="anny24")
    ap.add_argument("--samples", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    model = load_body_model(a.model)
    W, sigma, raw, n = fit(model, a.samples, a.seed)
    out = Path(a.out) if a.out else Path(__file__).resolve().parent.parent / \
        f"freecap_graph/body/assets/coco17_from_smpl24_{model.name}.npz"
    np.savez_compressed(out, weights=W.astype(np.float64), sigma_m=sigma, model_name=np.array(model.name),
                        num_samples=np.int64(n), nearest_joint_rms_m=raw)
    for k, name in enumerate(COCO17.joint_names):
        print(f"{name:15s} nearest-joint offset {raw[k] * 1000:6.1f} mm -> residual sigma {sigma[k] * 1000:5.1f} mm")
    print(f"wrote {out} ({n} posed bodies)")


if __name__ == "__main__":
    main()
