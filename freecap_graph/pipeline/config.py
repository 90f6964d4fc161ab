"""Loading a pipeline YAML (``configs/pipeline/*.yaml``) into ``PipelineParams``.

The file's sections are the fields of ``PipelineConfig``, loaded by
``freecap_graph.io.config.load_params``: a section is a mapping (overriding that stage's
defaults) or the path of a YAML file relative to the pipeline file; ``chunking: false`` is
one solve (no chunks).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from freecap_graph.body.solver import SmplSolverParams
from freecap_graph.evaluation.quality import QualityParams
from freecap_graph.factors.params import GraphParams
from freecap_graph.io.config import CONFIG_DIR, load_params
from freecap_graph.matching.params import PcmParams
from freecap_graph.offline.chunked import ChunkParams
from freecap_graph.online.inputs import OnlineParams
from freecap_graph.pipeline.stages import PipelineParams

DEFAULT_PIPELINE = CONFIG_DIR / "pipeline" / "default.yaml"


@dataclass(frozen=True)
class PipelineConfig:
    """The sections of a pipeline YAML (each stage's typed parameters)."""

    graph: GraphParams = field(default_factory=GraphParams)
    online: OnlineParams = field(default_factory=OnlineParams)
    pcm: PcmParams = field(default_factory=PcmParams)
    smpl: SmplSolverParams = field(default_factory=SmplSolverParams)
    run_smpl: bool = True
    chunking: ChunkParams | None = field(default_factory=ChunkParams)
    quality: QualityParams = field(default_factory=QualityParams)


def load_pipeline_params(path: str | Path | None = None) -> PipelineParams:
    """Load a pipeline YAML (default ``configs/pipeline/default.yaml``).

    Raises:
        InputError: missing file, invalid YAML, unknown section or key, wrong type or
            out-of-range value, naming the file and the dotted field.
    """
    cfg = load_params(PipelineConfig, DEFAULT_PIPELINE if path is None else path)
    return PipelineParams(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)})
