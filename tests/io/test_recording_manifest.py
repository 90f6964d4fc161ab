"""The recording manifest: the shipped example parses; bad entries name the field."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from freecap_graph.io.errors import InputError
from freecap_graph.io.recording_manifest import is_recording, read_recording_manifest

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "recording.yaml"


def test_the_shipped_example_parses():
    m = read_recording_manifest(EXAMPLE)
    assert m.name == "court_0412" and m.lidar.source == "lidar/" and m.lidar.level_ground
    assert [c.camera_id for c in m.cameras] == ["phone1", "phone2"]
    assert m.cameras[1].intrinsics == {"hfov_deg": 69} and m.cameras[0].keypoints is None
    assert m.base == EXAMPLE.parent and is_recording(EXAMPLE.parent)


def _write(tmp_path, m) -> Path:
    p = tmp_path / "recording.yaml"
    p.write_text(yaml.safe_dump(m))
    return p


BASE = {"format": "freecap-recording", "version": 1, "lidar": {"source": "l"},
        "cameras": [{"id": "c", "source": "c.mp4", "intrinsics": {"hfov_deg": 60}}]}


@pytest.mark.parametrize("edit,field", [
    (lambda m: m.update(format="x"), "format"),
    (lambda m: m.update(version=0), "version"),
    (lambda m: m.pop("lidar"), "lidar"),
    (lambda m: m["lidar"].pop("source"), "lidar.source"),
    (lambda m: m["lidar"].update(rate_hz=-1), "lidar.rate_hz"),
    (lambda m: m["lidar"].update(level_ground="yes"), "lidar.level_ground"),
    (lambda m: m["cameras"][0].pop("intrinsics"), "cameras[0].intrinsics"),
    (lambda m: m["cameras"][0].update(id=""), "cameras[0].id"),
    (lambda m: m["cameras"][0].update(extra=1), "cameras[0].extra"),
    (lambda m: m.update(cameras={"c": 1}), "cameras"),
])
def test_bad_entries_name_the_field(tmp_path, edit, field):
    import copy

    m = copy.deepcopy(BASE)
    edit(m)
    with pytest.raises(InputError) as e:
        read_recording_manifest(_write(tmp_path, m))
    assert e.value.field == field


def test_a_folder_without_a_manifest_is_no_recording(tmp_path):
    assert not is_recording(tmp_path)
    with pytest.raises(InputError, match="file not found"):
        read_recording_manifest(tmp_path)
