"""Scene parameters: presets load, every key has a unit, malformed YAML fails clearly."""

from __future__ import annotations

import re

import pytest
import yaml

from freecap_graph.io.errors import InputError
from freecap_graph.sim.params import PRESET_DIR, SceneParams, load_scene_params

# Keys that are counts, names, switches or lists of names: unitless by nature.
_UNITLESS = {"name", "count", "frames", "beams", "azimuth_steps", "motion_kinds", "patterns",
             "save_points", "kind", "perfect", "sync_groups", "min_points",
             "min_visible_keypoints", "placement_attempts", "orbit_group_count", "ref_points",
             "beta_sigma", "confidence_noise_sigma", "frontends", "people", "clutter",
             "lidar", "cameras", "render", "lidar_detection", "lidar_keypoints",
             "lidar_body_pose", "camera_detection", "keypoints_2d", "camera_body_pose"}
_UNIT = re.compile(r".*_(m|s|deg|px|hz|ppm|per_min|per_s|prob|frac|gain|gain_per_m|"
                   r"gain_per_deg|m_per_s|deg_per_s|min|max)$")


def _keys(node, prefix=""):
    if isinstance(node, dict):
        for k, v in node.items():
            yield f"{prefix}{k}", k
            yield from _keys(v, f"{prefix}{k}.")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _keys(v, f"{prefix}[{i}].")


@pytest.mark.parametrize("name", ["tiny", "humanm3_like", "freemotion_like"])
def test_presets_load(name):
    p = load_scene_params(name)
    assert isinstance(p, SceneParams) and p.name == name and p.source.endswith(f"{name}.yaml")


def test_every_config_key_has_a_unit():
    bad = []
    for f in sorted(PRESET_DIR.glob("*.yaml")):
        for dotted, key in _keys(yaml.safe_load(f.read_text())):
            if key not in _UNITLESS and not _UNIT.match(key):
                bad.append(f"{f.name}: {dotted}")
    assert not bad, bad


@pytest.mark.parametrize("text, field, reason", [
    ("lidar:\n  beams: 64\n  rang_noise_sigma_m: 0.1\n", "lidar.rang_noise_sigma_m",
     "unknown key"),
    ("cameras:\n  hfov_deg: wide\n", "cameras.hfov_deg", "expected a number"),
    ("cameras:\n  count: 1.5\n", "cameras.count", "expected an integer"),
    ("people:\n  count: 0\n", "people.count", "must be >= 1"),
    ("people:\n  sync_groups:\n    - {count: 3, kind: dance}\n", "people.sync_groups[0].kind",
     "expected one of"),
    ("frontends:\n  keypoints_2d: {outlier_prob: 1.5}\n", "frontends.keypoints_2d.outlier_prob",
     "must be in [0, 1]"),
    ("lidar:\n  vfov_min_deg: 10\n  vfov_max_deg: -10\n", "lidar.vfov_min_deg", "vfov"),
    ("people: [1, 2\n", "yaml", "not valid YAML"),
    ("- just\n- a list\n", "<root>", "expected a mapping"),
    ("people:\n  sync_groups:\n    - {count: 3, spacing_m: 0.6}\n",
     "people.sync_groups[0].spacing_m", "must be >= min_separation_m"),
    ("lidar:\n  rate_hz: .nan\n", "lidar.rate_hz", "must be finite"),
    ("people:\n  area_size_m: [1.0]\n", "people.area_size_m", "expected 2 values"),
    ("cameras: 3\n", "cameras", "expected a mapping or a file path"),
    ("source: x.yaml\n", "source", "unknown key"),
])
def test_malformed_yaml_names_the_field(tmp_path, text, field, reason):
    path = tmp_path / "scene.yaml"
    path.write_text(text)
    with pytest.raises(InputError) as e:
        load_scene_params(path)
    assert e.value.path == str(path)
    assert e.value.field == field
    assert reason in e.value.reason


def test_unknown_preset_lists_the_presets():
    with pytest.raises(InputError, match="presets: .*humanm3_like"):
        load_scene_params("no_such_scene")


def test_included_frontends_file_errors_name_that_file(tmp_path):
    (tmp_path / "fe.yaml").write_text("keypoints_2d: {ar_sigma_px: -1.0}\n")
    (tmp_path / "scene.yaml").write_text("frontends: fe.yaml\n")
    with pytest.raises(InputError) as e:
        load_scene_params(tmp_path / "scene.yaml")
    assert e.value.path.endswith("fe.yaml") and e.value.field == "keypoints_2d.ar_sigma_px"


def test_overrides_apply_and_validate():
    p = load_scene_params("humanm3_like").with_overrides(persons=2, cameras=1, frames=5)
    assert (p.people.count, p.cameras.count, p.lidar.frames) == (2, 1, 5)
    assert sum(g.count for g in p.people.sync_groups) <= 2  # the 3-person group is dropped
    with pytest.raises(InputError, match="lidar.frames"):
        load_scene_params("tiny").with_overrides(frames=0)


def test_missing_included_file_is_named(tmp_path):
    (tmp_path / "scene.yaml").write_text("frontends: nope.yaml\n")
    with pytest.raises(InputError) as e:
        load_scene_params(tmp_path / "scene.yaml")
    assert e.value.path.endswith("nope.yaml") and e.value.field == "frontends"
    assert "not found" in e.value.reason


def test_overrides_out_of_range_name_the_field():
    with pytest.raises(InputError) as e:
        load_scene_params("tiny").with_overrides(persons=0)
    assert e.value.path.endswith("tiny.yaml") and e.value.field == "people.count"


def test_dataclass_defaults_are_the_shipped_frontends_file():
    from freecap_graph.io.config import load_params
    from freecap_graph.sim.params import FrontendParams

    assert load_params(FrontendParams, PRESET_DIR / "frontends.yaml") == FrontendParams()
