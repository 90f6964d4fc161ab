"""Shared fixtures of the simulator tests: the body model and two simulated sessions."""

from __future__ import annotations

import pytest

from freecap_graph.sim.params import load_scene_params
from freecap_graph.sim.simulate import run_simulation


@pytest.fixture(scope="session")
def body_model():
    from freecap_graph.body.model import load_body_model

    return load_body_model("anny24")


@pytest.fixture(scope="session")
def tiny_result(body_model):
    """The ``tiny`` preset, seed 0."""
    return run_simulation(load_scene_params("tiny"), 0, model=body_model)


@pytest.fixture(scope="session")
def stats_result(body_model):
    """A longer scene for error statistics: humanm3_like cut to 4 people, 2 cameras, 10 s."""
    params = load_scene_params("humanm3_like").with_overrides(persons=4, cameras=2, frames=100)
    return run_simulation(params, 3, model=body_model)
