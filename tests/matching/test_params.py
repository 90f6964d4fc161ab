"""PCM parameters: the shipped YAML equals the defaults; bad YAML gives a clear InputError."""

from __future__ import annotations

import pytest

from freecap_graph.io.errors import InputError
from freecap_graph.matching.params import DEFAULT_CONFIG, PcmParams, load_pcm_params


def test_shipped_config_equals_defaults():
    assert DEFAULT_CONFIG.is_file()
    assert load_pcm_params() == PcmParams()
    assert load_pcm_params(None) == PcmParams()


def test_partial_dict_overrides():
    p = load_pcm_params({"optmatch": {"n_iter": 3}, "gate": {"enabled": False}})
    assert p.optmatch.n_iter == 3 and not p.gate.enabled
    assert p.optmatch.lambda0 == PcmParams().optmatch.lambda0


@pytest.mark.parametrize("text, field", [
    ("optmatch:\n  n_iterations: 2\n", "optmatch.n_iterations"),        # unknown key
    ("gate:\n  translation_var_cm2: lots\n", "gate.translation_var_cm2"),  # wrong type
    ("pnp:\n  method: dlt\n", "pnp.method"),                              # not a choice
    ("pnp:\n  min_points: 3\n", "pnp.min_points"),                        # out of range
    ("gate:\n  window_frames: 4\n", "gate.window_frames"),                # must be odd
    ("rejection:\n  max_reproj_m: -1\n", "rejection.max_reproj_m"),
    ("similarity: [1, 2]\n", "similarity"),                               # not a mapping
    ("timing: {max_gap_s: 0.1\n", "yaml"),                                # broken YAML
])
def test_bad_yaml_raises_input_error(tmp_path, text, field):
    path = tmp_path / "pcm.yaml"
    path.write_text(text)
    with pytest.raises(InputError) as e:
        load_pcm_params(path)
    assert e.value.path == str(path)
    assert e.value.field == field
    assert str(path) in str(e.value)


def test_missing_file(tmp_path):
    with pytest.raises(InputError) as e:
        load_pcm_params(tmp_path / "nope.yaml")
    assert "not found" in e.value.reason
