"""SMPL solver: model fitting (numpy), the solver API, inputs, config and the torch boundary."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from freecap_graph.body import fit as ft
from freecap_graph.body.model import BodyModel, load_body_model
from freecap_graph.body.procedural import procedural_motion
from freecap_graph.body.solver import (
    CheckpointError,
    SmplSolverParams,
    load_smpl_solver_params,
    solve_smpl,
    with_fit_overrides,
)
from freecap_graph.core.rotations import axis_angle_to_matrix, geodesic_angle
from freecap_graph.evaluation.metrics import ang_err_deg, j_err_ps_m, sucd_m
from freecap_graph.io.errors import InputError

R_YUP_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@pytest.fixture(scope="module")
def anny24() -> BodyModel:
    return load_body_model("anny24")


def _world_clip(model: BodyModel, kind: str, seconds: float, seed: int, yaw: float = 0.7):
    """A procedural clip at 10 Hz turned into the z-up world; returns theta, beta, trans,
    joints (world)."""
    rng = np.random.default_rng(seed)
    beta = np.clip(rng.normal(size=10), -2, 2)
    # made at 30 fps and sampled at 10 Hz (the clip's root path is smoother that way)
    m = procedural_motion(kind, seconds, 30.0, 1000 + seed, model=model, beta=beta)
    m = dataclasses.replace(m, theta=m.theta[::3], trans=m.trans[::3], fps=10.0)
    Rw = Rotation.from_euler("z", yaw).as_matrix() @ R_YUP_TO_ZUP
    theta = m.theta.copy()
    theta[:, 0] = (Rotation.from_matrix(Rw) * Rotation.from_rotvec(m.theta[:, 0])).as_rotvec()
    j0 = model.rest_joints(beta)[0]
    trans = (m.trans + j0) @ Rw.T - j0 + np.array([4.0, -2.0, 0.0])
    joints = model.forward(theta, beta, trans, return_vertices=False).joints
    return theta, beta, trans, joints


def _no_regressor_params(**fit) -> SmplSolverParams:
    return with_fit_overrides(SmplSolverParams(), **fit)


# --- recovery ---------------------------------------------------------------------------

def test_fit_recovers_known_parameters_from_noise_free_joints(anny24):
    theta, beta, trans, joints = _world_clip(anny24, "walk", 2.0, seed=1)
    # Trust the joints (1 mm): the priors then only choose among exact solutions (twist
    # that no joint position sees, and the leaf rotations).
    params = _no_regressor_params(sigma_joint_m=0.001, max_iters=30, rel_tol=1e-10,
                                  cg_rel_tol=1e-10, cg_max_iters=200)
    fit = solve_smpl(joints, model=anny24, params=params, regressor=None)
    assert fit.init == "tpose"
    err = np.linalg.norm(fit.joints - joints, axis=-1)
    assert err.max() < 1e-3, err.max()
    assert np.nanmax(fit.residual_joint_mm) < 1.0
    # Joints see the leading shape directions; the others (mostly girth) hardly move a
    # joint, so the shape prior keeps them small. The rest skeleton must match.
    np.testing.assert_allclose(fit.beta[:4], beta[:4], atol=0.02)
    rest_err = np.linalg.norm(anny24.rest_joints(fit.beta) - anny24.rest_joints(beta), axis=-1)
    assert rest_err.max() < 1e-3, rest_err.max()
    np.testing.assert_allclose(fit.trans, trans, atol=2e-3)
    G_fit = axis_angle_to_matrix(fit.theta)
    root_err = np.rad2deg(geodesic_angle(G_fit[:, 0], axis_angle_to_matrix(theta[:, 0])))
    assert root_err.max() < 0.5, root_err.max()
    assert ang_err_deg(fit.theta, theta, anny24.parents) < 3.0


def test_fit_with_noise_stays_within_bounds_and_beats_the_input(anny24):
    theta, _, _, joints = _world_clip(anny24, "run", 3.0, seed=2)
    rng = np.random.default_rng(0)
    noisy = joints + rng.normal(scale=0.03, size=joints.shape)
    fit = solve_smpl(noisy, model=anny24, params=SmplSolverParams(), regressor=None)
    in_err = j_err_ps_m(noisy, joints)
    out_err = j_err_ps_m(fit.joints, joints)
    assert out_err < 0.035, out_err
    assert out_err < 0.6 * in_err, (out_err, in_err)
    assert ang_err_deg(fit.theta, theta, anny24.parents) < 8.0
    assert fit.iterations >= 1 and fit.refine_time_s > 0


def test_missing_joints_are_tolerated(anny24):
    _, _, _, joints = _world_clip(anny24, "walk", 2.0, seed=3)
    obs = joints.copy()
    obs[5, 20:] = np.nan          # a hand occluded in one frame
    obs[8] = np.nan               # a whole frame missing
    fit = solve_smpl(obs, model=anny24, params=_no_regressor_params(sigma_joint_m=0.005),
                     regressor=None)
    assert np.all(np.isfinite(fit.theta))
    assert np.isnan(fit.residual_joint_mm[8])
    # the gap is bridged close to the truth (temporal terms + the model)
    assert np.linalg.norm(fit.joints[8] - joints[8], axis=-1).mean() < 0.03


# --- the linearisation against numerical derivatives (GTSAM-style) ----------------------

@pytest.mark.parametrize("optimise_leaves", [False, True])
def test_joint_normal_equations_match_numerical_jacobians(anny24, optimise_leaves):
    _, _, _, joints = _world_clip(anny24, "wave", 0.6, seed=4)
    rng = np.random.default_rng(1)
    obs = joints + rng.normal(scale=0.05, size=joints.shape)
    th0, b0, tr0 = ft.init_from_joints(anny24, obs)
    b0 = b0 + rng.normal(scale=0.3, size=10)
    params = ft.FitParams(sigma_rot_accel_deg_s2=0, sigma_trans_accel_m_s2=0,
                          prior_sigma_scale=0, joint_huber_k=1.0)
    prob = ft._Problem(anny24, obs, None, 10.0, params, None, optimise_leaves)
    R = axis_angle_to_matrix(th0)
    _, p0, (Hff, gf, Hfb, _, _) = prob.evaluate(R, b0, tr0, True)
    F, n = prob.F, prob.n
    eps = 1e-6
    J = np.zeros((F, 72, n))
    for v in range(n):
        dx = np.zeros((F, n))
        dx[:, v] = eps
        p_plus = ft._fk(prob.kin, *prob.retract(R, b0, tr0, dx, np.zeros(10)))[1]
        p_minus = ft._fk(prob.kin, *prob.retract(R, b0, tr0, -dx, np.zeros(10)))[1]
        J[:, :, v] = (p_plus - p_minus).reshape(F, 72) / (2 * eps)
    Jb = np.zeros((F, 72, 10))
    for k in range(10):
        db = np.zeros(10)
        db[k] = eps
        Jb[:, :, k] = (ft._fk(prob.kin, R, b0 + db, tr0)[1]
                       - ft._fk(prob.kin, R, b0 - db, tr0)[1]).reshape(F, 72) / (2 * eps)
    s = np.linalg.norm(p0 - obs, axis=-1) / params.sigma_joint_m
    w3 = np.repeat(ft._huber_weight(s, 1.0) / params.sigma_joint_m ** 2, 3, axis=1)
    r = (p0 - obs).reshape(F, 72)
    H_num = np.einsum("frn,fr,frm->fnm", J, w3, J)
    assert np.abs(Hff - H_num).max() < 1e-6 * np.abs(H_num).max()
    g_num = np.einsum("frn,fr,fr->fn", J, w3, r)
    assert np.abs(gf - g_num).max() < 1e-6 * np.abs(g_num).max()
    Hfb_num = np.einsum("frn,fr,frk->fnk", J, w3, Jb)
    assert np.abs(Hfb - Hfb_num).max() < 1e-6 * np.abs(Hfb_num).max()


@pytest.mark.parametrize("term", ["joints+priors", "temporal"])
def test_gradient_matches_numerical_cost_derivative(anny24, term):
    """Every term against central differences of the cost through ``retract``."""
    _, _, _, joints = _world_clip(anny24, "walk", 0.8, seed=5)
    rng = np.random.default_rng(2)
    obs = joints + rng.normal(scale=0.02, size=joints.shape)
    th0, b0, tr0 = ft.init_from_joints(anny24, obs)
    th0 = th0 + rng.normal(scale=0.02, size=th0.shape)
    if term == "temporal":
        params, prior = ft.FitParams(joint_huber_k=100.0, prior_sigma_scale=0), None
    else:
        params = ft.FitParams(joint_huber_k=1.0, sigma_rot_accel_deg_s2=0,
                              sigma_trans_accel_m_s2=0)
        prior = ft.load_pose_prior()
    prob = ft._Problem(anny24, obs, None, 10.0, params, prior, False)
    R = axis_angle_to_matrix(th0)
    _, _, (_, gf, _, _, gb) = prob.evaluate(R, b0, tr0, True)
    eps = 1e-6
    F, n = prob.F, prob.n
    num = np.zeros_like(gf)
    for f in range(F):
        for v in range(n):
            dx = np.zeros((F, n))
            dx[f, v] = eps
            c_plus = prob.evaluate(*prob.retract(R, b0, tr0, dx, np.zeros(10)), False)[0]
            c_minus = prob.evaluate(*prob.retract(R, b0, tr0, -dx, np.zeros(10)), False)[0]
            num[f, v] = (c_plus - c_minus) / (2 * eps)
    num_b = np.array([(prob.evaluate(R, b0 + eps * e, tr0, False)[0]
                       - prob.evaluate(R, b0 - eps * e, tr0, False)[0]) / (2 * eps)
                      for e in np.eye(10)])
    scale = np.abs(num).max()
    assert np.abs(gf - num).max() < 1e-6 * scale
    assert np.abs(gb - num_b).max() < 1e-6 * np.abs(num_b).max()


def test_temporal_hessian_operator_is_jtwj_of_the_accelerations(anny24):
    _, _, _, joints = _world_clip(anny24, "run", 0.6, seed=8)
    rng = np.random.default_rng(4)
    th0, b0, tr0 = ft.init_from_joints(anny24, joints)
    params = ft.FitParams(prior_sigma_scale=0)
    prob = ft._Problem(anny24, joints, None, 10.0, params, None, False)
    R = axis_angle_to_matrix(th0)
    prob.evaluate(R, b0, tr0, True)
    F, n = prob.F, prob.n

    def accel(dx):
        a_tr, a_rot, _ = prob._accel(*prob.retract(R, b0, tr0, dx, np.zeros(10))[::2])
        return np.concatenate([np.sqrt(prob.w_tr) * a_tr.ravel(),
                               np.sqrt(prob.w_rot) * a_rot.ravel()])

    eps = 1e-6
    J = np.stack([(accel(eps * e.reshape(F, n)) - accel(-eps * e.reshape(F, n))) / (2 * eps)
                  for e in np.eye(F * n)], axis=1)
    x = rng.normal(size=(F, n))
    ref = (J.T @ (J @ x.ravel())).reshape(F, n)
    assert np.abs(prob.temporal_apply(x) - ref).max() < 1e-5 * np.abs(ref).max()


def test_points_pull_the_surface_onto_the_scan(anny24):
    theta, beta, trans, joints = _world_clip(anny24, "idle", 1.0, seed=6)
    out = anny24.forward(theta, beta, trans, return_vertices=True)
    rng = np.random.default_rng(3)
    pts = [v[rng.choice(len(v), 200, replace=False)] for v in out.vertices]
    noisy = joints + rng.normal(scale=0.03, size=joints.shape)
    params = SmplSolverParams()
    base = solve_smpl(noisy, None, anny24, params, regressor=None)
    with_pts = solve_smpl(noisy, pts, anny24, params, regressor=None)

    def surf_err(fit):
        return np.mean([sucd_m(p, v) for p, v in zip(pts, fit.vertices)])

    assert surf_err(with_pts) < 0.8 * surf_err(base)
    assert np.linalg.norm(with_pts.joints - joints, axis=-1).mean() < 0.03


# --- inputs -----------------------------------------------------------------------------

def test_rejects_other_joint_conventions_with_a_clear_message(anny24):
    with pytest.raises(ft.FitInputError, match=r"SMPL-24.*17 joints per frame"):
        solve_smpl(np.zeros((5, 17, 3)), model=anny24, regressor=None)
    with pytest.raises(ft.FitInputError, match="expected \\(F, 24, 3\\)"):
        solve_smpl(np.zeros((5, 24)), model=anny24, regressor=None)
    with pytest.raises(ft.FitInputError, match="NaN"):
        solve_smpl(np.full((4, 24, 3), np.nan), model=anny24, regressor=None)
    with pytest.raises(ft.FitInputError, match="points: expected 3 entries"):
        solve_smpl(np.zeros((3, 24, 3)), points=[None], model=anny24, regressor=None)


def test_rejects_a_body_model_without_the_smpl24_tree(anny24):
    parents = anny24.parents.copy()
    parents[20] = 16  # wrist hung off the shoulder
    other = dataclasses.replace(anny24, parents=parents, name="not_smpl")
    with pytest.raises(ft.FitInputError, match="SMPL-24 kinematic tree"):
        solve_smpl(np.zeros((3, 24, 3)), model=other, regressor=None)


def test_auto_regressor_falls_back_to_tpose_for_a_model_without_checkpoint(anny24):
    mine = dataclasses.replace(anny24, name="my_own_smpl")
    _, _, _, joints = _world_clip(anny24, "walk", 1.0, seed=7)
    fit = solve_smpl(joints, model=mine, regressor="auto")
    assert fit.init == "tpose"
    assert np.nanmean(fit.residual_joint_mm) < 5.0


def test_explicit_bad_checkpoint_is_a_checkpoint_error(anny24, tmp_path):
    pytest.importorskip("torch")
    bad = tmp_path / "x.safetensors"
    bad.write_bytes(b"not a safetensors file")
    with pytest.raises(CheckpointError, match="x.safetensors"):
        solve_smpl(np.zeros((3, 24, 3)), model=anny24, regressor=str(bad))


# --- config and boundary ----------------------------------------------------------------

def test_yaml_defaults_load_into_typed_params():
    p = load_smpl_solver_params()
    assert p == SmplSolverParams()  # the YAML documents the dataclass defaults
    assert isinstance(p.fit, ft.FitParams) and p.fit.sigma_joint_m == 0.03
    with pytest.raises(InputError, match="sigma_joint"):
        load_smpl_solver_params({"fit": {"sigma_joint": 0.03}})
    with pytest.raises(InputError, match="must be > 0"):
        load_smpl_solver_params({"fit": {"sigma_joint_m": -1.0}})


def test_importing_the_solver_does_not_import_torch():
    code = ("import sys\n"
            "import freecap_graph.body.solver, freecap_graph.body.fit, freecap_graph.bench.smpl\n"
            "print('torch' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_shipped_pose_prior_is_smpl24_and_floored():
    prior = ft.load_pose_prior()
    assert prior.mean.shape == (23, 3) and prior.cov.shape == (23, 3, 3)
    L = prior.whitening(1.0, 4.0)
    sig = 1.0 / np.linalg.svd(L, compute_uv=False)
    assert sig.min() >= np.deg2rad(4.0) - 1e-12
    assert "procedural" in prior.source


def test_bench_smpl_subcommand_runs_and_writes_json(tmp_path):
    import argparse
    import json

    from freecap_graph.bench.smpl import METRIC_KEYS, register_bench_smpl

    parser = argparse.ArgumentParser()
    register_bench_smpl(parser.add_subparsers(dest="bench_command"))
    out = tmp_path / "smpl.json"
    args = parser.parse_args(["smpl", "--seeds", "1000", "--kinds", "walk", "--duration-s",
                              "2", "--no-sim", "--regressor", "none", "--json", str(out)])
    assert args.func(args) == 0
    res = json.loads(out.read_text())
    for key in METRIC_KEYS + ("regress_fps", "refine_fps"):
        assert key in res
    assert res["init"] == "tpose" and res["sim"] is None
    assert res["j_err_ps_mm"] < res["input_j_err_ps_mm"]


def test_graph_cases_take_the_offline_graphs_joints_as_input():
    from freecap_graph.bench.smpl import _longest_run, graph_cases
    from freecap_graph.body.model import load_body_model

    assert _longest_run(np.array([1, 1, 0, 1, 1, 1, 0], bool)) == slice(3, 6)
    assert _longest_run(np.zeros(3, bool)) == slice(0, 0)
    model = load_body_model("anny24")
    cases = graph_cases(model, [0], persons=2, frames=30, cameras=1, scene="tiny",
                        min_frames=10)
    assert cases
    for c in cases:
        F = c.joints.shape[0]
        assert F >= 10 and c.joints_in.shape == (F, 24, 3) and len(c.points) == F
        assert np.isfinite(c.joints_in).all()
        # the graph's output is an estimate, not the truth, but close to it
        err = np.linalg.norm(c.joints_in - c.joints, axis=-1).mean()
        assert 1e-4 < err < 0.3
