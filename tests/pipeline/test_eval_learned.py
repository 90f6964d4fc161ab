"""``freecap eval`` on a learned-front-end run agrees with the run's own report.

The learned LiDAR front-end numbers its tracks 0 .. M-1 in the order it finds people, so on
this scene (humanm3_like, 3 people, 2 cameras, 20 sweeps, seed 7) its track ids are other
people than the session's stand-in tracks of the same ids: eval must pair by overlap, and
then its PS/PST must equal the report's (which the run scored with per-point truth)."""

from __future__ import annotations

import contextlib
import io
import json
import math
import subprocess
import sys

import pytest

from freecap_graph.cli.main import main
from freecap_graph.io.session import write_session


@pytest.fixture(scope="module")
def learned_run(tmp_path_factory):
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    root = tmp_path_factory.mktemp("eval_learned")
    session = simulate(load_scene_params("humanm3_like").with_overrides(
        persons=3, cameras=2, frames=20), 7)
    write_session(session, root / "s")
    # the run in a child process: it loads torch, which this process keeps out
    r = subprocess.run([sys.executable, "-m", "freecap_graph.cli.main", "-q", "run",
                        str(root / "s"), "--frontend", "learned", "--out", str(root / "r")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return root


def _eval(root, *extra):
    """``freecap eval`` in this process: (exit code, metrics JSON or None, stdout, stderr)."""
    out = root / f"m{len(extra)}.json"
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        rc = main(["-q", "eval", str(root / "r"), "--gt", str(root / "s"), "--json", str(out),
                   *extra])
    return rc, json.loads(out.read_text()) if rc == 0 else None, o.getvalue(), e.getvalue()


@pytest.fixture(scope="module")
def default_eval(learned_run):
    rc, m, stdout, stderr = _eval(learned_run)
    assert rc == 0, stderr
    return m, stdout


def test_eval_pairs_learned_tracks_by_overlap_and_agrees_with_the_report(learned_run,
                                                                         default_eval):
    m, stdout = default_eval
    rep = json.loads((learned_run / "r" / "report.json").read_text())["metrics"]["joints"]
    assert m["pairing"]["method"] == "overlap", m["pairing"]
    assert "pairing: overlap" in stdout and "-> person" in stdout
    assert m["joints"]["mpjpe_ps_mm"] == pytest.approx(rep["mpjpe_ps_mm"], abs=1.0)
    assert m["joints"]["mpjpe_pst_mm"] == pytest.approx(rep["mpjpe_pst_mm"], abs=1.0)
    assert m["joints"]["false_tracks"] == rep["false_tracks"]
    # the pairs are distinct people, each well within the refusal distance
    people = [p["person_id"] for p in m["pairing"]["pairs"]]
    assert len(people) == len(set(people)) >= 2
    assert all(p["mean_dist_m"] < 0.5 for p in m["pairing"]["pairs"])


def test_pairing_by_ids_is_the_old_wrong_answer(learned_run):
    rc, m, _, stderr = _eval(learned_run, "--pairing", "ids")
    assert rc == 0, stderr
    rep = json.loads((learned_run / "r" / "report.json").read_text())["metrics"]["joints"]
    assert m["pairing"]["method"] == "ids"
    assert m["joints"]["mpjpe_pst_mm"] > rep["mpjpe_pst_mm"] + 100


def test_camera_ate_is_over_valid_frames_never_nan(default_eval):
    m, stdout = default_eval
    assert "nan" not in stdout.lower()
    for cid, row in m["camera_ate"].items():
        assert 0 < row["frames"] <= row["frames_total"], cid
        assert math.isfinite(row["none"]["trans_rmse_cm"]), cid
    # this run has cameras with invalid frames: that is what made ATE NaN before
    assert any(row["frames"] < row["frames_total"] for row in m["camera_ate"].values())


def test_bad_max_pair_distance_is_one_line_exit_2(learned_run):
    rc, _, _, stderr = _eval(learned_run, "--max-pair-m", "0")
    assert rc == 2 and "--max-pair-m" in stderr and len(stderr.strip().splitlines()) == 1
