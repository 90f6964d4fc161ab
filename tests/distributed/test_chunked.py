"""Chunked offline solving: the plan covers the grid with the stated overlaps, stitching is
exact when the chunks agree, and on a session that still fits one solve (tiny, 60 frames,
chunks of at most 25 states overlapping by 8) the stitched result is close to the single
full solve, and identical whether the chunks run in this process or on Dask workers.

Measured (tiny seed 0, 60 frames) against the full solve: joints median 12.5 mm, p95
33.7 mm; camera positions median 5.7 / 7.2 cm; MPJPE PS 48.4 vs 46.3 mm. The joints'
difference is almost all the per-chunk bone-length estimate: with bone factors off the
same comparison gives median 0.6 mm, p95 9.7 mm, cameras 1.4 / 1.5 cm.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from freecap_graph.offline.chunked import (
    Chunk,
    ChunkParams,
    chunk_weights,
    plan_chunks,
    slice_problem,
    solve_chunked,
    stitch,
)
from freecap_graph.offline.solve import GraphSolution, solve_offline

CHUNKS = ChunkParams(chunk_s=2.5, overlap_s=0.8)  # 25 and 8 states at 10 Hz


def test_plan_covers_grid_with_requested_overlap():
    t = np.arange(60) / 10.0
    chunks = plan_chunks(t, CHUNKS)
    assert chunks[0].start == 0 and chunks[-1].stop == 60
    assert len(chunks) == 4
    for a, b in itertools.pairwise(chunks):
        assert a.stop - b.start == 8
    assert all(c.size <= 25 for c in chunks)
    assert plan_chunks(t[:25], CHUNKS) == (Chunk(0, 25),)
    assert plan_chunks(np.zeros(0), CHUNKS) == ()
    # 10 min at 10 Hz in 30 s chunks: 24 chunks of equal length (to a state), 5 s overlaps
    long = plan_chunks(np.arange(6000) / 10.0, ChunkParams(30.0, 5.0))
    sizes = [c.size for c in long]
    assert len(long) == 24 and max(sizes) <= 300 and max(sizes) - min(sizes) <= 1
    assert {a.stop - b.start for a, b in itertools.pairwise(long)} == {50}
    assert long[0].start == 0 and long[-1].stop == 6000


@pytest.mark.parametrize("chunk_s, overlap_s", [(2.0, 1.0), (0.0, 0.0), (2.0, -0.1)])
def test_bad_chunk_params_raise(chunk_s, overlap_s):
    with pytest.raises(ValueError):
        ChunkParams(chunk_s, overlap_s)


def test_weights_partition_unity_and_drop_chunk_edges():
    chunks = plan_chunks(np.arange(60) / 10.0, CHUNKS)
    w = chunk_weights(chunks, 60)
    assert np.allclose(w.sum(0), 1.0)
    for i, (a, b) in enumerate(itertools.pairwise(chunks)):
        ov = slice(b.start, a.stop)
        assert np.all(w[i + 1, ov][:2] == 0) and np.all(w[i, ov][-2:] == 0)  # outer quarters
        assert np.all(np.diff(w[i + 1, ov]) >= 0)
    assert np.all((w > 0).sum(0) <= 2)


def _random_solution(rng, K, P=2, C=2) -> GraphSolution:
    from scipy.spatial.transform import Rotation

    joints = rng.normal(size=(P, K, 24, 3))
    joints[1, :5] = np.nan  # a person who appears late
    cams, valid = [], []
    for _ in range(C):
        T = np.tile(np.eye(4), (K, 1, 1))
        T[:, :3, :3] = Rotation.from_rotvec(rng.normal(scale=0.5, size=(K, 3))).as_matrix()
        T[:, :3, 3] = rng.normal(size=(K, 3))
        cams.append(T)
        valid.append(rng.uniform(size=K) > 0.1)
    return GraphSolution.on_grid(np.arange(K) / 10.0, np.arange(P), ("c0", "c1"), joints, cams,
                                 valid)


def _cut(sol: GraphSolution, ch: Chunk) -> GraphSolution:
    s = slice(ch.start, ch.stop)
    J = sol.joints
    return GraphSolution.on_grid(J.timestamps_s[s], J.track_ids, sol.camera_ids,
                                 J.joints_w[:, s], [c.wTc[s] for c in sol.cameras],
                                 [c.valid[s] for c in sol.cameras])


def test_stitch_is_exact_when_chunks_agree():
    from tests.factors.synthetic import make_scene

    problem = make_scene(frames=60).problem
    full = _random_solution(np.random.default_rng(0), problem.num_states)
    chunks = plan_chunks(problem.timestamps_s, CHUNKS)
    out = stitch(problem, chunks, [_cut(full, c) for c in chunks])
    np.testing.assert_allclose(out.joints.joints_w, full.joints.joints_w, rtol=0, atol=1e-12)
    for c in range(2):
        assert np.array_equal(out.cameras[c].valid, full.cameras[c].valid)
        v = full.cameras[c].valid
        np.testing.assert_allclose(out.cameras[c].wTc[v], full.cameras[c].wTc[v], atol=1e-9)


def test_stitch_blends_poses_along_the_geodesic():
    from scipy.spatial.transform import Rotation

    from tests.factors.synthetic import make_scene

    problem = make_scene(frames=60).problem
    rng = np.random.default_rng(1)
    chunks = plan_chunks(problem.timestamps_s, CHUNKS)
    a = _random_solution(rng, problem.num_states)
    a = dataclasses.replace(a, cameras=tuple(dataclasses.replace(c, valid=np.ones(60, bool))
                                             for c in a.cameras))
    # the second estimate: every pose turned by 0.2 rad about z and moved 1 m along x
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_rotvec([0, 0, 0.2]).as_matrix()
    turn[0, 3] = 1.0
    b = dataclasses.replace(a, cameras=tuple(dataclasses.replace(c, wTc=c.wTc @ turn)
                                             for c in a.cameras))
    pieces = [_cut(a if i % 2 == 0 else b, ch) for i, ch in enumerate(chunks)]
    out = stitch(problem, chunks, pieces)
    w = chunk_weights(chunks, 60)
    k = chunks[1].start + 3  # inside the first overlap, crossfaded
    wb = w[1, k]
    assert 0 < wb < 1
    rel = np.linalg.inv(a.cameras[0].wTc[k]) @ out.cameras[0].wTc[k]
    np.testing.assert_allclose(Rotation.from_matrix(rel[:3, :3]).as_rotvec(), [0, 0, 0.2 * wb],
                               atol=1e-9)
    t_expect = (1 - wb) * a.cameras[0].wTc[k][:3, 3] + wb * b.cameras[0].wTc[k][:3, 3]
    np.testing.assert_allclose(out.cameras[0].wTc[k][:3, 3], t_expect, atol=1e-9)


@pytest.fixture(scope="module")
def tiny60():
    from freecap_graph.pipeline.config import load_pipeline_params
    from freecap_graph.pipeline.stages import make_problem, run_matching
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    session = simulate(load_scene_params("tiny").with_overrides(frames=60), 0)
    params = load_pipeline_params(None)
    return session, make_problem(session, run_matching(session, params.pcm), params.graph), \
        params.graph


def _differences(full: GraphSolution, other: GraphSolution):
    both = np.isfinite(full.joints.joints_w).all((-1, -2)) & np.isfinite(other.joints.joints_w).all((-1, -2))
    d_mm = 1e3 * np.linalg.norm(full.joints.joints_w - other.joints.joints_w, axis=-1)[both]
    cam_cm = []
    for c in range(len(full.camera_ids)):
        v = full.cameras[c].valid & other.cameras[c].valid
        cam_cm.append(100 * np.median(np.linalg.norm(
            full.cameras[c].wTc[v, :3, 3] - other.cameras[c].wTc[v, :3, 3], axis=-1)))
    return both, d_mm, np.array(cam_cm)


def _mpjpe_mm(session, problem, sol):
    from freecap_graph.core.types import JointEstimates
    from freecap_graph.evaluation.session_eval import evaluate_joints

    r = evaluate_joints(JointEstimates(problem.timestamps_s, problem.track_ids, sol.joints.joints_w),
                        session.ground_truth, 1.0 / session.lidar_rate_hz)
    return r.mpjpe_ps_mm, r.mpjpe_pst_mm


def test_chunked_matches_full_solve(tiny60, client):
    from freecap_graph.distributed.cluster import client_map

    session, problem, gparams = tiny60
    full = solve_offline(problem, gparams)
    local = solve_chunked(problem, gparams, CHUNKS)
    assert local.stats["chunks"] == 4
    # the executor does not change the result
    on_dask = solve_chunked(problem, gparams, CHUNKS, map_fn=client_map(client))
    assert np.array_equal(on_dask.joints.joints_w, local.joints.joints_w, equal_nan=True)
    for c in range(len(problem.cameras)):
        assert np.array_equal(on_dask.cameras[c].wTc, local.cameras[c].wTc)
    # the stitched result is close to the full solve, and as accurate
    both, d_mm, cam_cm = _differences(full, local)
    assert both.sum() >= 0.98 * np.isfinite(full.joints.joints_w).all((-1, -2)).sum()
    assert np.median(d_mm) < 20 and np.percentile(d_mm, 95) < 50
    assert np.all(cam_cm < 10)
    for c in range(len(problem.cameras)):
        assert (full.cameras[c].valid == local.cameras[c].valid).mean() >= 0.95
    ps_full, pst_full = _mpjpe_mm(session, problem, full)
    ps_chunk, pst_chunk = _mpjpe_mm(session, problem, local)
    assert abs(ps_chunk - ps_full) < 5 and abs(pst_chunk - pst_full) < 5


def test_chunked_matches_full_solve_closely_without_bone_factors(tiny60, client):
    """Without the per-chunk bone-length estimate, what is left is the chunking itself."""
    from freecap_graph.distributed.cluster import client_map

    _, problem, gparams = tiny60
    gparams = dataclasses.replace(gparams, bones=dataclasses.replace(gparams.bones,
                                                                     enabled=False))
    full = solve_offline(problem, gparams)
    stitched = solve_chunked(problem, gparams, CHUNKS, map_fn=client_map(client))
    _, d_mm, cam_cm = _differences(full, stitched)
    assert np.median(d_mm) < 2 and np.percentile(d_mm, 95) < 15
    assert np.all(cam_cm < 3)


def test_one_chunk_is_the_full_solve(tiny60):
    _, problem, gparams = tiny60
    sub = slice_problem(problem, Chunk(0, 20))
    full = solve_offline(sub, gparams)
    one = solve_chunked(sub, gparams, ChunkParams(chunk_s=10.0, overlap_s=1.0))
    assert one.stats["chunks"] == 1
    assert np.array_equal(one.joints.joints_w, full.joints.joints_w, equal_nan=True)
