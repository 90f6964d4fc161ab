"""Pipeline YAML: the shipped file loads, sections may be files, mistakes name the field."""

from __future__ import annotations

import pytest

from freecap_graph.body.solver import load_smpl_solver_params
from freecap_graph.factors.params import GraphParams
from freecap_graph.io.config import CONFIG_DIR, load_params
from freecap_graph.io.errors import InputError
from freecap_graph.matching.params import load_pcm_params
from freecap_graph.offline.chunked import ChunkParams
from freecap_graph.pipeline.config import DEFAULT_PIPELINE, load_pipeline_params


def test_default_pipeline_loads_its_section_files():
    p = load_pipeline_params(None)
    assert p == load_pipeline_params(DEFAULT_PIPELINE)
    assert p.graph == load_params(GraphParams, CONFIG_DIR / "graph" / "default.yaml")
    assert p.pcm == load_pcm_params() and p.smpl == load_smpl_solver_params()
    assert p.run_smpl is True and p.chunking == ChunkParams(60.0, 10.0)
    assert p.online.camera_delay_frames == 2


def test_absent_and_empty_sections_are_defaults(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("graph:\n")
    p = load_pipeline_params(cfg)
    assert p.graph == GraphParams() and p.chunking == ChunkParams()
    cfg.write_text("chunking: false\n")
    assert load_pipeline_params(cfg).chunking is None


@pytest.mark.parametrize("text, path_name, fld, reason", [
    ("grph: {}\n", "c.yaml", "grph", "unknown key"),
    ("body_model: smpl\n", "c.yaml", "body_model", "unknown key"),  # not a config section
    ("run_smpl: 1\n", "c.yaml", "run_smpl", "expected true/false"),
    ("chunking: {chunk_s: 1.0, overlap_s: 0.6}\n", "c.yaml", "chunking.overlap_s",
     "must be in [0, chunk_s / 2)"),
    ("chunking: true\n", "c.yaml", "chunking", "expected a mapping or a file path"),
    ("online: {camera_backend: magic}\n", "c.yaml", "online.camera_backend", "expected one of"),
    ("pcm: {gate: {window_frames: 4}}\n", "c.yaml", "pcm.gate.window_frames", "odd"),
    ("pcm: missing.yaml\n", "missing.yaml", "pcm", "file not found"),
    ("smpl: sub.yaml\n", "sub.yaml", "fit.sigma_joint", "unknown key"),
])
def test_mistakes_name_file_and_field(tmp_path, text, path_name, fld, reason):
    (tmp_path / "sub.yaml").write_text("fit: {sigma_joint: 1.0}\n")
    cfg = tmp_path / "c.yaml"
    cfg.write_text(text)
    with pytest.raises(InputError) as e:
        load_pipeline_params(cfg)
    assert e.value.path.endswith(path_name) and e.value.field == fld
    assert reason in e.value.reason
