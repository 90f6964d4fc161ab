"""Loading a pipeline YAML (``configs/pipeline/*.yaml``) into ``PipelineParams``."""

from __future__ import annotations

from pathlib import Path

import yaml

from freecap_graph.factors.params import GraphParams
from freecap_graph.io.config import CONFIG_DIR, load_params
from freecap_graph.io.errors import InputError
from freecap_graph.offline.chunked import ChunkParams
from freecap_graph.online.inputs import OnlineParams
from freecap_graph.pipeline.stages import PipelineParams

DEFAULT_PIPELINE = CONFIG_DIR / "pipeline" / "default.yaml"


def _section(cls, value, base: Path, name: str, path: Path):
    if value is None:
        return cls()
    if isinstance(value, str):
        sub = (base / value).resolve()
        return load_params(cls, sub)
    if isinstance(value, dict):
        try:
            return load_params(cls, value)
        except InputError as e:
            raise InputError(path, f"{name}.{e.field}", e.reason) from None
    raise InputError(path, name, f"expected a mapping or a file path, got {type(value).__name__}")


def load_pipeline_params(path: str | Path | None = None) -> PipelineParams:
    path = Path(path) if path is not None else DEFAULT_PIPELINE
    if not path.is_file():
        raise InputError(path, "config", "file not found")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise InputError(path, "yaml", f"not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise InputError(path, "<root>", "top level must be a mapping")
    known = ("graph", "online", "pcm", "smpl", "run_smpl", "chunking")
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise InputError(path, unknown[0], f"unknown section (known: {', '.join(known)})")
    from freecap_graph.body.solver import SmplSolverParams
    from freecap_graph.matching.params import PcmParams

    run_smpl = data.get("run_smpl", True)
    if not isinstance(run_smpl, bool):
        raise InputError(path, "run_smpl", f"expected true/false, got {run_smpl!r}")

    base = path.parent
    chunking = data.get("chunking", {})
    if chunking is False:
        chunking = None  # always one solve
    else:
        try:
            chunking = _section(ChunkParams, chunking, base, "chunking", path)
        except InputError:
            raise
        except ValueError as e:  # ChunkParams' own range checks
            raise InputError(path, "chunking", str(e)) from None
    return PipelineParams(chunking=chunking,
                          graph=_section(GraphParams, data.get("graph"), base, "graph", path),
                          online=_section(OnlineParams, data.get("online"), base, "online", path),
                          pcm=_section(PcmParams, data.get("pcm"), base, "pcm", path),
                          smpl=_section(SmplSolverParams, data.get("smpl"), base, "smpl", path),
                          run_smpl=run_smpl)
