"""``freecap simulate``: writes a readable session, renders, and fails cleanly."""

from __future__ import annotations

import cv2
import pytest

from freecap_graph.cli.main import main
from freecap_graph.io.session import read_session

_BAD_BVH = """HIERARCHY
ROOT Body
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Thing
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 90 0 0 0 0 0 0 0
0 90 0 0 0 0 0 0 0
"""


def test_simulate_writes_a_session_and_renders(tmp_path, capsys):
    out = tmp_path / "s"
    rc = main(["-q", "simulate", "--scene", "tiny", "--seed", "0", "--frames", "5",
               "--cameras", "1", "--render", "--out", str(out)])
    assert rc == 0
    s = read_session(out)
    assert s.lidar_people.timestamps_s.shape == (5,) and len(s.cameras) == 1
    pngs = sorted((out / "cameras" / "cam0" / "frames").glob("*.png"))
    assert len(pngs) == 2
    img = cv2.imread(str(pngs[0]))
    assert img is not None and img.shape[1] == 160 and img.std() > 5
    assert "wrote" in capsys.readouterr().out


def test_unmappable_motion_file_exits_2(tmp_path, capsys):
    bvh = tmp_path / "robot.bvh"
    bvh.write_text(_BAD_BVH)
    rc = main(["-q", "simulate", "--scene", "tiny", "--seed", "0", "--motion", str(bvh),
               "--out", str(tmp_path / "s")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "robot.bvh" in err and "error" in err
    assert not (tmp_path / "s" / "session.yaml").exists()


@pytest.mark.parametrize("text", ["lidar: {beams: -3}\n", "nonsense_key: 1\n"])
def test_malformed_scene_exits_2(tmp_path, capsys, text):
    scene = tmp_path / "scene.yaml"
    scene.write_text(text)
    rc = main(["-q", "simulate", "--scene", str(scene), "--seed", "0", "--out",
               str(tmp_path / "s")])
    assert rc == 2
    assert str(scene) in capsys.readouterr().err
