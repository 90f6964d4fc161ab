"""The one JSON helper: numpy results become plain JSON, NaN/inf become null."""

from __future__ import annotations

import json

import numpy as np

from freecap_graph.io.jsonio import dumps, to_jsonable, write_json


def test_numpy_scalars_arrays_tuples_and_keys_become_plain_json():
    out = to_jsonable({"a": np.float64(np.nan), "b": np.int64(3), "c": np.arange(2),
                       "d": (np.bool_(True), 1.5), 4: float("inf"), "e": np.float32(0.5)})
    assert out == {"a": None, "b": 3, "c": [0, 1], "d": [True, 1.5], "4": None, "e": 0.5}
    assert type(out["b"]) is int and type(out["d"][0]) is bool
    json.dumps(out, allow_nan=False)  # strict JSON: no NaN / Infinity tokens


def test_write_json_round_trips_and_ends_with_a_newline(tmp_path):
    path = tmp_path / "r.json"
    write_json(path, {"x": np.array([[1.0, np.inf]]), "n": np.int32(2)})
    text = path.read_text()
    assert text.endswith("}\n") and text == dumps({"x": [[1.0, None]], "n": 2})
    assert json.loads(text) == {"x": [[1.0, None]], "n": 2}
