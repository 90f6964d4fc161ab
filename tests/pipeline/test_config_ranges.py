"""Every numeric config value is range-checked when loaded: NaN, a negative and (for a
sigma, a lag or a rate) zero give ``InputError`` naming the dotted field.

The fields are found by walking the parameter dataclasses, so a new field is covered
without touching this file; a field that may legitimately be negative or zero has to be
listed below, with its reason.
"""

from __future__ import annotations

import dataclasses
import types
import typing

import pytest
import yaml

from freecap_graph.frontend.lidar.params import LidarFrontendParams, load_lidar_frontend_params
from freecap_graph.frontend.tracks2d import Tracks2DParams, load_tracks2d_params
from freecap_graph.io.errors import InputError
from freecap_graph.online.kalman import KalmanParams
from freecap_graph.pipeline.config import PipelineConfig, load_pipeline_params

#: fields whose value may be negative (a signed quantity, not a sigma, count or lag)
SIGNED = {
    "fallback_height_m",  # ground height z in the world frame
    "min_cosine",  # a cosine similarity threshold in [-1, 1]
}

#: sigma / lag / rate fields for which 0 is meaningful (it disables the term)
ZERO_OK = {
    "bone_vector_sigma_m",  # 0: no bone vectors
    "min_landmark_sigma_m",  # a floor
    "sigma_rot_accel_deg_s2", "sigma_trans_accel_m_s2", "prior_sigma_scale",  # 0: term off
    "replay_speed",  # 0: as fast as possible
}


def _leaves(cls: type, prefix: tuple[str, ...] = ()):
    """(path, type) of every numeric config field of ``cls`` and its sections."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.metadata.get("in_config", True):
            continue
        tp = hints[f.name]
        if typing.get_origin(tp) in (typing.Union, types.UnionType):
            tp = [a for a in typing.get_args(tp) if a is not type(None)][0]
        path = prefix + (f.name,)
        if dataclasses.is_dataclass(tp):
            yield from _leaves(tp, path)
        elif tp in (int, float):
            yield path, tp


def _zero_forbidden(name: str) -> bool:
    sigma_lag_rate = "sigma" in name or name.startswith("lag") or name.endswith("_hz")
    return sigma_lag_rate and name not in ZERO_OK


def _cases():
    loaders = (("pipeline", PipelineConfig, load_pipeline_params),
               ("lidar_frontend", LidarFrontendParams, load_lidar_frontend_params),
               ("tracks2d", Tracks2DParams, load_tracks2d_params))
    for tag, cls, loader in loaders:
        for path, tp in _leaves(cls):
            name = path[-1]
            if tp is float:
                yield pytest.param(loader, path, float("nan"), id=f"{tag}:{'.'.join(path)}=nan")
            if name not in SIGNED:
                yield pytest.param(loader, path, tp(-1), id=f"{tag}:{'.'.join(path)}=-1")
            if _zero_forbidden(name):
                yield pytest.param(loader, path, tp(0), id=f"{tag}:{'.'.join(path)}=0")


def _nested(path: tuple[str, ...], value) -> dict:
    out: dict = {path[-1]: value}
    for key in reversed(path[:-1]):
        out = {key: out}
    return out


def test_the_walk_finds_the_fields_the_issue_named():
    paths = {".".join(p) for p, _ in _leaves(PipelineConfig)}
    assert {"graph.lidar.sigma_m", "graph.joint_smoothness.sigma_accel_mps2",
            "graph.reprojection.sigma_px", "graph.solver.max_iterations",
            "online.lag_s", "pcm.timing.offset_window_s", "smpl.fit.cg_rel_tol",
            "chunking.overlap_s"} <= paths
    assert len(paths) > 100


@pytest.mark.parametrize("loader, path, value", list(_cases()))
def test_bad_value_names_its_field(tmp_path, loader, path, value):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(_nested(path, value)))
    with pytest.raises(InputError) as e:
        loader(cfg)
    assert e.value.field == ".".join(path), str(e.value)
    assert e.value.path == str(cfg)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("loader, cls", [
    (load_pipeline_params, PipelineConfig),
    (load_lidar_frontend_params, LidarFrontendParams),
    (load_tracks2d_params, Tracks2DParams),
])
def test_zero_allowed_fields_still_load(tmp_path, loader, cls):
    """The fields the walk exempts do load at 0 (the exemptions are real)."""
    for path, tp in _leaves(cls):
        if path[-1] in ZERO_OK:
            cfg = tmp_path / "z.yaml"
            cfg.write_text(yaml.safe_dump(_nested(path, tp(0))))
            loader(cfg)


@pytest.mark.parametrize("kwargs, fld", [
    ({"sigma_accel_mps2": -1.0}, "sigma_accel_mps2"),
    ({"sigma_accel_mps2": (1.0, float("nan"))}, "sigma_accel_mps2"),
    ({"huber_k": 0.0}, "huber_k"),
    ({"iterations": 0}, "iterations"),
    ({"max_gap_s": -1.0}, "max_gap_s"),
    ({"lidar_common_sigma_m": float("nan")}, "lidar_common_sigma_m"),
])
def test_kalman_params_check_their_ranges(kwargs, fld):
    """KalmanParams is built in code (from the graph and online sections): a bad value
    raises ValueError naming the field."""
    with pytest.raises(ValueError, match=f"^{fld}"):
        KalmanParams(**kwargs)
