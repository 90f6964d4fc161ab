"""SMPL-format body model: numpy linear blend skinning and its file loaders.

One code path serves the shipped open ``anny24`` asset (``assets/anny24.npz``, built from
Anny/MakeHuman by ``scripts/build_anny24.py``) and a user's own official SMPL file
(``SMPL_NEUTRAL.npz``; ``.pkl`` on explicit opt-in), because the asset uses SMPL's key
layout:

=================  ===========  ==========================================================
key                shape        meaning
=================  ===========  ==========================================================
``v_template``     (V, 3)       rest (T-pose) template, metres
``f``              (F, 3)       triangle vertex indices
``shapedirs``      (V, 3, B)    shape blend directions; the first ``num_betas`` are kept
``posedirs``       (V, 3, 207)  pose-corrective blend shapes (optional; all-zero = none)
``J_regressor``    (J, V)       joint regressor, dense or scipy.sparse
``weights``        (V, J)       skinning weights, rows sum to 1
``kintree_table``  (2, J)       row 0: parent of each joint (root: -1 or 2**32 - 1)
``coco17_regressor`` (17, V)    COCO-17 keypoint regressor (anny24 only; optional)
``model_name``     str          optional display name
=================  ===========  ==========================================================

Forward semantics are exactly SMPL's: shape blend, joints regressed from the shaped
template, pose blend (when ``posedirs``), Rodrigues, forward kinematics along the parents,
linear blend skinning, then the translation. Axes are those of the file; for SMPL and
anny24 the canonical body is y-up, facing +z, with its left on +x, and ``theta[:, 0]``
(the root rotation) maps it into the world frame.

anny24 has no pose-corrective blend shapes (Anny is plain LBS), so its ``posedirs`` are
stored as zeros for layout compatibility and loaded as ``None``.
"""

from __future__ import annotations

import functools
import logging
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse

from freecap_graph.core.rotations import axis_angle_to_matrix

logger = logging.getLogger(__name__)

ASSET_DIR = Path(__file__).resolve().parent / "assets"
BUILTIN_MODELS: dict[str, Path] = {"anny24": ASSET_DIR / "anny24.npz"}
DEFAULT_NUM_BETAS = 10

# Frames are skinned in chunks of at most this many (vertex x 12) float64 entries (~16 MB).
_LBS_CHUNK_ENTRIES = 2_000_000
_REQUIRED_KEYS = ("v_template", "f", "shapedirs", "J_regressor", "weights", "kintree_table")
_OPTIONAL_KEYS = ("posedirs", "coco17_regressor", "model_name")


class BodyModelError(ValueError):
    """A body-model file or array is missing, unreadable or inconsistent."""


@dataclass(frozen=True, eq=False)
class BodyOutput:
    """Result of ``BodyModel.forward``.

    Attributes:
        joints: (T, J, 3) posed joint positions, metres, translation included.
        vertices: (T, V, 3) posed mesh vertices, metres; None when not requested.
        joint_transforms: (T, J, 4, 4) world pose of each joint frame: rotation = the
            joint's global rotation (product of local rotations from the root), translation =
            the posed joint position (equal to ``joints``). The LBS transform of joint j is
            ``joint_transforms[:, j] @ [[I, -J_rest_j], [0, 1]]``.
    """

    joints: np.ndarray
    vertices: np.ndarray | None
    joint_transforms: np.ndarray


@dataclass(frozen=True, eq=False)
class BodyModel:
    """An SMPL-format linear-blend-skinned body model (numpy, float64).

    Attributes:
        v_template: (V, 3) rest template, metres.
        shapedirs: (V, 3, B) shape directions (B = ``num_betas``).
        posedirs: (V, 3, 9 (J - 1)) pose-corrective directions, or None for plain LBS.
        J_regressor: (J, V) dense array or scipy.sparse matrix (stored as CSR).
        weights: (V, J) skinning weights.
        parents: (J,) parent joint index, -1 for the root; parents[j] < j.
        faces: (F, 3) int64 triangle indices.
        coco17_regressor: (17, V) COCO-17 keypoint regressor, or None.
        name: model id (``"anny24"``, ``"SMPL_NEUTRAL"``...).
    """

    v_template: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray | None
    J_regressor: np.ndarray | scipy.sparse.spmatrix
    weights: np.ndarray
    parents: np.ndarray
    faces: np.ndarray
    coco17_regressor: np.ndarray | None = None
    name: str = "body"

    def __post_init__(self) -> None:
        def put(field: str, value) -> None:
            object.__setattr__(self, field, value)

        v = _as_float("v_template", self.v_template, 2)
        if v.shape[1] != 3:
            raise BodyModelError(f"v_template must be (V, 3), got {v.shape}")
        V = v.shape[0]
        put("v_template", v)
        w = _as_float("weights", self.weights, 2)
        if w.shape[0] != V:
            raise BodyModelError(f"weights must be (V={V}, J), got {w.shape}")
        J = w.shape[1]
        sums = w.sum(axis=1)
        if np.abs(sums - 1.0).max() > 1e-3:
            raise BodyModelError(f"weights rows must sum to 1 (found sums in "
                                 f"[{sums.min():.4f}, {sums.max():.4f}])")
        put("weights", w)
        sd = _as_float("shapedirs", self.shapedirs, 3)
        if sd.shape[:2] != (V, 3):
            raise BodyModelError(f"shapedirs must be (V={V}, 3, B), got {sd.shape}")
        put("shapedirs", sd)
        if self.posedirs is not None:
            pd = _as_float("posedirs", self.posedirs, 3)
            if pd.shape != (V, 3, 9 * (J - 1)):
                raise BodyModelError(f"posedirs must be (V={V}, 3, {9 * (J - 1)}), "
                                     f"got {pd.shape}")
            put("posedirs", pd)
        if scipy.sparse.issparse(self.J_regressor):
            jr = scipy.sparse.csr_matrix(self.J_regressor, dtype=np.float64)
        else:
            jr = _as_float("J_regressor", self.J_regressor, 2)
        if jr.shape != (J, V):
            raise BodyModelError(f"J_regressor must be (J={J}, V={V}), got {jr.shape}")
        put("J_regressor", jr)
        par = np.asarray(self.parents).astype(np.int64).reshape(-1)
        if par.shape != (J,):
            raise BodyModelError(f"parents must be (J={J},), got {par.shape}")
        if par[0] != -1 or np.any(par[1:] < 0) or np.any(par[1:] >= np.arange(1, J)):
            raise BodyModelError("parents must list the root first (-1) and every parent "
                                 f"before its child, got {par.tolist()}")
        put("parents", par)
        f = np.asarray(self.faces)
        if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
            raise BodyModelError(f"faces must be integer (F, 3), got {f.dtype} {f.shape}")
        f = f.astype(np.int64)
        if f.size and (f.min() < 0 or f.max() >= V):
            raise BodyModelError(f"faces index vertices outside [0, {V})")
        put("faces", f)
        if self.coco17_regressor is not None:
            c = _as_float("coco17_regressor", self.coco17_regressor, 2)
            if c.shape != (17, V):
                raise BodyModelError(f"coco17_regressor must be (17, V={V}), got {c.shape}")
            put("coco17_regressor", c)

    # --- sizes --------------------------------------------------------------------------

    @property
    def num_vertices(self) -> int:
        return self.v_template.shape[0]

    @property
    def num_joints(self) -> int:
        return self.weights.shape[1]

    @property
    def num_betas(self) -> int:
        return self.shapedirs.shape[2]

    # --- shape --------------------------------------------------------------------------

    @functools.cached_property
    def joint_template(self) -> np.ndarray:
        """(J, 3) rest joints of the template, ``J_regressor @ v_template``."""
        return np.asarray(self.J_regressor @ self.v_template)

    @functools.cached_property
    def joint_shapedirs(self) -> np.ndarray:
        """(J, 3, B) joint displacement per shape coefficient, ``J_regressor @ shapedirs``."""
        V, _, B = self.shapedirs.shape
        return np.asarray(self.J_regressor @ self.shapedirs.reshape(V, 3 * B)).reshape(-1, 3, B)

    def rest_joints(self, beta: np.ndarray | None = None) -> np.ndarray:
        """Rest (unposed) joints of a shape.

        Args:
            beta: (n,) or (T, n) shape coefficients, n <= num_betas; None = template.
        Returns:
            (J, 3), or (T, J, 3) for a batch of shapes, metres.
        """
        if beta is None:
            return self.joint_template.copy()
        b = self._check_beta(beta)
        return self.joint_template + np.einsum("jck,...k->...jc",
                                               self.joint_shapedirs[..., :b.shape[-1]], b)

    def shaped_vertices(self, beta: np.ndarray | None = None) -> np.ndarray:
        """(V, 3) or (T, V, 3) rest mesh of a shape, ``v_template + shapedirs @ beta``."""
        if beta is None:
            return self.v_template.copy()
        b = self._check_beta(beta)
        return self.v_template + np.einsum("vck,...k->...vc",
                                           self.shapedirs[..., :b.shape[-1]], b)

    # --- pose ---------------------------------------------------------------------------

    def forward(self, theta: np.ndarray, beta: np.ndarray | None = None,
                trans: np.ndarray | None = None, *, return_vertices: bool = True) -> BodyOutput:
        """Pose the model (SMPL semantics), vectorised over frames.

        Args:
            theta: (T, J, 3) or (J, 3) local joint rotations, axis-angle, radians; joint 0
                is the root (global) orientation.
            beta: (n,) shape shared by all frames, or (T, n) per frame; n <= num_betas,
                missing coefficients are zero. None = template shape.
            trans: (T, 3) or (3,) translation added to every joint and vertex, metres.
                None = zero.
            return_vertices: False takes the fast path: joints and transforms only, no
                shape/pose blend and no skinning of the mesh.
        Returns:
            BodyOutput with T frames (T = 1 for an unbatched theta).
        """
        th = np.asarray(theta, dtype=np.float64)
        J = self.num_joints
        if th.shape == (J, 3):
            th = th[None]
        if th.ndim != 3 or th.shape[1:] != (J, 3):
            raise BodyModelError(f"theta must be (T, {J}, 3) or ({J}, 3), got {th.shape}")
        T = th.shape[0]
        b = None if beta is None else self._check_beta(beta, T)
        tr = np.zeros((T, 3)) if trans is None else np.asarray(trans, dtype=np.float64)
        if tr.shape == (3,):
            tr = np.broadcast_to(tr, (T, 3))
        if tr.shape != (T, 3):
            raise BodyModelError(f"trans must be ({T}, 3) or (3,), got {tr.shape}")

        R = axis_angle_to_matrix(th)  # (T, J, 3, 3)
        J_rest = np.broadcast_to(self.rest_joints(b), (T, J, 3))
        Rw, tw = self._forward_kinematics(R, J_rest)
        G = np.zeros((T, J, 4, 4))
        G[..., :3, :3] = Rw
        G[..., :3, 3] = tw + tr[:, None]
        G[..., 3, 3] = 1.0
        joints = G[..., :3, 3].copy()
        if not return_vertices:
            return BodyOutput(joints, None, G)

        v = np.broadcast_to(self.shaped_vertices(b), (T, self.num_vertices, 3))
        if self.posedirs is not None:
            feat = (R[:, 1:] - np.eye(3)).reshape(T, -1)
            v = v + np.einsum("vcp,tp->tvc", self.posedirs, feat)
        # LBS transform of joint j: [Rw_j | tw_j + trans - Rw_j J_rest_j]
        A = np.concatenate(
            [Rw, (G[..., :3, 3] - np.einsum("tjab,tjb->tja", Rw, J_rest))[..., None]], axis=-1)
        A = A.reshape(T, J, 12)
        verts = np.empty((T, self.num_vertices, 3))
        step = max(1, _LBS_CHUNK_ENTRIES // (12 * self.num_vertices))
        for t0 in range(0, T, step):
            sl = slice(t0, t0 + step)
            blend = np.matmul(self.weights, A[sl]).reshape(-1, self.num_vertices, 3, 4)
            verts[sl] = np.einsum("tvab,tvb->tva", blend[..., :3], v[sl]) + blend[..., 3]
        return BodyOutput(joints, verts, G)

    def _forward_kinematics(self, R: np.ndarray,
                            J_rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Global rotations (T, J, 3, 3) and positions (T, J, 3) of the joint frames."""
        Rw = np.empty_like(R)
        tw = np.empty(J_rest.shape)
        Rw[:, 0], tw[:, 0] = R[:, 0], J_rest[:, 0]
        for j in range(1, self.num_joints):
            p = self.parents[j]
            Rw[:, j] = Rw[:, p] @ R[:, j]
            tw[:, j] = tw[:, p] + np.einsum("tab,tb->ta", Rw[:, p], J_rest[:, j] - J_rest[:, p])
        return Rw, tw

    def coco17(self, vertices: np.ndarray) -> np.ndarray:
        """COCO-17 keypoints regressed from (T, V, 3) or (V, 3) vertices -> (T, 17, 3) / (17, 3)."""
        if self.coco17_regressor is None:
            raise BodyModelError(f"body model {self.name!r} has no coco17_regressor")
        v = np.asarray(vertices, dtype=np.float64)
        if v.shape[-2:] != (self.num_vertices, 3) or v.ndim not in (2, 3):
            raise BodyModelError(f"vertices must be (T, {self.num_vertices}, 3) or "
                                 f"({self.num_vertices}, 3), got {v.shape}")
        return np.einsum("kv,...vc->...kc", self.coco17_regressor, v)

    def _check_beta(self, beta: np.ndarray, T: int | None = None) -> np.ndarray:
        b = np.asarray(beta, dtype=np.float64)
        ok = b.ndim in (1, 2) and b.shape[-1] <= self.num_betas
        if b.ndim == 2 and T is not None:
            ok = ok and b.shape[0] == T
        if not ok:
            want = f"(n,) or ({T if T is not None else 'T'}, n) with n <= {self.num_betas}"
            raise BodyModelError(f"beta must be {want}, got {b.shape}")
        return b


def _as_float(name: str, value, ndim: int) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype == object or not np.issubdtype(a.dtype, np.number):
        raise BodyModelError(f"{name} must be a numeric array, got dtype {a.dtype}")
    if a.ndim != ndim:
        raise BodyModelError(f"{name} must have {ndim} dimensions, got shape {a.shape}")
    return np.ascontiguousarray(a, dtype=np.float64)


# --- loading ----------------------------------------------------------------------------


def load_body_model(name_or_path: str | Path = "anny24", *, allow_pickle: bool = False,
                    num_betas: int = DEFAULT_NUM_BETAS) -> BodyModel:
    """Load a built-in model by name (``"anny24"``) or an SMPL-format ``.npz``/``.pkl`` file.

    Args:
        name_or_path: a name in ``BUILTIN_MODELS`` or a file path.
        allow_pickle: needed for ``.pkl`` files and for ``.npz`` files holding object
            arrays (e.g. a scipy.sparse ``J_regressor``): unpickling can run arbitrary code,
            so only set it for files you trust.
        num_betas: how many shape directions to keep (files may hold more, e.g. 300).
    Raises:
        BodyModelError: unknown name, missing file, refused pickle, missing key or a key
            of the wrong shape (the message names the file and the key).
    """
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_MODELS:
        path = BUILTIN_MODELS[name_or_path]
        if not path.exists():
            raise BodyModelError(f"built-in body model {name_or_path!r} is missing its asset "
                                 f"{path}; regenerate it with scripts/build_anny24.py")
    else:
        path = Path(name_or_path)
        if not path.exists():
            raise BodyModelError(f"no body model file at {path} (built-in models: "
                                 f"{sorted(BUILTIN_MODELS)})")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        data = _read_npz(path, allow_pickle)
    elif suffix == ".pkl":
        if not allow_pickle:
            raise BodyModelError(
                f"{path}: refusing to read a pickle file; unpickling can execute arbitrary "
                "code. If you trust this file, pass allow_pickle=True (CLI: --allow-pickle), "
                "or convert it once to an .npz with plain arrays.")
        data = _read_pkl(path)
    else:
        raise BodyModelError(f"{path}: unsupported body model format {suffix!r} "
                             "(expected .npz, or .pkl with allow_pickle=True)")
    return _from_smpl_dict(data, path, num_betas)


def _read_npz(path: Path, allow_pickle: bool) -> dict:
    try:
        npz = np.load(path, allow_pickle=allow_pickle)
    except Exception as e:  # zip or format errors
        raise BodyModelError(f"{path}: not a readable .npz file ({e})") from e
    out = {}
    with npz:
        # Only the keys the model uses are read: an unused pickled key (SMPL's
        # J_regressor_prior, say) does not force allow_pickle.
        for key in [k for k in npz.files if k in _REQUIRED_KEYS + _OPTIONAL_KEYS]:
            try:
                out[key] = npz[key]
            except ValueError as e:
                if "allow_pickle" not in str(e):
                    raise BodyModelError(f"{path}: key {key!r} is unreadable ({e})") from e
                raise BodyModelError(
                    f"{path}: key {key!r} is stored as a pickled object (e.g. a scipy.sparse "
                    "matrix); unpickling can execute arbitrary code. If you trust this file, "
                    "pass allow_pickle=True.") from None
    return out


def _read_pkl(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            data = pickle.load(fh, encoding="latin1")
    except ModuleNotFoundError as e:
        raise BodyModelError(
            f"{path}: the pickle needs module {e.name!r} (official SMPL .pkl files store "
            "chumpy arrays): install it, or convert the file to an .npz of plain arrays"
        ) from e
    except Exception as e:
        raise BodyModelError(f"{path}: not a readable pickle ({e})") from e
    if not isinstance(data, dict):
        raise BodyModelError(f"{path}: expected a dict of arrays, got {type(data).__name__}")
    return data


def _plain(value):
    """A file value as a numpy array or scipy.sparse matrix (chumpy ``.r``, 0-d object)."""
    if scipy.sparse.issparse(value):
        return value
    if isinstance(value, np.ndarray) and value.dtype == object and value.ndim == 0:
        return _plain(value.item())
    if not isinstance(value, np.ndarray) and hasattr(value, "r"):  # chumpy
        return np.asarray(value.r)
    return np.asarray(value)


def _from_smpl_dict(data: dict, path: Path, num_betas: int) -> BodyModel:
    missing = [k for k in _REQUIRED_KEYS if k not in data]
    if missing:
        raise BodyModelError(f"{path}: missing key(s) {missing}; an SMPL-format body model "
                             f"needs {list(_REQUIRED_KEYS)}")
    arr = {k: _plain(v) for k, v in data.items()}

    def expect(key: str, ndim: int, shape: tuple) -> None:
        a = arr[key]
        ok = a.ndim == ndim and all(s is None or s == d for s, d in zip(shape, a.shape))
        if not ok:
            want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
            raise BodyModelError(f"{path}: key {key!r} has shape {a.shape}, expected {want}")

    expect("v_template", 2, (None, 3))
    V = arr["v_template"].shape[0]
    expect("weights", 2, (V, None))
    J = arr["weights"].shape[1]
    expect("f", 2, (None, 3))
    expect("shapedirs", 3, (V, 3, None))
    expect("J_regressor", 2, (J, V))
    expect("kintree_table", 2, (2, J))
    if arr["shapedirs"].shape[2] < num_betas:
        raise BodyModelError(f"{path}: key 'shapedirs' has {arr['shapedirs'].shape[2]} shape "
                             f"directions, fewer than num_betas={num_betas}")
    posedirs = arr.get("posedirs")
    if posedirs is not None:
        expect("posedirs", 3, (V, 3, 9 * (J - 1)))
        if not np.any(posedirs):
            posedirs = None  # stored zeros (anny24): plain LBS
    coco = arr.get("coco17_regressor")
    if coco is not None:
        expect("coco17_regressor", 2, (17, V))
    parents = arr["kintree_table"][0].astype(np.int64)
    parents[(parents < 0) | (parents >= J)] = -1  # SMPL stores the root's parent as 2**32 - 1
    name = str(arr["model_name"]) if "model_name" in arr else path.stem
    try:
        return BodyModel(
            v_template=arr["v_template"], shapedirs=arr["shapedirs"][:, :, :num_betas],
            posedirs=posedirs, J_regressor=arr["J_regressor"], weights=arr["weights"],
            parents=parents, faces=arr["f"], coco17_regressor=coco, name=name)
    except BodyModelError as e:
        raise BodyModelError(f"{path}: {e}") from e
