"""End to end: simulate a tiny session, run the pipeline offline and online through the CLI,
and check every output file (keys, shapes, TUM parse, report) and the error paths."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from freecap_graph.io.session import write_session
from freecap_graph.pipeline.outputs import read_tum


@pytest.fixture(scope="module")
def tiny_session(tmp_path_factory):
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    d = tmp_path_factory.mktemp("s") / "tiny"
    session = simulate(load_scene_params("tiny").with_overrides(frames=20), 0)
    write_session(session, d)
    return d, session


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "freecap_graph.cli.main", "-q", *args],
                          capture_output=True, text=True)


@pytest.mark.parametrize("mode", ["offline", "online"])
def test_run_writes_every_output(tiny_session, tmp_path, mode):
    d, session = tiny_session
    out = tmp_path / mode
    r = _cli("run", str(d), "--mode", mode, "--out", str(out))
    assert r.returncode == 0, r.stderr
    manifest = json.loads((out / "result.json").read_text())
    assert manifest["mode"] == mode
    for rel in manifest["files"]:
        assert (out / rel).is_file(), rel
    K = len(session.lidar_people.timestamps_s)
    n_people = 0
    for tid in session.lidar_people.track_ids:
        z = np.load(out / f"people/track_{int(tid)}/joints.npz")
        assert z["joints_w"].shape == (K, 24, 3)
        assert z["valid"].dtype == bool and z["valid"].shape == (K,)
        if mode == "online":
            assert z["joints_newest_w"].shape == (K, 24, 3)
        amass = out / f"people/track_{int(tid)}/amass.npz"
        if amass.exists():
            a = np.load(amass)
            T = a["poses"].shape[0]
            assert a["poses"].shape == (T, 72) and a["trans"].shape == (T, 3)
            assert a["betas"].shape == (10,) and float(a["mocap_framerate"]) == 10.0
            assert str(a["gender"]) == "neutral" and str(a["model"]) == "anny24"
            n_people += 1
    assert n_people >= 1
    for cam in session.cameras:
        tum = out / f"cameras/{cam.camera_id}.tum"
        assert tum.is_file()
        if tum.stat().st_size:
            t, T = read_tum(tum)
            assert np.all(np.diff(t) > 0)
            np.testing.assert_allclose(np.linalg.det(T[:, :3, :3]), 1.0, atol=1e-6)
    rep = json.loads((out / "report.json").read_text())
    assert rep["metrics"]["joints"]["mpjpe_ps_mm"] > 0
    assert "| mpjpe_ps_mm |" in (out / "report.md").read_text()
    assoc = json.loads((out / "associations.json").read_text())
    assert set(assoc) == {c.camera_id for c in session.cameras}


def test_eval_matches_run_report(tiny_session, tmp_path):
    d, _ = tiny_session
    out = tmp_path / "r"
    assert _cli("run", str(d), "--out", str(out)).returncode == 0
    r = _cli("eval", str(out), "--gt", str(d), "--json", str(tmp_path / "m.json"))
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "m.json").read_text())
    rep = json.loads((out / "report.json").read_text())
    assert m["joints"]["mpjpe_ps_mm"] == pytest.approx(rep["metrics"]["joints"]["mpjpe_ps_mm"], rel=1e-9)
    assert set(m["camera_ate"]) <= {"cam0", "cam1"}


def test_malformed_config_exits_2_naming_file_and_field(tiny_session, tmp_path):
    d, _ = tiny_session
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("graph:\n  reprojection:\n    sigma_px: fast\n")
    r = _cli("run", str(d), "--config", str(cfg), "--out", str(tmp_path / "x"))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert "bad.yaml" in r.stderr and "graph.reprojection.sigma_px" in r.stderr
    assert not (tmp_path / "x" / "result.json").exists()


def test_unknown_config_section(tiny_session, tmp_path):
    d, _ = tiny_session
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("grpah: {}\n")
    r = _cli("run", str(d), "--config", str(cfg), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "grpah" in r.stderr


def test_uncertainty_output(tiny_session, tmp_path):
    d, session = tiny_session
    out = tmp_path / "u"
    r = _cli("run", str(d), "--uncertainty", "--out", str(out))
    assert r.returncode == 0, r.stderr
    u = np.load(out / "uncertainty.npz")
    K = len(session.lidar_people.timestamps_s)
    assert u["joint_sigma_m"].shape == (len(session.lidar_people.track_ids), K, 24)
    s = u["joint_sigma_m"]
    assert np.nanmin(s) > 0.001 and np.nanmax(s) < 1.0  # between 1 mm and 1 m
    z = np.load(out / f"people/track_{int(session.lidar_people.track_ids[0])}/joints.npz")
    assert "joint_sigma_m" in z.files


def _joints(out, session):
    return np.stack([np.load(out / f"people/track_{int(t)}/joints.npz")["joints_w"]
                     for t in session.lidar_people.track_ids])


def test_long_session_is_solved_in_chunks_in_process_or_on_dask(tiny_session, tmp_path):
    # a 2 s session with 1 s chunks stands in for a long one: the same code path
    d, session = tiny_session
    cfg = tmp_path / "chunks.yaml"
    cfg.write_text("run_smpl: false\nchunking: {chunk_s: 1.0, overlap_s: 0.4}\n")
    outs = {}
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}"
        r = _cli("run", str(d), "--config", str(cfg), "--workers", workers, "--out", str(out))
        assert r.returncode == 0, r.stderr
        stats = json.loads((out / "report.json").read_text())["graph_stats"]
        assert stats["chunks"] == 3 and len(stats["per_chunk"]) == 3  # 20 states, 10 a chunk
        outs[workers] = _joints(out, session)
    assert np.isfinite(outs["1"]).any()
    np.testing.assert_allclose(outs["2"], outs["1"], atol=1e-9, equal_nan=True)
    # the default config solves this short session whole
    whole = tmp_path / "whole"
    assert _cli("run", str(d), "--out", str(whole)).returncode == 0
    assert "chunks" not in json.loads((whole / "report.json").read_text())["graph_stats"]
    # marginals need one solve: a chunked session with --uncertainty is a clear error
    r = _cli("run", str(d), "--config", str(cfg), "--uncertainty", "--out", str(tmp_path / "u"))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "chunking" in r.stderr


@pytest.mark.parametrize("text, field", [("chunking: {chunk_s: 1.0, overlap_s: 0.6}\n", "chunking"),
                                         ("chunking: {chunk_m: 1.0}\n", "chunk_m")])
def test_bad_chunking_config(tiny_session, tmp_path, text, field):
    d, _ = tiny_session
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text)
    r = _cli("run", str(d), "--config", str(cfg), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "Traceback" not in r.stderr and field in r.stderr, r.stderr


def test_chunking_false_is_one_solve(tmp_path):
    from freecap_graph.pipeline.config import load_pipeline_params

    cfg = tmp_path / "c.yaml"
    cfg.write_text("chunking: false\n")
    assert load_pipeline_params(cfg).chunking is None
    assert load_pipeline_params(None).chunking.chunk_s == 60.0


def test_learned_frontend_runs_from_raw_scans(tiny_session, tmp_path):
    d, session = tiny_session
    out = tmp_path / "learned"
    r = _cli("run", str(d), "--frontend", "learned", "--out", str(out))
    assert r.returncode == 0, r.stderr
    manifest = json.loads((out / "result.json").read_text())
    tracks = [p for p in (out / "people").iterdir() if p.name.startswith("track_")]
    assert tracks
    rep = json.loads((out / "report.json").read_text())
    # re-derived track -> person ground truth makes the learned tracks scoreable
    assert 0 < rep["metrics"]["joints"]["mpjpe_ps_mm"] < 300
    assert manifest["mode"] == "offline"


def test_learned_frontend_without_scans_is_a_clear_error(tiny_session, tmp_path):
    import shutil

    d, _ = tiny_session
    bare = tmp_path / "bare"
    shutil.copytree(d, bare)
    import yaml
    meta = yaml.safe_load((bare / "session.yaml").read_text())
    meta["lidar"].pop("scans", None)
    (bare / "session.yaml").write_text(yaml.safe_dump(meta))
    r = _cli("run", str(bare), "--frontend", "learned", "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert "scans" in r.stderr and "Traceback" not in r.stderr


def test_track_person_by_points_majority_vote():
    from freecap_graph.pipeline.frontends import track_person_by_points

    labels = np.array([5, 5, 5, 7, 7, -1, 9])
    truth = np.array([2, 2, 3, -1, -1, 4, 1])
    assert track_person_by_points(labels, truth, np.array([5, 7, 9, 11])).tolist() == [2, -1, 1, -1]


def test_bench_offline_time_gives_the_same_answer_with_one_or_two_workers(tmp_path):
    out = tmp_path / "t.json"
    r = _cli("bench", "offline-time", "--scene", "tiny", "--persons", "2", "--cameras", "2",
             "--frames", "20", "--workers", "1,2", "--json", str(out))
    assert r.returncode == 0, r.stderr
    runs = json.loads(out.read_text())["runs"]
    assert [x["workers"] for x in runs] == [1, 2]
    assert all(x["total_s"] > 0 and x["graph_solve_s"] > 0 for x in runs)
    assert runs[0]["mpjpe_ps_mm"] == runs[1]["mpjpe_ps_mm"] > 0
    assert runs[0]["cam_ate_cm"] == runs[1]["cam_ate_cm"]
    assert "people_graph_s" in runs[1] and "people_graph_s" not in runs[0]
    bad = _cli("bench", "offline-time", "--workers", "0", "--frames", "20", "--scene", "tiny")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "--workers" in bad.stderr
