"""The batch on a loopback LocalCluster computes exactly what the eager pipeline does,
resumes an interrupted batch, records failures without stopping, and fails fast (exit 2)
on an unreachable scheduler."""

from __future__ import annotations

import json
import shutil
import socket
import time

import numpy as np
import pytest

from freecap_graph.distributed.batch import (
    BATCH_REPORT,
    load_session,
    plan_jobs,
    result_is_complete,
    run_batch,
    session_graph,
)
from freecap_graph.pipeline.stages import run_pipeline

from .conftest import assert_same_results


def _assert_same_pipeline_result(a, b):
    for f in ("joints", "joints_newest"):
        ja, jb = getattr(a, f), getattr(b, f)
        assert (ja is None) == (jb is None)
        if ja is not None:
            assert np.array_equal(ja.track_ids, jb.track_ids)
            assert np.array_equal(ja.joints_w, jb.joints_w, equal_nan=True)
    for f in ("camera_trajectories", "camera_states"):
        ta, tb = getattr(a, f), getattr(b, f)
        assert ta.keys() == tb.keys()
        for cid in ta:
            assert np.array_equal(ta[cid].wTc, tb[cid].wTc, equal_nan=True)
            assert np.array_equal(ta[cid].valid, tb[cid].valid)
    assert a.associations == b.associations
    assert a.time_offsets_s == b.time_offsets_s


def test_delayed_stage_equals_eager_call(client, session_dirs, fast_params, tmp_path):
    job = plan_jobs(session_dirs[:1], tmp_path)[0]
    graph = session_graph(job, "offline", fast_params)
    distributed = client.compute(graph["run"]).result()
    eager = run_pipeline(load_session(job.session_dir), "offline", fast_params)
    _assert_same_pipeline_result(distributed, eager)
    assert distributed.joints.joints_w.size > 0


def test_batch_equals_eager_bit_for_bit(client, session_dirs, fast_params, eager_results,
                                        tmp_path):
    jobs = plan_jobs(session_dirs, tmp_path)
    done = []
    report = run_batch(client, jobs, "offline", fast_params, report_path=tmp_path / BATCH_REPORT,
                       on_session=lambda o: done.append(o.name))
    assert [o.status for o in report.outcomes] == ["done"] * len(jobs)
    assert sorted(done) == sorted(j.name for j in jobs)
    for job in jobs:
        assert result_is_complete(job.result_dir, "offline")
        assert_same_results(job.result_dir, eager_results[job.name])
    on_disk = json.loads((tmp_path / BATCH_REPORT).read_text())
    assert on_disk["counts"] == {"done": len(jobs), "skipped": 0, "failed": 0}


def test_default_pipeline_with_smpl_and_online_mode_equal_eager(client, session_dirs,
                                                                 tmp_path):
    """Every default stage (the SMPL solver included), offline and online."""
    from freecap_graph.distributed.batch import eager_session
    from freecap_graph.pipeline.config import load_pipeline_params

    params = load_pipeline_params(None)
    assert params.run_smpl
    for mode in ("offline", "online"):
        jobs = plan_jobs(session_dirs[:1], tmp_path / mode / "dask")
        report = run_batch(client, jobs, mode, params)
        assert report.outcomes[0].status == "done", report.outcomes[0]
        eager = plan_jobs(session_dirs[:1], tmp_path / mode / "eager")[0]
        eager_session(eager, mode, params)
        files = json.loads((eager.result_dir / "result.json").read_text())["files"]
        assert any(f.endswith("amass.npz") for f in files)
        assert_same_results(jobs[0].result_dir, eager.result_dir)


def test_resume_skips_complete_redoes_partial_and_records_failures(
        client, session_dirs, fast_params, eager_results, tmp_path):
    out = tmp_path / "out"
    names = [d.name for d in session_dirs]
    # complete result from an earlier run
    shutil.copytree(eager_results[names[0]], out / names[0])
    # interrupted before the manifest (written last): a stale, corrupt file is left too
    shutil.copytree(eager_results[names[1]], out / names[1])
    (out / names[1] / "result.json").unlink()
    (out / names[1] / "associations.json").write_text("{truncated")
    # a manifest that lists a file that is gone is not complete either
    shutil.copytree(eager_results[names[2]], out / names[2])
    min((out / names[2] / "cameras").iterdir()).unlink()
    # names[3]: never started. Plus a broken session that must not stop the batch.
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "session.yaml").write_text("format: freecap-session\nschema_version: 1\n")
    skipped_before = (out / names[0] / "result.json").stat().st_mtime_ns
    assert not result_is_complete(out / names[1]) and not result_is_complete(out / names[2])

    jobs = plan_jobs([*session_dirs, broken], out)
    report = run_batch(client, jobs, "offline", fast_params, report_path=out / BATCH_REPORT)
    status = {o.name: o for o in report.outcomes}
    assert status[names[0]].status == "skipped"
    assert (out / names[0] / "result.json").stat().st_mtime_ns == skipped_before
    for n in names[1:]:
        assert status[n].status == "done", status[n]
        assert_same_results(out / n, eager_results[n])
    assert status["broken"].status == "failed"
    assert status["broken"].stage == "read"
    assert "InputError" in status["broken"].reason and "lidar" in status["broken"].reason
    on_disk = json.loads((out / BATCH_REPORT).read_text())
    assert on_disk["counts"] == {"done": 3, "skipped": 1, "failed": 1}
    assert [s["name"] for s in on_disk["sessions"]] == [*names, "broken"]
    # a second rerun does nothing but skip the complete ones (and retry the broken one)
    again = run_batch(client, jobs, "offline", fast_params)
    assert [o.status for o in again.outcomes] == ["skipped"] * 4 + ["failed"]
    # results of another mode are not taken for this mode's
    assert not result_is_complete(out / names[0], "online")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_scheduler_is_one_line_exit_2(session_dirs, tmp_path, capsys):
    from freecap_graph.cli.main import main

    address = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.perf_counter()
    rc = main(["-q", "batch", str(session_dirs[0]), "--out", str(tmp_path / "out"),
               "--scheduler", address, "--connect-timeout-s", "1"])
    elapsed = time.perf_counter() - t0
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.startswith("freecap batch: error:") and address in err and "--scheduler" in err
    assert elapsed < 10
    assert not (tmp_path / "out").exists()


def test_cli_on_a_given_scheduler_leaves_it_running(client, session_dirs, eager_results,
                                                    tmp_path):
    from freecap_graph.cli.main import main
    from freecap_graph.io.config import CONFIG_DIR

    cfg = tmp_path / "pipeline.yaml"
    cfg.write_text(f"graph: {CONFIG_DIR / 'graph' / 'default.yaml'}\n"
                   f"pcm: {CONFIG_DIR / 'matching' / 'pcm.yaml'}\n"
                   "online: {lag_s: 1.0, camera_delay_frames: 2, camera_backend: pnp,\n"
                   "         person_backend: kalman, workers: 2}\n"
                   "run_smpl: false\n")
    workers_before = set(client.scheduler_info()["workers"])
    out = tmp_path / "out"
    shutil.copytree(eager_results[session_dirs[0].name], out / session_dirs[0].name)
    pattern = str(session_dirs[0].parent / "tiny_[01]")
    rc = main(["-q", "batch", pattern, "--out", str(out), "--scheduler",
               client.scheduler.address, "--config", str(cfg)])
    assert rc == 0
    report = json.loads((out / BATCH_REPORT).read_text())
    assert [(s["name"], s["status"]) for s in report["sessions"]] == \
        [("tiny_0", "skipped"), ("tiny_1", "done")]
    assert_same_results(out / "tiny_1", eager_results["tiny_1"])
    assert client.status == "running"
    assert set(client.scheduler_info()["workers"]) == workers_before


def test_no_session_matched_is_exit_2(tmp_path, capsys):
    from freecap_graph.cli.main import main

    rc = main(["-q", "batch", str(tmp_path / "nothing_*"), "--out", str(tmp_path / "out")])
    assert rc == 2
    assert "matches no folder" in capsys.readouterr().err


def test_plan_rejects_colliding_names(tmp_path):
    from freecap_graph.io.errors import InputError

    (tmp_path / "a" / "s").mkdir(parents=True)
    (tmp_path / "b" / "s").mkdir(parents=True)
    with pytest.raises(InputError, match="collide"):
        plan_jobs([tmp_path / "a" / "s", tmp_path / "b" / "s"], tmp_path / "out")
