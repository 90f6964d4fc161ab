"""``freecap bench graph`` and ``freecap eval`` report errors by coverage group
(``evaluation.coverage``) beside the all-people figures, on small simulated sessions (the
bench's: humanm3_like, 6 people, 10 frames, seed 0, where every group has people with 2
cameras and one camera sees 4 of the 6)."""

from __future__ import annotations

import contextlib
import io
import json
import math

import pytest

from freecap_graph.cli.main import main
from freecap_graph.evaluation.coverage import GROUPS
from freecap_graph.io.session import write_session

GROUP_KEYS = {"mpjpe_ps_mm", "mpjpe_pst_mm", "frames", "people"}


def _cli(*argv) -> tuple[int, str, str]:
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        rc = main(["-q", *argv])
    return rc, o.getvalue(), e.getvalue()


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_cov") / "g.json"
    rc, stdout, stderr = _cli("bench", "graph", "--scene", "humanm3_like", "--persons", "6",
                              "--cameras", "1,2", "--frames", "10", "--seeds", "0",
                              "--no-online", "--no-scaling", "--json", str(out))
    assert rc == 0, stderr
    return json.loads(out.read_text()), stdout


def _close(a, b) -> bool:
    return (a is None and b is None) or (a is not None and b is not None
                                         and math.isclose(a, b, rel_tol=1e-9))


def test_every_method_has_the_groups_beside_the_all_people_keys(bench):
    out, _ = bench
    for name, m in out["methods"].items():
        assert {"mpjpe_ps_mm", "mpjpe_pst_mm", "accel_err", "coverage", "cam_ate_cm",
                "ms_per_frame"} <= set(m), name
        for g in GROUPS:
            assert set(m[g]) == GROUP_KEYS, (name, g)
    for name in ("lidar_frontend", "lidar_graph"):
        assert set(out["methods"][name]["by_cameras"]) == {"c1", "c2"}
    groups = out["coverage_groups"][0]
    assert groups["seed"] == 0 and set(groups) == {"seed", "c1", "c2"}
    for C in ("c1", "c2"):
        seen, unseen = set(groups[C]["seen"]), set(groups[C]["unseen"])
        assert set(groups[C]["seen2"]) <= seen and not seen & unseen
        assert len(seen | unseen) == 6
    assert len(groups["c1"]["seen"]) < len(groups["c2"]["seen"])     # a camera more sees more
    assert groups["c2"]["unseen"] and set(groups["c2"]["seen2"]) < set(groups["c2"]["seen"])


def test_seen_and_unseen_split_the_all_people_error(bench):
    out, _ = bench
    seed = out["per_seed"][0]
    for name, m in seed.items():
        for g in GROUPS:    # only the group's people are scored: at most 10 frames each
            assert m[g]["frames"] <= 10 * m[g]["people"], (name, g)
        for key in ("mpjpe_ps_mm", "mpjpe_pst_mm"):
            parts = [(m[g][key], m[g]["frames"]) for g in ("seen", "unseen") if m[g]["frames"]]
            total = sum(f for _, f in parts)
            assert math.isclose(sum(v * f for v, f in parts) / total, m[key], rel_tol=1e-9), \
                (name, key)
    # the camera-less methods' top-level groups are those of the most cameras
    for name in ("lidar_frontend", "lidar_graph"):
        for g in GROUPS:
            a, b = seed[name][g], seed[name]["by_cameras"]["c2"][g]
            assert a["frames"] == b["frames"] and _close(a["mpjpe_ps_mm"], b["mpjpe_ps_mm"])


def test_the_table_prints_a_group_line_per_method(bench):
    out, stdout = bench
    assert "by coverage, 1 camera(s)" in stdout and "by coverage, 2 camera(s)" in stdout
    block = stdout.split("by coverage, 2 camera(s)")[1]
    for name in ("lidar_frontend", "lidar_graph", "pcm_c2", "offline_c2", "oracle_c2"):
        line = next(ln for ln in block.splitlines() if ln.startswith(name))
        g = out["methods"][name]["by_cameras"]["c2"] if name.startswith("lidar") \
            else out["methods"][name]
        v = g["seen"]["mpjpe_ps_mm"]
        assert (f"{v:6.1f}" if v is not None else "nan") in line, line
    assert "offline_c1" not in block


def test_eval_prints_and_writes_the_groups(tmp_path):
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    session = simulate(load_scene_params("tiny").with_overrides(frames=15), 0)
    write_session(session, tmp_path / "s")
    rc, _, stderr = _cli("run", str(tmp_path / "s"), "--out", str(tmp_path / "r"))
    assert rc == 0, stderr
    rc, stdout, stderr = _cli("eval", str(tmp_path / "r"), "--gt", str(tmp_path / "s"),
                              "--json", str(tmp_path / "m.json"))
    assert rc == 0, stderr
    m = json.loads((tmp_path / "m.json").read_text())
    n_people = len(session.ground_truth.person_ids)
    assert sum(m[g]["people"] for g in ("seen", "unseen")) == n_people
    for g in GROUPS:
        assert set(m[g]) == GROUP_KEYS and set(m["by_association"][g]) == GROUP_KEYS
    assoc = json.loads((tmp_path / "r" / "associations.json").read_text())
    n_assoc = len({a["lidar_track"] for rows in assoc.values() for a in rows})
    assert m["by_association"]["seen"]["people"] == n_assoc
    truth_line = next(ln for ln in stdout.splitlines() if ln.startswith("by coverage (ground"))
    assoc_line = next(ln for ln in stdout.splitlines() if "result's associations" in ln)
    assert f"seen {m['seen']['people']} people PS {m['seen']['mpjpe_ps_mm']:.1f}" in truth_line
    assert f"seen {n_assoc} tracks" in assoc_line
    assert "nan" not in stdout.lower()            # an empty group says so, not "nan"
    # all people seen: the seen group's error is the all-people one
    if m["seen"]["people"] == n_people:
        assert math.isclose(m["seen"]["mpjpe_ps_mm"], m["joints"]["mpjpe_ps_mm"], rel_tol=1e-9)
