"""A result folder is all or nothing: a rerun killed at any point leaves the old result or
the new one, whole; two runs on one --out cannot both write; --out is checked before any
work; files follow the umask; ``read_result`` refuses a folder that mixes two runs; and
``freecap eval`` refuses a --gt that is not the result's session."""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from freecap_graph.cli.main import main
from freecap_graph.core.types import CameraTrajectory, JointEstimates
from freecap_graph.export.result import read_result
from freecap_graph.io.errors import InputError
from freecap_graph.io.session import write_session
from freecap_graph.pipeline.outputs import session_content_hash, write_result
from freecap_graph.pipeline.stages import PipelineResult
from tests.io.test_atomic_folder import lock_held_by_another_process, umask


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    """Two tiny simulated sessions (seeds 0 and 1), 2 s each."""
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    root = tmp_path_factory.mktemp("s")
    params = load_scene_params("tiny").with_overrides(frames=20)
    return [write_session(simulate(params, seed), root / f"tiny{seed}") for seed in (0, 1)]


def _cmd(*args) -> list[str]:
    return [sys.executable, "-m", "freecap_graph.cli.main", "-q", *map(str, args)]


def _snapshot(folder) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _assert_whole(out, mode: str | None = None):
    """``out`` is a result that read_result accepts (every listed file matches its sha256),
    holding its listed files and nothing else."""
    r = read_result(out)
    m = json.loads((out / "result.json").read_text())
    assert set(_snapshot(out)) == {*m["files"], "result.json"}
    if mode is not None:
        assert r.mode == mode
    return m


def _result(track_ids, value: float = 0.0) -> PipelineResult:
    t = np.arange(5) / 10.0
    joints = JointEstimates(t, np.asarray(track_ids, np.int64),
                            np.full((len(track_ids), 5, 24, 3), value))
    cams = {"cam0": CameraTrajectory(t, np.tile(np.eye(4), (5, 1, 1)), np.ones(5, bool))}
    return PipelineResult("offline", joints, None, cams, {}, {"cam0": ()}, {"cam0": 0.0},
                          None, {"total": 0.0}, {})


# --- killed and concurrent runs ------------------------------------------------------------

def test_a_killed_rerun_leaves_the_old_or_the_new_result_whole(sessions, tmp_path):
    d = sessions[0]
    out = tmp_path / "res"
    assert main(["-q", "run", str(d), "--mode", "online", "--out", str(out)]) == 0
    rng = np.random.default_rng(0)
    killed_mid_write = 0
    for trial in range(4):
        before = _snapshot(out)
        p = subprocess.Popen(_cmd("run", d, "--out", out), stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
        if trial % 2 == 0:  # SIGKILL while the new folder is being written
            t_end = time.monotonic() + 60
            while not any(n.startswith(".res.fc-") for n in os.listdir(tmp_path)):
                assert p.poll() is None and time.monotonic() < t_end
                time.sleep(0.001)
            time.sleep(rng.uniform(0.0, 0.02))
        else:  # anywhere in the run
            time.sleep(rng.uniform(0.2, 3.0))
        p.kill()
        p.wait()
        killed_mid_write += any(n.startswith(".res.fc-") for n in os.listdir(tmp_path))
        after = _snapshot(out)
        if after == before:
            _assert_whole(out)
        else:  # the new result, whole (the old one kept beside it)
            _assert_whole(out, "offline")
            _assert_whole(tmp_path / "res.prev")
    assert killed_mid_write >= 1  # the kills did land inside the write
    r = subprocess.run(_cmd("run", d, "--out", out), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    m = _assert_whole(out, "offline")
    assert m["session_sha256"] == session_content_hash(d)
    # the finished run removed what the killed ones left
    assert sorted(n for n in os.listdir(tmp_path) if n.startswith(".")) == [".res.lock"]


def test_a_second_run_on_the_same_out_exits_2_while_the_first_writes(sessions, tmp_path,
                                                                     capsys):
    d = sessions[0]
    out = tmp_path / "res"
    first = subprocess.Popen(_cmd("run", d, "--out", out), stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    lock = tmp_path / ".res.lock"
    t_end = time.monotonic() + 60
    while not (lock.exists() and f":{lock.stat().st_ino} " in open("/proc/locks").read()):
        assert first.poll() is None and time.monotonic() < t_end
        time.sleep(0.005)
    assert main(["-q", "run", str(d), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"another freecap process (pid {first.pid})" in err
    assert first.wait(timeout=120) == 0, first.stderr.read()
    _assert_whole(out, "offline")
    assert not (tmp_path / "res.prev").exists()  # the second run wrote nothing


@pytest.mark.parametrize("command", ["run", "batch", "demo"])
def test_a_locked_out_is_refused_before_any_work(sessions, tmp_path, capsys, command):
    out = tmp_path / "res"
    argv = {"run": ["run", str(sessions[0])], "batch": ["batch", str(sessions[0])],
            "demo": ["demo"]}[command]
    with lock_held_by_another_process(out):
        t0 = time.perf_counter()
        assert main(["-q", *argv, "--out", str(out)]) == 2
        assert time.perf_counter() - t0 < 5.0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "another freecap process" in err
    assert not out.exists()


# --- --out checked first --------------------------------------------------------------------

@pytest.mark.parametrize("case", ["file", "under_file", "proc", "foreign", "prev_file"])
def test_bad_out_is_one_line_before_any_work(tmp_path, capsys, case):
    f = tmp_path / "file.txt"
    f.write_text("x")
    out = {"file": f, "under_file": f / "res", "proc": "/proc/x"}.get(case, tmp_path / "res")
    if case == "foreign":
        out.mkdir()
        (out / "thesis.tex").write_text("do not move")
    if case == "prev_file":
        (tmp_path / "res.prev").write_text("x")
    missing = tmp_path / "no_such_session"  # the session is not even read
    for argv in (["run", str(missing)], ["demo"]):
        assert main(["-q", *argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--out" in err and "no_such_session" not in err
    if case == "foreign":
        assert sorted(p.name for p in out.iterdir()) == ["thesis.tex"]


# --- writing ------------------------------------------------------------------------------

def test_rerun_keeps_prev_and_no_stale_track_and_modes_follow_umask(tmp_path):
    out = tmp_path / "res"
    with umask(0o027):
        write_result(_result([3, 5]), SimpleNamespace(name="s"), out)
        write_result(_result([3]), SimpleNamespace(name="s"), out)
    assert sorted(p.name for p in (out / "people").iterdir()) == ["track_3"]
    assert sorted(p.name for p in (tmp_path / "res.prev" / "people").iterdir()) == \
        ["track_3", "track_5"]
    _assert_whole(out)
    _assert_whole(tmp_path / "res.prev")
    for p in out.rglob("*"):
        want = 0o750 if p.is_dir() else 0o640
        assert stat.S_IMODE(p.stat().st_mode) == want, p


def test_read_result_refuses_a_folder_that_mixes_two_runs(tmp_path):
    a = write_result(_result([3, 5], 0.0), SimpleNamespace(name="s"), tmp_path / "a")
    b = write_result(_result([3, 5], 1.0), SimpleNamespace(name="s"), tmp_path / "b")
    shutil.copy(b / "people/track_3/joints.npz", a / "people/track_3/joints.npz")
    with pytest.raises(InputError, match=r"joints.npz: sha256: differs .* two runs"):
        read_result(a)
    (a / "people/track_3/joints.npz").unlink()
    with pytest.raises(InputError, match="listed in result.json but missing"):
        read_result(a)


# --- eval checks the session --------------------------------------------------------------

def test_eval_refuses_another_sessions_gt_unless_forced(sessions, tmp_path, capsys, caplog):
    own, other = sessions
    out = tmp_path / "res"
    assert main(["-q", "run", str(own), "--out", str(out)]) == 0
    assert session_content_hash(own) != session_content_hash(other)
    assert main(["-q", "eval", str(out), "--gt", str(own)]) == 0
    capsys.readouterr()
    assert main(["-q", "eval", str(out), "--gt", str(other)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not this result's session" in err and "--force" in err
    assert main(["-q", "eval", str(out), "--gt", str(other), "--force"]) == 0
    assert "--force" in caplog.text and "differs" in caplog.text
    caplog.clear()
    # an older result without the hash is evaluated, with a warning
    m = json.loads((out / "result.json").read_text())
    del m["session_sha256"]
    (out / "result.json").write_text(json.dumps(m))
    assert main(["-q", "eval", str(out), "--gt", str(other)]) == 0
    assert "records no session hash" in caplog.text


def test_session_hash_covers_every_file_the_manifest_names(sessions, tmp_path):
    d = shutil.copytree(sessions[0], tmp_path / "copy")
    h = session_content_hash(d)
    assert h == session_content_hash(sessions[0])  # content, not the folder's name
    (d / "unrelated.txt").write_text("not named by session.yaml")
    assert session_content_hash(d) == h
    obs = sorted((d / "cameras").glob("*.npz"))[0]
    data = bytearray(obs.read_bytes())
    data[-1] ^= 1
    obs.write_bytes(bytes(data))
    assert session_content_hash(d) != h
