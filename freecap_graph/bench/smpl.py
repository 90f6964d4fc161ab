"""SMPL solver benchmark: held-out procedural motions and simulated sessions.

    freecap bench smpl [--seeds 1000-1002] [--kinds walk run ...] [--duration-s 8]
                       [--rate-hz 10] [--noise-mm 30] [--noise-corr 0] [--regressor auto]
                       [--no-sim] [--sim-seeds 0] [--sim-persons 6] [--sim-frames 100]
                       [--graph [--graph-cameras 2]] [--json OUT.json]
    (or ``python -m freecap_graph.bench.smpl smpl ...`` until ``freecap bench`` lists it)

Inputs are ground-truth SMPL-24 joints plus Gaussian noise of ``noise_sigma_mm`` per axis
(independent per frame for ``noise_corr = 0``, else AR(1) with that coefficient per frame).

- ``procedural``: one clip per (kind, seed) of ``freecap_graph.body.procedural`` with a random
  shape ``beta ~ N(0, I)`` (clipped to +-2.5), heading and position 3-15 m from the LiDAR.
  Seeds default to 1000-1002. The regressor was trained on seeds 0-11 (validated on
  500-501), the pose prior fitted on seeds 0-11 and the fit's sigmas chosen on seed 3, so
  these clips are held out -- but they come from the same generator (same motion family),
  which flatters every learned part; the simulator's people use the same generator too.
  No LiDAR is simulated here: the fit is joints-only and SUCD is measured against points
  sampled on the sensor-facing part of the true mesh (evaluation only).
- ``sim`` (if the simulator is importable): the people of ``simulate(humanm3_like)``
  sessions (``humanm3_like`` starts with a group of 3 people waving in sync; the others draw
  their motion kinds at random) with their ray-cast LiDAR points, segmented with the
  simulator's true point labels; fitted with the points (``sim``) and without
  (``sim_joints_only``); SUCD against the ray-cast points.

Metrics (``freecap_graph.evaluation.metrics``, FreeCap/LiveHPS definitions) are pooled over
all frames (frame-weighted means over sequences): ``j_err_ps_mm``, ``v_err_ps_mm``,
``j_err_pst_mm``, ``v_err_pst_mm``, ``ang_err_deg`` (all 24 joints), ``accel_err`` (m/s^2,
divided by dt^2), ``sucd_mm`` (points to the predicted mesh triangles, on every
``sucd_stride``-th frame). Speed: ``regress_fps`` = frames / initial-guess time,
``refine_fps`` = frames / refinement time, ``total_fps`` = frames / both, on one thread
(wall clock; ``*_fps_cpu`` from process CPU time, steadier on a shared machine). Run it
with ``OPENBLAS_NUM_THREADS=1`` for single-thread numpy figures (recorded in ``settings``).
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.body.solver import (
    SmplSolverParams,
    load_smpl_solver_params,
    resolve_regressor,
    set_regressor_threads,
    solve_smpl,
)
from freecap_graph.evaluation import metrics as M

logger = logging.getLogger(__name__)

METRIC_KEYS = ("j_err_ps_mm", "v_err_ps_mm", "j_err_pst_mm", "v_err_pst_mm", "ang_err_deg",
               "accel_err", "sucd_mm")
_R_YUP_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_SENSOR_W = np.array([0.0, 0.0, 1.8])


@dataclass(frozen=True)
class Case:
    """One person's ground truth and inputs.

    Attributes:
        name: label.
        theta, beta, trans: true SMPL parameters (world).
        joints: (F, 24, 3) true joints.
        joints_in: (F, 24, 3) noisy input joints.
        points: per-frame (N_f, 3) LiDAR points (used by the fit), or None.
        eval_points: per-frame points for SUCD.
        rate_hz: frame rate.
    """

    name: str
    theta: np.ndarray
    beta: np.ndarray
    trans: np.ndarray
    joints: np.ndarray
    joints_in: np.ndarray
    points: list | None
    eval_points: list
    rate_hz: float


def _noise(rng: np.random.Generator, shape: tuple, sigma_m: float, corr: float) -> np.ndarray:
    e = rng.normal(size=shape)
    if corr > 0:
        k = np.sqrt(1 - corr ** 2)
        for t in range(1, shape[0]):
            e[t] = corr * e[t - 1] + k * e[t]
    return sigma_m * e


def _visible_points(model, verts: np.ndarray, rng: np.random.Generator, num: int,
                    noise_m: float = 0.01) -> list[np.ndarray]:
    """Points on the sensor-facing part of each frame's mesh (vertices + noise)."""
    from freecap_graph.body.fit_surface import vertex_normals

    out = []
    for v in verts:
        n = vertex_normals(v, model.faces)
        d = _SENSOR_W - v
        cosi = np.sum(n * d, axis=-1) / np.linalg.norm(d, axis=-1)
        cand = np.flatnonzero(cosi > 0.2)
        pick = rng.choice(cand, min(num, len(cand)), replace=False)
        out.append(v[pick] + rng.normal(scale=noise_m, size=(len(pick), 3)))
    return out


def procedural_cases(model, kinds: Sequence[str], seeds: Sequence[int], duration_s: float,
                     rate_hz: float, noise_sigma_mm: float, noise_corr: float
                     ) -> list[Case]:
    """Held-out procedural clips placed in the world (see module docs)."""
    from freecap_graph.body.procedural import PROCEDURAL_KINDS, procedural_motion

    # Clips are made at a multiple of the rate near 30 fps and subsampled (the procedural
    # root path is smoother that way, as in the simulator, which samples 30 fps motions).
    step = max(1, round(30.0 / rate_hz))
    cases = []
    for seed in seeds:
        for kind in kinds:
            rng = np.random.default_rng([int(seed), 7919, PROCEDURAL_KINDS.index(kind)])
            beta = np.clip(rng.normal(size=10), -2.5, 2.5)
            m = procedural_motion(kind, duration_s, rate_hz * step, seed,
                                  float(rng.uniform(0.8, 1.2)), model=model, beta=beta)
            m = dataclasses.replace(m, theta=m.theta[::step], trans=m.trans[::step],
                                    fps=rate_hz)
            R_place = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix() \
                @ _R_YUP_TO_ZUP
            dist, az = rng.uniform(3.0, 15.0), rng.uniform(-np.pi, np.pi)
            j0 = model.rest_joints(beta)[0]
            pelvis_c = m.trans + j0
            target = np.array([dist * np.cos(az), dist * np.sin(az), 0.0])
            offset = target - R_place @ np.array([pelvis_c[0, 0], 0.0, pelvis_c[0, 2]])
            theta = m.theta.copy()
            theta[:, 0] = (Rotation.from_matrix(R_place)
                           * Rotation.from_rotvec(m.theta[:, 0])).as_rotvec()
            trans = pelvis_c @ R_place.T + offset - j0
            out = model.forward(theta, beta, trans, return_vertices=True)
            noisy = out.joints + _noise(rng, out.joints.shape, noise_sigma_mm / 1000, noise_corr)
            cases.append(Case(f"{kind}_s{seed}", theta, beta, trans, out.joints, noisy, None,
                              _visible_points(model, out.vertices, rng, 150), rate_hz))
    return cases


def _person_points(scans, gt, p: int, frames) -> list[np.ndarray]:
    """Per frame of ``frames``, the (N_f, 3) ray-cast points of true person index ``p``."""
    out = []
    for f in frames:
        sl = slice(int(scans.offsets[f]), int(scans.offsets[f + 1]))
        mine = gt.point_person_ids[sl] == gt.person_ids[p]
        out.append(scans.points_w[sl][mine].astype(np.float64))
    return out


def sim_cases(model, seeds: Sequence[int], persons: int, frames: int, noise_sigma_mm: float,
              noise_corr: float, scene: str = "humanm3_like") -> list[Case]:
    """People of simulated sessions: GT joints + noise, ray-cast points as LiDAR input."""
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    cases = []
    for seed in seeds:
        sp = load_scene_params(scene).with_overrides(persons=persons, frames=frames, cameras=1)
        s = simulate(sp, int(seed), model=model)
        gt, scans = s.ground_truth, s.scans
        rng = np.random.default_rng([int(seed), 104729])
        for p in range(len(gt.person_ids)):
            sm = gt.smpl[p]
            ref = model.forward(sm.theta, sm.beta, sm.trans, return_vertices=False).joints
            err = np.nanmax(np.abs(ref - gt.joints_w[p]))
            if not err < 1e-6:
                logger.warning("sim seed %d person %d: GT SMPL and GT joints differ by %.3g m",
                               seed, p, err)
            pts = _person_points(scans, gt, p, range(scans.num_frames))
            joints = gt.joints_w[p]
            noisy = joints + _noise(rng, joints.shape, noise_sigma_mm / 1000, noise_corr)
            cases.append(Case(f"sim_s{seed}_p{p}", sm.theta, sm.beta, sm.trans, joints, noisy,
                              pts, pts, s.lidar_rate_hz))
    return cases


def _longest_run(ok: np.ndarray) -> slice:
    """The longest run of True in a (F,) bool array (empty slice if none)."""
    best, start = (0, 0), None
    for f, v in enumerate(np.append(ok, False)):
        if v and start is None:
            start = f
        elif not v and start is not None:
            if f - start > best[1] - best[0]:
                best = (start, f)
            start = None
    return slice(*best)


def graph_cases(model, seeds: Sequence[int], persons: int, frames: int, cameras: int,
                scene: str = "humanm3_like", min_frames: int = 20) -> list[Case]:
    """People of simulated sessions with the offline factor graph's joints as input.

    Each session (stand-in front-ends, ``cameras`` moving cameras) goes through PCM and the
    offline graph (``pipeline.stages.run_pipeline``, SMPL stage off); every LiDAR track of
    a true person gives one case: its longest run of frames with finite joints (at least
    ``min_frames``), with the true SMPL parameters and ray-cast points of those frames.
    """
    from freecap_graph.pipeline.stages import PipelineParams, run_pipeline
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    cases = []
    for seed in seeds:
        sp = load_scene_params(scene).with_overrides(persons=persons, frames=frames,
                                                     cameras=cameras)
        s = simulate(sp, int(seed), model=model)
        gt, scans = s.ground_truth, s.scans
        res = run_pipeline(s, "offline", dataclasses.replace(PipelineParams(), run_smpl=False))
        pid_index = {int(p): i for i, p in enumerate(gt.person_ids)}
        for i, tid in enumerate(res.joints.track_ids):
            pid = int(gt.lidar_track_person[i]) if i < len(gt.lidar_track_person) else -1
            if pid not in pid_index:
                continue
            p = pid_index[pid]
            est = res.joints.joints_w[i]
            run = _longest_run(np.isfinite(est).all((-1, -2))
                               & np.isfinite(gt.joints_w[p]).all((-1, -2)))
            if run.stop - run.start < min_frames:
                continue
            sm = gt.smpl[p]
            pts = _person_points(scans, gt, p, range(run.start, run.stop))
            cases.append(Case(f"graph_s{seed}_t{int(tid)}", sm.theta[run], sm.beta,
                              sm.trans[run], gt.joints_w[p, run], est[run], pts, pts,
                              s.lidar_rate_hz))
    return cases


@dataclass
class _Pool:
    """Frame-weighted sums of the metrics and timings."""

    sums: dict = dataclasses.field(default_factory=lambda: {k: 0.0 for k in METRIC_KEYS})
    counts: dict = dataclasses.field(default_factory=lambda: {k: 0 for k in METRIC_KEYS})
    frames: int = 0
    regress_s: float = 0.0
    refine_s: float = 0.0
    regress_cpu_s: float = 0.0
    refine_cpu_s: float = 0.0
    iterations: int = 0
    cases: int = 0
    input_j_err_ps_mm: float = 0.0

    def add(self, key: str, value: float, weight: int) -> None:
        if np.isfinite(value):
            self.sums[key] += value * weight
            self.counts[key] += weight

    def summary(self) -> dict:
        out: dict[str, Any] = {k: (self.sums[k] / self.counts[k] if self.counts[k] else None)
                               for k in METRIC_KEYS}
        out["regress_fps"] = self.frames / self.regress_s if self.regress_s > 0 else None
        out["refine_fps"] = self.frames / self.refine_s if self.refine_s > 0 else None
        tot = self.regress_s + self.refine_s
        out["total_fps"] = self.frames / tot if tot > 0 else None
        for k in ("regress", "refine"):
            cpu = getattr(self, f"{k}_cpu_s")
            out[f"{k}_fps_cpu"] = self.frames / cpu if cpu > 0 else None
        tot = self.regress_cpu_s + self.refine_cpu_s
        out["total_fps_cpu"] = self.frames / tot if tot > 0 else None
        out["frames"] = self.frames
        out["sequences"] = self.cases
        out["mean_iterations"] = self.iterations / max(self.cases, 1)
        out["input_j_err_ps_mm"] = self.input_j_err_ps_mm / max(self.frames, 1)
        return out


def evaluate_case(case: Case, model, params: SmplSolverParams, regressor: Any, pool: _Pool,
                  use_points: bool, sucd_stride: int) -> None:
    fit = solve_smpl(case.joints_in, case.points if use_points else None, model=model,
                     params=params, regressor=regressor, rate_hz=case.rate_hz)
    F = case.joints.shape[0]
    pool.frames += F
    pool.cases += 1
    pool.regress_s += fit.regress_time_s
    pool.refine_s += fit.refine_time_s
    pool.regress_cpu_s += fit.regress_cpu_s
    pool.refine_cpu_s += fit.refine_cpu_s
    pool.iterations += fit.iterations
    pool.input_j_err_ps_mm += 1000 * M.j_err_ps_m(case.joints_in, case.joints) * F
    gt = model.forward(case.theta, case.beta, case.trans, return_vertices=True)
    pv = fit.vertices
    pool.add("j_err_ps_mm", 1000 * M.j_err_ps_m(fit.joints, case.joints), F)
    pool.add("j_err_pst_mm", 1000 * M.j_err_pst_m(fit.joints, case.joints), F)
    pool.add("v_err_ps_mm", 1000 * M.v_err_ps_m(pv, gt.vertices, fit.joints[:, 0],
                                                case.joints[:, 0]), F)
    pool.add("v_err_pst_mm", 1000 * M.v_err_pst_m(pv, gt.vertices), F)
    pool.add("ang_err_deg", M.ang_err_deg(fit.theta, case.theta, model.parents), F)
    if F >= 3:
        pool.add("accel_err", M.accel_err_m_s2(fit.joints, case.joints, 1.0 / case.rate_hz),
                 F - 2)
    for f in range(0, F, sucd_stride):
        pts = case.eval_points[f]
        if pts is not None and len(pts):
            pool.add("sucd_mm", 1000 * M.sucd_m(pts, pv[f], model.faces), 1)


def _summaries_with_and_without_points(cases: Sequence[Case], model,
                                       params: SmplSolverParams, regressor: Any,
                                       sucd_stride: int,
                                       progress: Callable[[str], None] | None,
                                       ) -> tuple[dict, dict]:
    """Each case solved with its points and with joints only: the two pools' summaries."""
    with_pts, no_pts = _Pool(), _Pool()
    for case in cases:
        evaluate_case(case, model, params, regressor, with_pts, True, sucd_stride)
        evaluate_case(case, model, params, regressor, no_pts, False, sucd_stride)
        if progress:
            progress(case.name)
    return with_pts.summary(), no_pts.summary()


def run_smpl_benchmark(kinds: Sequence[str] | None = None, seeds: Sequence[int] = (1000, 1001, 1002),
                       duration_s: float = 8.0, rate_hz: float = 10.0,
                       noise_sigma_mm: float = 30.0, noise_corr: float = 0.0,
                       regressor: Any = "auto", params: SmplSolverParams | None = None,
                       sim: bool = True, sim_seeds: Sequence[int] = (0,), sim_persons: int = 6,
                       sim_frames: int = 100, sucd_stride: int = 5, model=None,
                       threads: int = 1, progress: Callable[[str], None] | None = None,
                       graph: bool = False, graph_cameras: int = 2) -> dict:
    """Run the benchmark (module docs) and return its figures.

    Returns:
        dict: the metric keys of the procedural set at the top level (``j_err_ps_mm``,
        ``v_err_ps_mm``, ``j_err_pst_mm``, ``v_err_pst_mm``, ``ang_err_deg``, ``accel_err``,
        ``sucd_mm``, ``regress_fps``, ``refine_fps``, plus ``total_fps``, ``frames``...),
        ``procedural`` (the same), ``sim`` and ``sim_joints_only`` (None when the simulator
        is unavailable or ``sim`` is False), ``init`` (``regressor`` or ``tpose``) and
        ``settings``.
    """
    from freecap_graph.body.model import load_body_model
    from freecap_graph.body.procedural import PROCEDURAL_KINDS

    model = model if model is not None else load_body_model("anny24")
    params = params or load_smpl_solver_params()
    kinds = tuple(kinds or PROCEDURAL_KINDS)
    reg = resolve_regressor(regressor, params.regressor, model)  # loaded once, not timed
    if reg is not None:
        set_regressor_threads(threads)
    settings = {"kinds": list(kinds), "seeds": list(seeds), "duration_s": duration_s,
                "rate_hz": rate_hz, "noise_sigma_mm_per_axis": noise_sigma_mm,
                "noise_corr": noise_corr, "threads": threads, "sucd_stride": sucd_stride,
                "init": "regressor" if reg is not None else "tpose",
                "blas_threads_env": os.environ.get("OPENBLAS_NUM_THREADS"),
                "checkpoint": getattr(reg, "meta", {}).get("training", {}).get("command")
                if reg is not None else None}
    proc = _Pool()
    for case in procedural_cases(model, kinds, seeds, duration_s, rate_hz, noise_sigma_mm,
                                 noise_corr):
        evaluate_case(case, model, params, reg, proc, False, sucd_stride)
        if progress:
            progress(case.name)
    result: dict[str, Any] = dict(proc.summary())
    result["procedural"] = proc.summary()
    result["sim"] = result["sim_joints_only"] = None
    if sim:
        try:
            cases = sim_cases(model, sim_seeds, sim_persons, sim_frames, noise_sigma_mm,
                              noise_corr)
        except ImportError as e:  # the simulator is optional here
            logger.warning("simulator unavailable (%s): sim benchmark skipped", e)
            cases = []
        if cases:
            result["sim"], result["sim_joints_only"] = _summaries_with_and_without_points(
                cases, model, params, reg, sucd_stride, progress)
            settings.update(sim_seeds=list(sim_seeds), sim_persons=sim_persons,
                            sim_frames=sim_frames)
    result["graph"] = result["graph_joints_only"] = None
    if graph:
        cases = graph_cases(model, sim_seeds, sim_persons, sim_frames, graph_cameras)
        if cases:
            result["graph"], result["graph_joints_only"] = _summaries_with_and_without_points(
                cases, model, params, reg, sucd_stride, progress)
        settings.update(graph_cameras=graph_cameras, sim_seeds=list(sim_seeds),
                        sim_persons=sim_persons, sim_frames=sim_frames)
    result["init"] = settings["init"]
    result["settings"] = settings
    return result


# --- CLI --------------------------------------------------------------------------------

def register_bench_smpl(bench_subparsers) -> None:
    """Add ``bench smpl`` to ``freecap bench``'s sub-parsers."""
    p = bench_subparsers.add_parser("smpl", help="SMPL solver: held-out procedural motions "
                                                 "and simulated people, GT joints + noise")
    p.add_argument("--seeds", default="1000-1002", help="procedural seeds, e.g. 1000-1002")
    p.add_argument("--kinds", nargs="+", help="procedural kinds (default all)")
    p.add_argument("--duration-s", type=float, default=8.0)
    p.add_argument("--rate-hz", type=float, default=10.0)
    p.add_argument("--noise-mm", type=float, default=30.0, help="joint noise sigma per axis")
    p.add_argument("--noise-corr", type=float, default=0.0, help="AR(1) coefficient per frame")
    p.add_argument("--regressor", default="auto", help="auto | none | checkpoint path")
    p.add_argument("--params", help="solver YAML (default configs/smpl/default.yaml)")
    p.add_argument("--no-sim", action="store_true", help="skip the simulated sessions")
    p.add_argument("--sim-seeds", default="0")
    p.add_argument("--sim-persons", type=int, default=6,
                   help="people per session (humanm3_like: the first 3 wave in sync)")
    p.add_argument("--sim-frames", type=int, default=100)
    p.add_argument("--graph", action="store_true",
                   help="also fit the offline factor graph's output on the sim sessions")
    p.add_argument("--graph-cameras", type=int, default=2)
    p.add_argument("--json", help="write the results here")
    p.set_defaults(func=run_bench_smpl_cmd)


def run_bench_smpl_cmd(args) -> int:

    from freecap_graph.bench.common import parse_seeds
    from freecap_graph.io.jsonio import write_json

    params = load_smpl_solver_params(args.params) if args.params else load_smpl_solver_params()
    reg = None if args.regressor == "none" else args.regressor
    res = run_smpl_benchmark(args.kinds, parse_seeds(args.seeds), args.duration_s,
                             args.rate_hz, args.noise_mm, args.noise_corr, reg, params,
                             not args.no_sim, parse_seeds(args.sim_seeds), args.sim_persons,
                             args.sim_frames, progress=lambda name: logger.info("done %s", name),
                             graph=args.graph, graph_cameras=args.graph_cameras)
    print(format_table(res))
    if args.json:
        write_json(args.json, res)
        logger.info("wrote %s", args.json)
    return 0


def format_table(res: dict) -> str:
    """The benchmark figures as a plain-text table."""
    cols = METRIC_KEYS + ("regress_fps", "refine_fps", "total_fps", "total_fps_cpu",
                          "input_j_err_ps_mm")
    lines = [f"init: {res['init']}", "set               " + " ".join(f"{c:>12s}" for c in cols)]
    for name in ("procedural", "sim", "sim_joints_only", "graph", "graph_joints_only"):
        r = res.get(name)
        if r is None:
            continue
        vals = " ".join(f"{r[c]:12.2f}" if r.get(c) is not None else f"{'-':>12s}"
                        for c in cols)
        lines.append(f"{name:17s} {vals}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m freecap_graph.bench.smpl smpl ...`` (the same as ``freecap bench smpl``)."""
    import argparse

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    parser = argparse.ArgumentParser(prog="python -m freecap_graph.bench.smpl")
    sub = parser.add_subparsers(dest="bench_command", required=True)
    register_bench_smpl(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
