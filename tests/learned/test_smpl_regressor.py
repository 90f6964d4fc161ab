"""The learned SMPL regressor: checkpoints, refusal of mismatches, geometry, shipped weights."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from safetensors.torch import save_file
from scipy.spatial.transform import Rotation

from freecap_graph.body.model import BodyModel, load_body_model
from freecap_graph.body.procedural import procedural_motion
from freecap_graph.body.solver import (
    CheckpointError,
    SmplSolverParams,
    default_checkpoint_path,
    solve_smpl,
)
from freecap_graph.evaluation.metrics import j_err_ps_m
from learned.body_torch import TorchBodyModel
from learned.checkpoint_io import model_fingerprint, read_metadata
from learned.smpl_solver.checkpoint import load_checkpoint, save_checkpoint
from learned.smpl_solver.infer import SmplRegressor, window_starts
from learned.smpl_solver.net import (
    NetConfig,
    SmplRegressorNet,
    canonicalise,
    to_world,
)
from learned.smpl_solver.train import MatrixFK

R_YUP_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
SMALL = NetConfig(window=8, d_model=16, num_layers=1, num_heads=2)


@pytest.fixture(scope="module")
def anny24() -> BodyModel:
    return load_body_model("anny24")


def _random_net(cfg: NetConfig = SMALL, seed: int = 0) -> SmplRegressorNet:
    torch.manual_seed(seed)
    net = SmplRegressorNet(cfg)
    with torch.no_grad():  # the heads start at zero; give them weights to test with
        for h in (net.head_rot, net.head_off):
            h.weight.normal_(std=0.05)
    return net.eval()


def _window_inputs(B: int, T: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    joints = torch.randn(B, T, 24, 3, generator=g) * 0.3 + torch.tensor([5.0, 2.0, 1.0])
    centroid = joints.mean(dim=2) + 0.05 * torch.randn(B, T, 3, generator=g)
    has = torch.ones(B, T)
    return joints, centroid, has


# --- checkpoints ------------------------------------------------------------------------

def test_checkpoint_round_trip(anny24, tmp_path):
    net = _random_net()
    path = tmp_path / "reg.safetensors"
    save_checkpoint(path, net, anny24, {"note": "unit test"})
    meta = read_metadata(path)
    assert meta["model_name"] == "anny24" and meta["joint_convention"] == "smpl24"
    assert meta["window"] == "8" and meta["version"] == "1"
    assert meta["model_fingerprint"] == model_fingerprint(anny24)
    net2, meta2 = load_checkpoint(path, anny24)
    assert meta2["net"] == SMALL.to_dict() and meta2["training"] == {"note": "unit test"}
    can = canonicalise(*_window_inputs(3, 8))
    with torch.no_grad():
        for a, b in zip(net(can), net2(can)):
            torch.testing.assert_close(a, b)


def test_checkpoint_for_another_body_model_is_refused(anny24, tmp_path):
    path = tmp_path / "reg.safetensors"
    save_checkpoint(path, _random_net(), anny24, {})
    other = dataclasses.replace(anny24, name="SMPL_NEUTRAL")
    with pytest.raises(CheckpointError, match="trained for body model 'anny24'.*'SMPL_NEUTRAL'"):
        load_checkpoint(path, other)
    # same name, different skeleton: caught by the fingerprint
    taller = dataclasses.replace(anny24, v_template=anny24.v_template * 1.1)
    with pytest.raises(CheckpointError, match="fingerprint"):
        load_checkpoint(path, taller)
    # and through the solver, with the message intact
    with pytest.raises(CheckpointError, match="SMPL_NEUTRAL"):
        solve_smpl(np.zeros((4, 24, 3)), model=other, regressor=str(path))


def test_checkpoint_with_another_joint_convention_or_version_is_refused(anny24, tmp_path):
    net = _random_net()
    state = {k: v.contiguous() for k, v in net.state_dict().items()}
    base = {"format": "freecap.smpl_solver", "version": "1", "model_name": "anny24",
            "model_fingerprint": model_fingerprint(anny24), "joint_convention": "coco17",
            "window": "8", "net": json.dumps(SMALL.to_dict()), "training": "{}"}
    p1 = tmp_path / "coco.safetensors"
    save_file(state, str(p1), metadata=base)
    with pytest.raises(CheckpointError, match="joint convention 'coco17'"):
        load_checkpoint(p1, anny24)
    p2 = tmp_path / "v0.safetensors"
    save_file(state, str(p2), metadata={**base, "joint_convention": "smpl24", "version": "0"})
    with pytest.raises(CheckpointError, match="version '0'"):
        load_checkpoint(p2, anny24)
    p3 = tmp_path / "arch.safetensors"
    big = dict(SMALL.to_dict(), d_model=32)
    save_file(state, str(p3), metadata={**base, "joint_convention": "smpl24",
                                         "net": json.dumps(big)})
    with pytest.raises(CheckpointError, match="do not fit the architecture"):
        load_checkpoint(p3, anny24)
    p4 = tmp_path / "other.safetensors"
    save_file(state, str(p4), metadata={"format": "something.else"})
    with pytest.raises(CheckpointError, match="not an SMPL-solver checkpoint"):
        load_checkpoint(p4, anny24)
    p5 = tmp_path / "junk.safetensors"
    p5.write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="not a readable safetensors"):
        load_checkpoint(p5, anny24)


# --- geometry ---------------------------------------------------------------------------

def test_matrix_fk_matches_the_torch_body_model(anny24):
    """The training loss poses rotation matrices; it must be TorchBodyModel's forward."""
    from learned.body_torch import axis_angle_to_matrix

    body = TorchBodyModel.from_numpy(anny24, dtype=torch.float64)
    idx = np.arange(0, anny24.num_vertices, 97)
    fk = MatrixFK(body, idx)  # float32 buffers, as in training
    g = torch.Generator().manual_seed(0)
    theta = 0.4 * torch.randn(5, 24, 3, generator=g, dtype=torch.float64)
    beta = torch.randn(5, 10, generator=g, dtype=torch.float64)
    trans = torch.randn(5, 3, generator=g, dtype=torch.float64)
    ref = body(theta, beta, trans)
    joints, verts = fk(axis_angle_to_matrix(theta).float(), beta.float(), trans.float())
    torch.testing.assert_close(joints.double(), ref.joints, atol=2e-5, rtol=0)
    torch.testing.assert_close(verts.double(), ref.vertices[:, idx], atol=2e-5, rtol=0)


def test_predictions_turn_with_the_person_about_z():
    net = _random_net()
    joints, centroid, has = _window_inputs(2, 8, seed=1)
    Rz = torch.as_tensor(Rotation.from_euler("z", 1.1).as_matrix(), dtype=torch.float32)
    turn = lambda x: x @ Rz.T
    with torch.no_grad():
        can = canonicalise(joints, centroid, has)
        rot, off, beta = net(can)
        rot_w, pel = to_world(can, rot, off)
        can2 = canonicalise(turn(joints), turn(centroid), has)
        rot2, off2, beta2 = net(can2)
        rot_w2, pel2 = to_world(can2, rot2, off2)
    torch.testing.assert_close(beta2, beta, atol=1e-4, rtol=0)
    torch.testing.assert_close(rot_w2[:, :, 1:], rot_w[:, :, 1:], atol=1e-4, rtol=0)
    torch.testing.assert_close(rot_w2[:, :, 0], Rz @ rot_w[:, :, 0], atol=1e-4, rtol=0)
    torch.testing.assert_close(pel2, turn(pel), atol=1e-4, rtol=0)


def test_window_starts_cover_the_sequence():
    assert window_starts(5, 16, 8).tolist() == [0]
    s = window_starts(41, 16, 8)
    assert s[0] == 0 and s[-1] == 41 - 16 and np.all(np.diff(s) <= 8)


def test_short_sequences_and_points_are_handled(anny24, tmp_path):
    path = tmp_path / "reg.safetensors"
    save_checkpoint(path, _random_net(), anny24, {})
    reg = SmplRegressor.load(path, anny24)
    rng = np.random.default_rng(0)
    joints = rng.normal(scale=0.3, size=(5, 24, 3)) + [3.0, 1.0, 1.0]
    out = reg.predict(joints)
    assert out.theta.shape == (5, 24, 3) and out.trans.shape == (5, 3)
    assert out.beta.shape == (10,) and out.model_name == "anny24"
    pts = [rng.normal(size=(30, 3)) + [3.0, 1.0, 1.0] if f % 2 else None for f in range(5)]
    out2 = reg.predict(joints, pts)
    assert np.all(np.isfinite(out2.trans)) and not np.allclose(out2.trans, out.trans)
    with pytest.raises(ValueError, match="NaN"):
        reg.predict(np.full((5, 24, 3), np.nan))


# --- the shipped checkpoint -------------------------------------------------------------

def test_shipped_checkpoint_loads_and_regresses_held_out_motion(anny24):
    path = default_checkpoint_path("anny24")
    assert path is not None and path.is_file(), "run python -m learned.smpl_solver.train"
    meta = read_metadata(path)
    assert meta["model_name"] == "anny24" and meta["joint_convention"] == "smpl24"
    assert int(meta["window"]) >= 8 and meta["version"] == "1"
    assert path.stat().st_size < 4 * 1024 * 1024
    reg = SmplRegressor.load(path, anny24)
    rng = np.random.default_rng(5)
    beta = np.clip(rng.normal(size=10), -2, 2)
    m = procedural_motion("walk", 6.0, 30.0, 1234, model=anny24, beta=beta)
    th, tr = m.theta[::3].copy(), m.trans[::3]
    Rw = Rotation.from_euler("z", -2.0).as_matrix() @ R_YUP_TO_ZUP
    th[:, 0] = (Rotation.from_matrix(Rw) * Rotation.from_rotvec(th[:, 0])).as_rotvec()
    j0 = anny24.rest_joints(beta)[0]
    trans = (tr + j0) @ Rw.T - j0 + [6.0, 3.0, 0.0]
    joints = anny24.forward(th, beta, trans, return_vertices=False).joints
    noisy = joints + rng.normal(scale=0.03, size=joints.shape)
    est = reg.predict(noisy)
    pred = anny24.forward(est.theta, est.beta, est.trans, return_vertices=False).joints
    assert j_err_ps_m(pred, joints) < 0.08
    assert np.linalg.norm(pred[:, 0] - joints[:, 0], axis=-1).mean() < 0.08
    fit = solve_smpl(noisy, model=anny24, params=SmplSolverParams(), regressor="auto")
    assert fit.init == "regressor"
    assert j_err_ps_m(fit.joints, joints) < 0.035
