"""Shared fixtures: four tiny simulated sessions on disk, their eager (in-process) results,
and one loopback LocalCluster of two single-threaded worker processes."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import pytest

SEEDS = (0, 1, 2, 3)


@pytest.fixture(scope="session")
def fast_params():
    """The default pipeline without the SMPL solver (the slowest stage on tiny sessions and
    not what these tests are about)."""
    from freecap_graph.pipeline.config import load_pipeline_params

    return dataclasses.replace(load_pipeline_params(None), run_smpl=False)


@pytest.fixture(scope="session")
def session_dirs(tmp_path_factory) -> list[Path]:
    from freecap_graph.io.session import write_session
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    root = tmp_path_factory.mktemp("sessions")
    params = load_scene_params("tiny")
    dirs = []
    for seed in SEEDS:
        d = root / f"tiny_{seed}"
        write_session(simulate(params, seed), d)
        dirs.append(d)
    return dirs


@pytest.fixture(scope="session")
def eager_results(session_dirs, fast_params, tmp_path_factory) -> dict[str, Path]:
    """Session name -> result folder written by ``eager_session`` (no Dask)."""
    from freecap_graph.distributed.batch import eager_session, plan_jobs

    out = tmp_path_factory.mktemp("eager")
    jobs = plan_jobs(session_dirs, out)
    for job in jobs:
        eager_session(job, "offline", fast_params)
    return {j.name: j.result_dir for j in jobs}


@pytest.fixture(scope="session")
def client():
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address="127.0.0.1:0", scheduler_kwargs={"dashboard": False},
                           silence_logs=logging.CRITICAL)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def assert_same_results(a: Path, b: Path) -> None:
    """Two result folders hold the same results, bit for bit: every array of every .npz,
    every TUM line, the associations, the metrics (not the timings: report.md,
    latency.npz)."""
    ma, mb = (json.loads((d / "result.json").read_text()) for d in (a, b))
    assert ma["files"] == mb["files"]
    for rel in ma["files"]:
        fa, fb = a / rel, b / rel
        if rel == "latency.npz":
            continue  # online: per-frame wall-clock update times
        if rel.endswith(".npz"):
            za, zb = np.load(fa), np.load(fb)
            assert sorted(za.files) == sorted(zb.files), rel
            for k in za.files:
                assert za[k].dtype == zb[k].dtype, (rel, k)
                assert np.array_equal(za[k], zb[k], equal_nan=za[k].dtype.kind == "f"), (rel, k)
        elif rel == "report.json":
            ra, rb = (json.loads(f.read_text()) for f in (fa, fb))
            assert ra.get("metrics") == rb.get("metrics")
            assert ra["session"] == rb["session"] and ra["mode"] == rb["mode"]
        elif rel == "report.md":
            continue  # holds the wall-clock timings
        else:
            assert fa.read_text() == fb.read_text(), rel
