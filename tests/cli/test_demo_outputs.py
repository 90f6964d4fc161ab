"""``freecap demo`` ends with BVH, figures and a rerun recording of its offline result, and
prints where they are (``cmd_demo.show_results`` on a small result folder)."""

from __future__ import annotations

import matplotlib.image as mpimg
import pytest

from freecap_graph.body.model import load_body_model
from freecap_graph.cli.cmd_demo import show_results, where_to_look
from freecap_graph.io.bvh import read_bvh
from tests.export.synth import (
    CAMERA_IDS,
    TRACK_IDS,
    make_scene,
    write_result_dir,
    write_session_dir,
)


@pytest.fixture(scope="module")
def shown(tmp_path_factory):
    root = tmp_path_factory.mktemp("demo")
    scene = make_scene(load_body_model("anny24"), root / "clips")
    res = write_result_dir(scene, root / "offline", with_amass=TRACK_IDS[:1])
    sess = write_session_dir(scene, root / "session")
    return scene, root, show_results(res, sess, root)


def test_every_fitted_person_gets_a_bvh(shown):
    scene, root, s = shown
    assert [p.name for p in s.bvh] == [f"track_{TRACK_IDS[0]}.bvh"]
    assert s.bvh[0].parent == root / "bvh"
    assert read_bvh(s.bvh[0]).num_frames == len(scene.amass[TRACK_IDS[0]]["poses"])
    # the unfitted person is named in the notes, not silently dropped
    assert any(f"track {TRACK_IDS[1]}" in n and "no BVH" in n for n in s.notes)


def test_figures_and_recording_are_written(shown):
    _, root, s = shown
    assert s.topdown == root / "view" / "topdown.png"
    assert mpimg.imread(s.topdown).shape[:2] == (1000, 1000)
    assert len(s.reprojections) == 3 * len(CAMERA_IDS)
    assert s.errors is not None and s.errors.exists()
    if s.rrd is not None:  # rerun-sdk installed
        assert s.rrd == root / "view" / "recording.rrd"
        assert s.rrd.read_bytes()[:4] == b"RRF2"
    assert set(s.seconds) == {"bvh", "figures", "recording"}
    assert all(v >= 0.0 for v in s.seconds.values())
    assert [c.split(":")[0] for c in s.camera_lines] == list(CAMERA_IDS)


def test_where_to_look_names_each_output(shown):
    _, root, s = shown
    text = where_to_look(s, root)
    assert f"{root / 'bvh'}/track_<id>.bvh (1 files)" in text
    assert str(s.topdown) in text and "reprojection_*.png" in text
    assert str(s.errors) in text and str(root / "summary.md") in text
    if s.rrd is not None:
        assert f"rerun {s.rrd}" in text
    for line in s.camera_lines:
        assert line in text
