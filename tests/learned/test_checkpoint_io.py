"""The checkpoint checks the learned front-ends share (learned.checkpoint_io)."""

from __future__ import annotations

import dataclasses

import pytest

pytest.importorskip("torch")

from freecap_graph.body.model import load_body_model
from freecap_graph.core.plugins import CheckpointError
from learned.checkpoint_io import (
    CheckpointFormat,
    check_architecture,
    check_body_model,
    loaded_metadata,
    model_fingerprint,
)

FMT = CheckpointFormat("freecap.test", "2", "a test", "learned.test.train",
                       (("joint_convention", "smpl24"), ("input", "x(3)")))
GOOD = {"format": "freecap.test", "version": "2", "joint_convention": "smpl24",
        "input": "x(3)"}


def test_format_version_and_fixed_keys_are_checked_in_order():
    FMT.check(GOOD, "f")
    cases = [
        ({"format": "other"}, "f: not a test checkpoint \\(format 'other'"),
        ({"version": "1"}, ("version '1', this code reads version '2'; retrain with "
                            "python -m learned.test.train")),
        ({"joint_convention": "coco17"}, ("joint convention 'coco17' does not match this "
                                          "code's \\('smpl24'\\)")),
        ({"input": "x(4)"}, "input 'x\\(4\\)' does not match"),
    ]
    for change, msg in cases:
        with pytest.raises(CheckpointError, match=msg):
            FMT.check({**GOOD, **change}, "f")


def test_body_model_is_checked_by_name_and_fingerprint():
    model = load_body_model("anny24")
    meta = {"model_name": "anny24", "model_fingerprint": model_fingerprint(model)}
    check_body_model(meta, model, "f")
    check_body_model({"model_name": "anny24"}, "anny24", "f")  # a name checks only the name
    with pytest.raises(CheckpointError, match="body model 'anny24'.*'other'; do this"):
        check_body_model(meta, "other", "f", "; do this")
    taller = dataclasses.replace(model, v_template=model.v_template * 1.1)
    with pytest.raises(CheckpointError, match="fingerprint"):
        check_body_model(meta, taller, "f")


def test_architecture_numbers_and_loaded_metadata():
    check_architecture({"window": "8"}, {"window": 8}, "f")
    with pytest.raises(CheckpointError, match="'window' metadata '9' disagrees"):
        check_architecture({"window": "9"}, {"window": 8}, "f")
    out = loaded_metadata({"net": "{}", "training": '{"a": 1}', "rate_hz": "10.0"},
                          {"d": 1}, rate_hz=10.0)
    assert out == {"net": {"d": 1}, "training": {"a": 1}, "rate_hz": 10.0}
