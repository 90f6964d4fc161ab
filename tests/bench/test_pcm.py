"""PCM benchmark harness and its CLI (``freecap bench pcm``) on the tiny preset."""

from __future__ import annotations

import json

import pytest

from freecap_graph.bench.common import parse_seeds
from freecap_graph.bench.pcm import SCENARIOS, _one_to_one, scenario_overrides
from freecap_graph.cli.main import main
from freecap_graph.io.errors import InputError


def test_parse_seeds():
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("5") == [5]
    assert parse_seeds("0-1,7,9-10") == [0, 1, 7, 9, 10]
    for bad in ["", "a", "3-1", "1-", "0,,2"]:
        with pytest.raises(InputError):
            parse_seeds(bad)


def test_one_to_one():
    assert _one_to_one([(2, 5), (1, 5), (1, 6), (3, 7)]) == [(1, 5), (3, 7)]


def test_scenarios_build_valid_scene_params():
    from freecap_graph.sim.params import load_scene_params, validate_params

    base = load_scene_params("humanm3_like").with_overrides(persons=6)
    for name in SCENARIOS:
        sp = scenario_overrides(name, 6)(base)
        validate_params(sp)
        assert sp != base
    sp = scenario_overrides("synchronised", 6)(base)
    assert sum(g.count for g in sp.people.sync_groups) == 6
    with pytest.raises(ValueError):
        scenario_overrides("nope", 6)


def test_cli_bench_pcm_tiny(tmp_path, capsys):
    out = tmp_path / "bench.json"
    rc = main(["-q", "bench", "pcm", "--scene", "tiny", "--persons", "2", "--seeds", "0",
               "--variants", "Pose", "P&T", "P&T&K", "--json", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert set(res["variants"]) == {"Pose", "P&T", "P&T&K"}
    for v in res["variants"].values():
        assert v["fps"] is None or v["fps"] > 0
        assert v["accuracy"] is None or 0.0 <= v["accuracy"] <= 1.0
    assert set(res["camera_pose"]) >= {"rot_deg_median", "trans_cm_median"}
    assert "P&T&K" in capsys.readouterr().out


def test_cli_rejects_bad_seeds(capsys):
    assert main(["bench", "pcm", "--seeds", "x-y"]) == 2
    assert "--seeds" in capsys.readouterr().err
