"""Loading YAML configs into typed, frozen parameter dataclasses (at the edge only).

``load_params(cls, path_or_dict)`` maps nested YAML mappings onto nested dataclasses,
rejecting unknown keys and wrong types with an ``InputError`` naming file and field.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from freecap_graph.io.errors import InputError

T = TypeVar("T")

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


def _build(cls, data: Any, path: str, prefix: str):
    if not isinstance(data, dict):
        raise InputError(path, prefix or "<root>", f"expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise InputError(path, prefix + unknown[0], f"unknown key (known: {sorted(fields)})")
    kwargs = {}
    for name, value in data.items():
        t = hints[name]
        fname = prefix + name
        if dataclasses.is_dataclass(t):
            kwargs[name] = _build(t, value, path, fname + ".")
            continue
        origin = typing.get_origin(t)
        if t is float:
            if isinstance(value, str):
                # YAML 1.1 reads "1e6" / "1.0e6" (no exponent sign) as a string
                try:
                    value = float(value)
                except ValueError:
                    pass
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(path, fname, f"expected a number, got {value!r}")
            value = float(value)
        elif t is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise InputError(path, fname, f"expected an integer, got {value!r}")
        elif t is bool:
            if not isinstance(value, bool):
                raise InputError(path, fname, f"expected true/false, got {value!r}")
        elif t is str:
            if not isinstance(value, str):
                raise InputError(path, fname, f"expected a string, got {value!r}")
        elif origin is typing.Literal:
            if value not in typing.get_args(t):
                raise InputError(path, fname, f"expected one of {typing.get_args(t)}, got {value!r}")
        elif origin is tuple:
            if not isinstance(value, list):
                raise InputError(path, fname, f"expected a list, got {value!r}")
            value = tuple(value)
        kwargs[name] = value
    try:
        obj = cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise InputError(path, prefix.rstrip(".") or "<root>", str(e)) from None
    return obj


def load_params(cls: type[T], source: str | Path | dict | None = None) -> T:
    """Load ``cls`` from a YAML path, a dict, or ``None`` (all defaults)."""
    if source is None:
        return cls()
    if isinstance(source, dict):
        return _build(cls, source, "<dict>", "")
    path = Path(source)
    if not path.is_file():
        raise InputError(path, "config", "file not found")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise InputError(path, "yaml", f"not valid YAML ({str(e).splitlines()[0]})") from None
    return _build(cls, data, str(path), "")
