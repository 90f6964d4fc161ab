"""Body model: rotation helpers, LBS semantics, the anny24 asset, loaders, the torch twin."""

from __future__ import annotations

import pickle
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse
from scipy.spatial.transform import Rotation

from freecap_graph.body.model import BUILTIN_MODELS, BodyModel, BodyModelError, load_body_model
from freecap_graph.core import rotations as rot
from freecap_graph.core.skeleton import COCO17, SMPL24

SMPL_PARENTS = np.array(SMPL24.parents)


@pytest.fixture(scope="module")
def anny24() -> BodyModel:
    return load_body_model("anny24")


# --- rotations --------------------------------------------------------------------------


def test_rodrigues_matches_scipy_including_tiny_angles():
    rng = np.random.default_rng(0)
    aa = np.concatenate([rng.normal(size=(50, 3)), 1e-6 * rng.normal(size=(10, 3)),
                         np.zeros((1, 3)), [[np.pi - 1e-9, 0.0, 0.0]]])
    R = rot.axis_angle_to_matrix(aa)
    np.testing.assert_allclose(R, Rotation.from_rotvec(aa).as_matrix(), atol=1e-12)
    assert rot.axis_angle_to_matrix(aa.reshape(2, 31, 3)).shape == (2, 31, 3, 3)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)


def test_axis_angle_and_6d_round_trips():
    rng = np.random.default_rng(1)
    aa = rng.normal(size=(4, 5, 3))
    aa *= (np.minimum(np.linalg.norm(aa, axis=-1), 3.0) / np.linalg.norm(aa, axis=-1))[..., None]
    np.testing.assert_allclose(rot.matrix_to_axis_angle(rot.axis_angle_to_matrix(aa)), aa,
                               atol=1e-10)
    R = rot.axis_angle_to_matrix(aa)
    np.testing.assert_allclose(rot.rot6d_to_matrix(rot.matrix_to_rot6d(R)), R, atol=1e-12)
    # Gram-Schmidt: any non-degenerate 6-vector gives a proper rotation
    Q = rot.rot6d_to_matrix(rng.normal(size=(20, 6)))
    np.testing.assert_allclose(Q @ np.swapaxes(Q, -1, -2), np.broadcast_to(np.eye(3), Q.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Q), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot.geodesic_angle(R, R), 0.0, atol=1e-6)
    np.testing.assert_allclose(rot.skew(aa) @ aa[..., None], 0.0, atol=1e-12)


# --- LBS on a tiny hand-made model ------------------------------------------------------


def _chain_model(posedirs: np.ndarray | None = None) -> BodyModel:
    """Three joints on the x axis at 0, 1, 2 m; vertices placed so LBS can be done by hand.

    vertices: 0-2 at the joints (the regressor picks them), 3 = (1.5, 0.1, 0) on joint 1,
    4 = (1.5, 0, 0) half joint 1 / half joint 2, 5 = (2.5, 0, 0) on joint 2.
    """
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [1.5, 0.1, 0], [1.5, 0, 0], [2.5, 0, 0]],
                 dtype=float)
    w = np.zeros((6, 3))
    w[[0, 1, 2, 3, 5], [0, 1, 2, 1, 2]] = 1.0
    w[4, [1, 2]] = 0.5
    shapedirs = np.zeros((6, 3, 1))
    shapedirs[:, 0, 0] = v[:, 0]  # beta_0 = 1 doubles every x
    return BodyModel(v_template=v, shapedirs=shapedirs, posedirs=posedirs,
                     J_regressor=np.eye(3, 6), weights=w, parents=np.array([-1, 0, 1]),
                     faces=np.array([[0, 1, 3]]), name="chain")


def _rz(deg: float) -> np.ndarray:
    return np.array([0.0, 0.0, np.deg2rad(deg)])


def test_lbs_chain_rotated_by_hand():
    m = _chain_model()
    theta = np.stack([np.zeros(3), _rz(90), _rz(90)])  # joint 1 and joint 2 each +90 deg (z)
    trans = np.array([0.1, -0.2, 0.3])
    out = m.forward(theta, trans=trans)
    # joint 2 at J1 + Rz90 (1, 0, 0); vertex 3 about joint 1; vertex 5 with Rz180 about joint 2;
    # vertex 4 is the mean of (1, 0.5, 0) [joint 1] and (1.5, 1, 0) [joint 2]
    joints = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], dtype=float)
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0.9, 0.5, 0], [1.25, 0.75, 0],
                      [0.5, 1, 0]])
    np.testing.assert_allclose(out.joints[0], joints + trans, atol=1e-12)
    np.testing.assert_allclose(out.vertices[0], verts + trans, atol=1e-12)
    np.testing.assert_allclose(out.joint_transforms[0, :, :3, 3], out.joints[0], atol=1e-12)
    np.testing.assert_allclose(out.joint_transforms[0, 2, :3, :3],
                               rot.axis_angle_to_matrix(_rz(180)), atol=1e-12)


def test_lbs_chain_root_rotation_shape_and_pose_blend():
    # root +90 deg about y turns the whole chain: x -> -z
    m = _chain_model()
    out = m.forward(np.stack([[0.0, np.pi / 2, 0.0], np.zeros(3), np.zeros(3)]))
    np.testing.assert_allclose(out.vertices[0], m.v_template @ np.array(
        [[0, 0, -1], [0, 1, 0], [1, 0, 0]], dtype=float), atol=1e-12)
    # non-commuting: root +90 deg about y after joint 1 +90 deg about z; (x, y, z) -> (z, y, -x)
    # of the z-only result: joint 2 (1, 1, 0) -> (0, 1, -1), vertex 3 (0.9, 0.5, 0) ->
    # (0, 0.5, -0.9), vertex 5 (1, 1.5, 0) -> (0, 1.5, -1)
    out = m.forward(np.stack([[0.0, np.pi / 2, 0.0], _rz(90), np.zeros(3)]))
    np.testing.assert_allclose(out.joints[0, 2], [0, 1, -1], atol=1e-12)
    np.testing.assert_allclose(out.vertices[0, [3, 5]], [[0, 0.5, -0.9], [0, 1.5, -1]],
                               atol=1e-12)
    # beta_0 = 1 doubles x, so the regressed joints move to 0, 2, 4
    np.testing.assert_allclose(m.rest_joints(np.array([1.0])), [[0, 0, 0], [2, 0, 0], [4, 0, 0]])
    out = m.forward(np.zeros((3, 3)), beta=np.array([1.0]))
    np.testing.assert_allclose(out.vertices[0, 5], [5.0, 0, 0], atol=1e-12)
    # pose blend: feature index (j - 1) * 9 + 3 a + b is (R_j - I)[a, b]; put a z-offset on
    # vertex 3 driven by joint 1's (0, 0) entry, which is cos(90 deg) - 1 = -1
    posedirs = np.zeros((6, 3, 18))
    posedirs[3, 2, 0] = 0.05
    posedirs[5, 2, 9 + 1] = 0.07  # joint 2's (0, 1) entry = -sin(90 deg) = -1
    m = _chain_model(posedirs)
    out = m.forward(np.stack([np.zeros(3), _rz(90), _rz(90)]))
    np.testing.assert_allclose(out.vertices[0, 3], [0.9, 0.5, -0.05], atol=1e-12)
    np.testing.assert_allclose(out.vertices[0, 5], [0.5, 1, -0.07], atol=1e-12)


def test_forward_batching_and_fast_path():
    m = _chain_model()
    rng = np.random.default_rng(2)
    theta = rng.normal(scale=0.7, size=(5, 3, 3))
    beta = rng.normal(size=(5, 1))
    trans = rng.normal(size=(5, 3))
    full = m.forward(theta, beta, trans)
    fast = m.forward(theta, beta, trans, return_vertices=False)
    assert fast.vertices is None
    np.testing.assert_array_equal(fast.joints, full.joints)
    np.testing.assert_array_equal(fast.joint_transforms, full.joint_transforms)
    for t in range(5):  # per-frame calls give the same frames
        one = m.forward(theta[t], beta[t], trans[t])
        np.testing.assert_allclose(one.vertices[0], full.vertices[t], atol=1e-12)
    with pytest.raises(BodyModelError, match="theta"):
        m.forward(np.zeros((5, 4, 3)))
    with pytest.raises(BodyModelError, match="beta"):
        m.forward(theta, np.zeros((4, 1)))
    with pytest.raises(BodyModelError, match="trans"):
        m.forward(theta, trans=np.zeros((4, 3)))


# --- the shipped anny24 asset -----------------------------------------------------------


def test_anny24_asset_layout(anny24):
    path = BUILTIN_MODELS["anny24"]
    assert path.stat().st_size < 10e6
    with np.load(path) as npz:  # plain arrays only: no pickle needed
        assert str(npz["model_name"]) == "anny24"
        assert str(npz["joint_convention"]) == "smpl24"
        assert "Apache" in str(npz["license"]) and "CC0" in str(npz["license"])
        assert npz["posedirs"].shape == (anny24.num_vertices, 3, 207)
        assert npz["kintree_table"][0, 0] == 2**32 - 1
    m = anny24
    assert m.name == "anny24"
    assert 5000 <= m.num_vertices <= 14000
    assert (m.num_joints, m.num_betas) == (24, 10)
    assert m.posedirs is None  # stored zeros: Anny is plain LBS
    np.testing.assert_array_equal(m.parents, SMPL_PARENTS)
    np.testing.assert_allclose(m.weights.sum(axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(m.J_regressor.sum(axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(m.coco17_regressor.sum(axis=1), 1.0, atol=1e-5)


def test_anny24_axes_and_shape_space(anny24):
    m = anny24
    J = m.rest_joints()
    idx = SMPL24.index
    # y-up: head above pelvis above ankles; left on +x; T-pose: wrists level with shoulders
    assert J[idx("head"), 1] > J[idx("pelvis"), 1] > J[idx("left_ankle"), 1]
    assert J[idx("left_wrist"), 0] > 0.5 and J[idx("right_wrist"), 0] < -0.5
    assert abs(J[idx("left_wrist"), 1] - J[idx("left_shoulder"), 1]) < 0.03
    # facing +z: the nose is in front of the head joint, the toes in front of the ankles
    coco = m.coco17(m.v_template)
    assert coco[COCO17.index("nose"), 2] > J[idx("head"), 2] + 0.05
    assert J[idx("left_foot"), 2] > J[idx("left_ankle"), 2] + 0.05
    height = np.ptp(m.v_template[:, 1])
    assert 1.55 < height < 1.85
    # +beta_0 makes the body taller, and each beta moves the mesh by a sizeable amount
    tall = m.shaped_vertices(np.r_[2.0, np.zeros(9)])
    assert np.ptp(tall[:, 1]) > height + 0.1
    assert np.all(np.linalg.norm(m.shapedirs, axis=1).max(axis=0) > 1e-3)
    # symmetry of the joint regressor (left/right joints mirror through x = 0)
    for a, b in SMPL24.flip_pairs:
        np.testing.assert_allclose(J[a] * [-1, 1, 1], J[b], atol=2e-3)


def test_anny24_joints_inside_mesh(anny24):
    trimesh = pytest.importorskip("trimesh")
    rng = np.random.default_rng(3)
    betas = [np.zeros(10), np.r_[2.5, np.zeros(9)], np.r_[-2.5, np.zeros(9)],
             rng.normal(size=10), rng.normal(size=10)]
    for beta in betas:
        mesh = trimesh.Trimesh(anny24.shaped_vertices(beta), anny24.faces, process=False)
        assert mesh.is_watertight
        inside = mesh.contains(anny24.rest_joints(beta))
        assert inside.all(), [SMPL24.joint_names[j] for j in np.flatnonzero(~inside)]


def test_anny24_coco_keypoints_near_matching_joints(anny24):
    out = anny24.forward(np.zeros((24, 3)))
    coco = anny24.coco17(out.vertices)[0]
    for name in ("left_shoulder", "right_elbow", "left_wrist", "right_knee", "left_ankle",
                 "right_hip"):
        d = np.linalg.norm(coco[COCO17.index(name)] - out.joints[0, SMPL24.index(name)])
        assert d < 0.07, (name, d)


def test_anny24_posed_mesh_follows_joints(anny24):
    """Bending the left elbow 90 deg moves the forearm vertices rigidly with it."""
    theta = np.zeros((24, 3))
    theta[SMPL24.index("left_elbow")] = [0.0, -np.pi / 2, 0.0]  # forearm to the front
    out = anny24.forward(theta)
    wrist = out.joints[0, SMPL24.index("left_wrist")]
    elbow = out.joints[0, SMPL24.index("left_elbow")]
    d = (wrist - elbow) / np.linalg.norm(wrist - elbow)
    np.testing.assert_allclose(d, [0.0, 0.0, 1.0], atol=0.05)
    forearm = anny24.weights[:, SMPL24.index("left_elbow")] > 1.0 - 1e-6
    assert forearm.sum() > 20
    rest = anny24.v_template[forearm] - anny24.rest_joints()[SMPL24.index("left_elbow")]
    posed = out.vertices[0, forearm] - elbow
    np.testing.assert_allclose(np.linalg.norm(posed, axis=1), np.linalg.norm(rest, axis=1),
                               atol=1e-9)


# --- loaders ----------------------------------------------------------------------------


def _smpl_like_arrays(rng: np.random.Generator, V: int = 40, betas: int = 300) -> dict:
    w = rng.dirichlet(np.ones(24), size=V)
    jr = np.zeros((24, V))
    for j in range(24):
        cols = rng.choice(V, size=4, replace=False)
        jr[j, cols] = rng.dirichlet(np.ones(4))
    kintree = np.stack([SMPL_PARENTS, np.arange(24)]).astype(np.int64)
    kintree[0, 0] = 2**32 - 1
    return {
        "v_template": rng.normal(size=(V, 3)),
        "f": rng.integers(0, V, size=(30, 3)).astype(np.uint32),
        "shapedirs": rng.normal(scale=0.01, size=(V, 3, betas)),
        "posedirs": rng.normal(scale=0.01, size=(V, 3, 207)),
        "J_regressor": jr,
        "weights": w,
        "kintree_table": kintree,
        "J_regressor_prior": np.array(scipy.sparse.csc_matrix(jr)),  # unused, pickled
    }


def test_npz_round_trip_smpl_layout(tmp_path):
    rng = np.random.default_rng(4)
    arrays = _smpl_like_arrays(rng)
    arrays.pop("J_regressor_prior")
    path = tmp_path / "SMPL_TEST.npz"
    np.savez(path, **arrays)
    m = load_body_model(path)
    assert m.name == "SMPL_TEST"
    np.testing.assert_array_equal(m.v_template, arrays["v_template"])
    np.testing.assert_array_equal(m.shapedirs, arrays["shapedirs"][:, :, :10])
    np.testing.assert_array_equal(m.posedirs, arrays["posedirs"])
    np.testing.assert_array_equal(m.J_regressor, arrays["J_regressor"])
    np.testing.assert_array_equal(m.parents, SMPL_PARENTS)
    np.testing.assert_array_equal(m.faces, arrays["f"].astype(np.int64))
    assert load_body_model(path, num_betas=16).num_betas == 16
    # the loaded model poses like SMPL: pose blend then LBS (check one vertex by hand)
    theta = rng.normal(scale=0.3, size=(24, 3))
    beta = rng.normal(size=10)
    out = m.forward(theta, beta)
    R = rot.axis_angle_to_matrix(theta)
    v_shaped = arrays["v_template"] + arrays["shapedirs"][:, :, :10] @ beta
    J = arrays["J_regressor"] @ v_shaped
    G = [None] * 24
    for j in range(24):
        local = np.eye(4)
        local[:3, :3] = R[j]
        local[:3, 3] = J[j] - (J[SMPL_PARENTS[j]] if j else 0.0)
        G[j] = local if j == 0 else G[SMPL_PARENTS[j]] @ local
    feat = (R[1:] - np.eye(3)).reshape(-1)
    k = 7
    vp = v_shaped[k] + arrays["posedirs"][k] @ feat
    expect = sum(arrays["weights"][k, j] * (G[j][:3, :3] @ (vp - J[j]) + G[j][:3, 3])
                 for j in range(24))
    np.testing.assert_allclose(out.vertices[0, k], expect, atol=1e-12)
    np.testing.assert_allclose(out.joints[0], [g[:3, 3] for g in G], atol=1e-12)


def test_npz_with_sparse_object_regressor_needs_opt_in(tmp_path):
    rng = np.random.default_rng(5)
    arrays = _smpl_like_arrays(rng)
    dense = arrays["J_regressor"]
    arrays["J_regressor"] = np.array(scipy.sparse.csc_matrix(dense), dtype=object)
    path = tmp_path / "sparse.npz"
    np.savez(path, **arrays)
    with pytest.raises(BodyModelError, match=r"sparse\.npz.*'J_regressor'.*allow_pickle=True"):
        load_body_model(path)
    m = load_body_model(path, allow_pickle=True)
    assert scipy.sparse.issparse(m.J_regressor)
    np.testing.assert_allclose(m.J_regressor.toarray(), dense)
    np.testing.assert_allclose(m.rest_joints(), dense @ arrays["v_template"], atol=1e-12)


def test_npz_unused_pickled_key_does_not_need_opt_in(tmp_path):
    arrays = _smpl_like_arrays(np.random.default_rng(6))  # J_regressor_prior is an object
    path = tmp_path / "with_prior.npz"
    np.savez(path, **arrays)
    assert load_body_model(path).num_joints == 24


def test_pkl_refused_without_opt_in_and_loaded_with_it(tmp_path):
    rng = np.random.default_rng(7)
    arrays = _smpl_like_arrays(rng)
    arrays["J_regressor"] = scipy.sparse.csc_matrix(arrays["J_regressor"])  # as SMPL's pkl
    path = tmp_path / "SMPL_TEST.pkl"
    with open(path, "wb") as fh:
        pickle.dump(arrays, fh)
    with pytest.raises(BodyModelError, match="allow_pickle=True") as err:
        load_body_model(path)
    assert "execute arbitrary code" in str(err.value) and "SMPL_TEST.pkl" in str(err.value)
    m = load_body_model(path, allow_pickle=True)
    np.testing.assert_allclose(m.J_regressor.toarray(), arrays["J_regressor"].toarray())
    np.testing.assert_array_equal(m.shapedirs, arrays["shapedirs"][:, :, :10])


@pytest.mark.parametrize("mutate,key", [
    (lambda a: a.pop("weights"), "weights"),
    (lambda a: a.update(shapedirs=a["shapedirs"][:-1]), "shapedirs"),
    (lambda a: a.update(J_regressor=a["J_regressor"][:5]), "J_regressor"),
    (lambda a: a.update(posedirs=a["posedirs"][..., :10]), "posedirs"),
    (lambda a: a.update(kintree_table=a["kintree_table"][:, :20]), "kintree_table"),
    (lambda a: a.update(shapedirs=a["shapedirs"][..., :4]), "shapedirs"),
])
def test_bad_files_name_file_and_key(tmp_path, mutate, key):
    arrays = _smpl_like_arrays(np.random.default_rng(8))
    arrays.pop("J_regressor_prior")
    mutate(arrays)
    path = tmp_path / "broken.npz"
    np.savez(path, **arrays)
    with pytest.raises(BodyModelError, match=rf"broken\.npz.*{key}"):
        load_body_model(path)


def test_bad_names_and_formats(tmp_path):
    with pytest.raises(BodyModelError, match="no body model file"):
        load_body_model(tmp_path / "missing.npz")
    (tmp_path / "model.obj").write_text("v 0 0 0\n")
    with pytest.raises(BodyModelError, match="unsupported"):
        load_body_model(tmp_path / "model.obj")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(BodyModelError, match="junk.npz"):
        load_body_model(tmp_path / "junk.npz")
    assert issubclass(BodyModelError, ValueError)


def test_importing_body_does_not_import_torch():
    code = ("import sys, freecap_graph.body, freecap_graph.body.model, "
            "freecap_graph.core.rotations\n"
            "freecap_graph.body.model.load_body_model('anny24')\n"
            "print('torch' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


# --- torch twin -------------------------------------------------------------------------


def test_torch_twin_matches_numpy_on_anny24(anny24):
    torch = pytest.importorskip("torch")
    from learned.body_torch import TorchBodyModel

    tm = TorchBodyModel.from_numpy(anny24)
    rng = np.random.default_rng(9)
    theta = rng.normal(scale=0.5, size=(3, 24, 3))
    theta[0] = 0.0  # the series branch of Rodrigues
    cases = [(rng.normal(size=10), rng.normal(size=(3, 3))),
             (rng.normal(size=(3, 10)), rng.normal(size=3)),
             (None, None)]
    for beta, trans in cases:
        ref = anny24.forward(theta, beta, trans)
        out = tm(torch.as_tensor(theta), None if beta is None else torch.as_tensor(beta),
                 None if trans is None else torch.as_tensor(trans))
        np.testing.assert_allclose(out.joints.numpy(), ref.joints, atol=1e-5, rtol=0)
        np.testing.assert_allclose(out.vertices.numpy(), ref.vertices, atol=1e-5, rtol=0)
        np.testing.assert_allclose(out.joint_transforms.numpy(), ref.joint_transforms,
                                   atol=1e-5, rtol=0)
        np.testing.assert_allclose(tm.coco17(out.vertices).numpy(),
                                   anny24.coco17(ref.vertices), atol=1e-5, rtol=0)
    fast = tm(torch.as_tensor(theta), return_vertices=False)
    assert fast.vertices is None
    np.testing.assert_allclose(fast.joints.numpy(), anny24.forward(theta).joints, atol=1e-5)


def test_torch_twin_matches_numpy_with_posedirs_and_has_finite_gradients():
    torch = pytest.importorskip("torch")
    from learned.body_torch import TorchBodyModel

    rng = np.random.default_rng(10)
    m = load_body_model_from_arrays(_smpl_like_arrays(rng))
    tm = TorchBodyModel.from_numpy(m)
    assert m.posedirs is not None
    theta = rng.normal(scale=0.4, size=(2, 24, 3))
    beta = rng.normal(size=10)
    ref = m.forward(theta, beta)
    out = tm(torch.as_tensor(theta), torch.as_tensor(beta))
    np.testing.assert_allclose(out.vertices.numpy(), ref.vertices, atol=1e-5, rtol=0)
    th = torch.zeros(1, 24, 3, dtype=torch.float64, requires_grad=True)  # gradient at zero
    tm(th).vertices.square().sum().backward()
    assert torch.isfinite(th.grad).all() and th.grad.abs().sum() > 0


def load_body_model_from_arrays(arrays: dict) -> BodyModel:
    parents = arrays["kintree_table"][0].astype(np.int64)
    parents[0] = -1
    return BodyModel(v_template=arrays["v_template"], shapedirs=arrays["shapedirs"][..., :10],
                     posedirs=arrays["posedirs"], J_regressor=arrays["J_regressor"],
                     weights=arrays["weights"], parents=parents, faces=arrays["f"],
                     name="synthetic")
