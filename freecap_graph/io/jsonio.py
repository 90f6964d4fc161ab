"""The project's one JSON helper: plain JSON types out of numpy-laden results, written
atomically.

``to_jsonable`` converts numpy scalars and arrays, tuples and dict keys; NaN and inf
become ``null`` (JSON has neither). ``write_json`` writes ``to_jsonable(obj)`` with
``io.atomic``.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np

from freecap_graph.io.atomic import atomic_write_text


def to_jsonable(obj: Any) -> Any:
    """Plain JSON types: numpy scalars and arrays converted, NaN/inf as None."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def dumps(obj: Any, *, newline: bool = True) -> str:
    """``to_jsonable(obj)`` as indented JSON text (with a final newline by default)."""
    return json.dumps(to_jsonable(obj), indent=2) + ("\n" if newline else "")


def write_json(path: str | os.PathLike, obj: Any, *, newline: bool = True) -> None:
    """Write ``obj`` as JSON to ``path`` atomically (see ``dumps``)."""
    atomic_write_text(path, dumps(obj, newline=newline))
