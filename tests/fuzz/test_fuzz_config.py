"""Fuzzing the config loader: any YAML value in any field of a parameter class (wrong
types, NaN, huge or negative numbers, file paths, unknown keys) gives the parameters or one
``InputError`` naming the file and field, never another exception.

The ``@example`` rows are the crashes this fuzzer found before the loader was fixed.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal

import pytest
import yaml
from hypothesis import example, given
from hypothesis import strategies as st

from freecap_graph.body.solver import SmplSolverParams
from freecap_graph.factors.params import GraphParams
from freecap_graph.frontend.lidar.params import LidarFrontendParams
from freecap_graph.frontend.tracks2d import Tracks2DParams
from freecap_graph.io.config import load_params
from freecap_graph.matching.params import PcmParams
from freecap_graph.pipeline.config import PipelineConfig, load_pipeline_params
from freecap_graph.pipeline.stages import PipelineParams
from freecap_graph.sim.params import SceneParams
from tests.fuzz.helpers import (
    SPECIAL_NUMBERS,
    YAML_SNIPPETS,
    YAML_VALUES,
    fuzz_settings,
    mutate_bytes,
    result_or_input_error,
    scratch_dir,
)

CLASSES = (PipelineConfig, GraphParams, PcmParams, LidarFrontendParams, Tracks2DParams,
           SmplSolverParams, SceneParams)

#: strings a section may take as a file path: missing, a folder, a NUL byte, very long
PATHS = st.sampled_from(["missing.yaml", ".", "/", "a\x00b.yaml", "x" * 5000, "~", "..",
                         "/dev/null", "/proc/self/mem"])


def _typed(tp: Any, depth: int) -> st.SearchStrategy:
    """Values near the field's own type (the most likely mistakes) for ``tp``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(tp) if a is not type(None)][0]
        return st.one_of(st.none(), st.just(False), _typed(inner, depth))
    if dataclasses.is_dataclass(tp):
        if depth <= 0:
            return st.one_of(st.none(), PATHS)
        return st.one_of(config_dicts(tp, depth - 1), PATHS, st.none(), st.just(False))
    if origin is Literal:
        return st.one_of(st.sampled_from(typing.get_args(tp)), st.text(max_size=5))
    if origin is tuple:
        args = typing.get_args(tp)
        item = _typed(args[0], depth) if args else YAML_VALUES
        return st.lists(item, max_size=5)
    if tp is float:
        return st.one_of(SPECIAL_NUMBERS, st.floats(), st.sampled_from(["1e6", "1e400", "nan",
                                                                       "-inf", "0x10"]))
    if tp is int:
        return st.one_of(SPECIAL_NUMBERS, st.integers(-10, 10), st.integers())
    if tp is bool:
        return st.one_of(st.booleans(), st.sampled_from(["yes", "no", 0, 1]))
    return st.text(max_size=8)


def config_dicts(cls: type, depth: int = 1) -> st.SearchStrategy[dict]:
    """Mappings for ``cls``: some of its fields, each a near-type or any YAML value, and
    sometimes an unknown key."""
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls) if f.metadata.get("in_config", True)]
    optional = {n: st.one_of(_typed(hints[n], depth), YAML_VALUES) for n in fields}
    base = st.fixed_dictionaries({}, optional=optional)
    extra = st.dictionaries(st.one_of(st.text(max_size=6), st.integers(), st.booleans()),
                            YAML_VALUES, max_size=1)
    return st.tuples(base, extra).map(lambda be: {**be[0], **be[1]})


def _check(cls: type, source) -> None:
    out = result_or_input_error(load_params, cls, source)
    assert out is None or isinstance(out, cls)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
@fuzz_settings(25)
@given(data=st.data())
def test_random_fields(cls, data):
    with scratch_dir() as d:
        path = d / "cfg.yaml"
        cfg = data.draw(config_dicts(cls), label="config")
        path.write_text(yaml.safe_dump(cfg, allow_unicode=True))
        _check(cls, path)


@fuzz_settings(60)
@given(cfg=config_dicts(PipelineConfig, depth=1))
@example(cfg={"graph": "a\x00b.yaml"})  # ValueError: embedded null byte (Path.resolve)
@example(cfg={"online": {"lag_s": 10**400}})  # OverflowError: int too large for float
@example(cfg={"pcm": {"max_iterations": 10**400}})
@example(cfg={"graph": {"lidar": {"sigma_m": 10**400}}})
def test_pipeline_dict(cfg):
    _check(PipelineConfig, cfg)


@fuzz_settings(60)
@given(line=st.integers(0, 100), snippet=YAML_SNIPPETS)
@example(line=4, snippet="2001-02-30")  # ValueError from PyYAML's date constructor
def test_pipeline_file_snippets(line, snippet):
    with scratch_dir() as d:
        src = (load_pipeline_params.__globals__["DEFAULT_PIPELINE"]).read_text()
        lines = [ln for ln in src.splitlines() if ln.strip() and not ln.startswith("#")]
        i = line % len(lines)
        key, sep, _ = lines[i].partition(": ")
        lines[i] = f"{key}: {snippet}" if sep else snippet
        # sections given as paths name the shipped files: keep them reachable
        text = "\n".join(lines).replace("../", str(load_pipeline_params.__globals__[
            "DEFAULT_PIPELINE"].parents[1]) + "/")
        (d / "p.yaml").write_text(text)
        out = result_or_input_error(load_pipeline_params, d / "p.yaml")
        assert out is None or isinstance(out, PipelineParams)


@fuzz_settings(40)
@given(data=st.data())
def test_config_bytes(data):
    with scratch_dir() as d:
        src = load_pipeline_params.__globals__["DEFAULT_PIPELINE"].parents[1] / "graph" / \
            "default.yaml"
        (d / "g.yaml").write_bytes(mutate_bytes(src.read_bytes(), data))
        _check(GraphParams, d / "g.yaml")


def test_special_numbers_are_refused_or_kept_finite():
    """NaN/inf never reach a float field: the loader refuses them (a value the fuzz tests
    above cannot see, as they accept any InputError)."""
    for v in (math.nan, math.inf, "nan", "1e400"):
        assert result_or_input_error(load_params, GraphParams,
                                     {"lidar": {"sigma_m": v}}) is None
