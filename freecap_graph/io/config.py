"""The one loader of YAML configs into typed, frozen parameter dataclasses (at the edge only).

``load_params(cls, source)`` maps a YAML file (or a dict) onto ``cls``, a dataclass whose
fields may be numbers, strings, booleans, ``Literal`` choices, tuples, ``X | None`` and
nested dataclasses (sections). A section may be given as

- a mapping: it overrides the section class's own defaults;
- a string: the path of a YAML file holding the section, relative to the including file
  (errors inside it name that file);
- ``null`` (an empty key): the section class's defaults;
- ``false``, for an optional section (``X | None``): no section (``None``).

Validation has one style: a dataclass checks its ranges in ``__post_init__`` and raises
``ValueError("field: reason")`` (``require``, ``check_positive``, ``check_non_negative``).
The loader turns that, an unknown key and a value of the wrong type into
``InputError(file, dotted.field, reason)``: one clear line, never a traceback. A field
with ``metadata={"in_config": False}`` is set in code only (a YAML key of that name is
unknown).
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml

from freecap_graph.io.errors import InputError

T = TypeVar("T")

#: The shipped configs (``configs/<component>/*.yaml`` at the repository root).
CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"

_ROOT = "<root>"
_FIELD_PATH = re.compile(r"[A-Za-z_]\w*(\[\d+\]|\.[A-Za-z_]\w*)*")


# --- validation helpers (used in the parameter classes' __post_init__) ------------------

def require(ok: bool, field: str, reason: str) -> None:
    """Raise ``ValueError("field: reason")`` unless ``ok``."""
    if not ok:
        raise ValueError(f"{field}: {reason}")


def check_positive(obj: Any, *names: str) -> None:
    """Each named attribute of ``obj`` must be > 0."""
    for n in names:
        v = getattr(obj, n)
        require(v > 0, n, f"must be > 0, got {v!r}")


def check_non_negative(obj: Any, *names: str) -> None:
    """Each named attribute of ``obj`` must be >= 0."""
    for n in names:
        v = getattr(obj, n)
        require(v >= 0, n, f"must be >= 0, got {v!r}")


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _config_fields(cls: type) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls) if f.metadata.get("in_config", True)}


def to_input_error(err: Exception, path: str | Path, prefix: str, cls: type) -> InputError:
    """``InputError`` for an exception raised by ``cls(...)`` (section ``prefix`` of ``path``).

    A message ``"field: reason"`` (``field`` may be dotted or indexed: ``groups[0].size``) or
    ``"field must ..."`` whose field is one of ``cls``'s names the field ``prefix.field``;
    any other message names the section.
    """
    msg = str(err)
    names = {f.name for f in dataclasses.fields(cls)}
    head, sep, rest = msg.partition(": ")
    if sep and _FIELD_PATH.fullmatch(head) and re.match(r"\w+", head).group() in names:
        return InputError(path, _join(prefix, head), rest)
    word, sep, rest = msg.partition(" ")
    if sep and word in names and rest.startswith("must "):
        return InputError(path, _join(prefix, word), rest)
    return InputError(path, prefix or _ROOT, msg)


# --- reading ----------------------------------------------------------------------------

def read_yaml(path: str | Path, field: str = "config") -> Any:
    """The parsed YAML of ``path``; ``InputError(path, field, ...)`` when it is missing and
    ``InputError(path, "yaml", ...)`` when it is not valid YAML."""
    path = Path(path)
    try:
        is_file = path.is_file()
        text = path.read_text(encoding="utf-8") if is_file else ""
    except UnicodeDecodeError as e:
        raise InputError(path, "yaml", f"not UTF-8 text (byte {e.start})") from None
    except (OSError, ValueError) as e:  # unreadable, a name too long, an embedded NUL
        raise InputError(path, field, f"cannot read ({getattr(e, 'strerror', None) or e})"
                         ) from None
    if not is_file:
        raise InputError(path, field, "file not found")
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise InputError(path, "yaml", f"not valid YAML ({str(e).splitlines()[0]})") from None
    except (ValueError, OverflowError, RecursionError) as e:  # a value PyYAML cannot build,
        # e.g. the date 2001-02-30 (PyYAML's constructors raise ValueError for it)
        raise InputError(path, "yaml", f"not valid YAML ({e})") from None


def resolve_preset(name_or_path: str | Path, preset_dir: Path,
                   hidden: tuple[str, ...] = ()) -> Path:
    """``name_or_path`` itself, or ``preset_dir/<name>.yaml`` for a preset name (a string
    that is no existing path and has no ``.yaml``/``.yml`` suffix). ``hidden`` names files
    of ``preset_dir`` that are no presets (left out of the error message)."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    preset = preset_dir / f"{name_or_path}.yaml"
    if not preset.is_file():
        known = sorted(q.stem for q in preset_dir.glob("*.yaml") if q.stem not in hidden)
        raise InputError(str(name_or_path), "preset",
                         f"no such preset or file (presets: {', '.join(known)})")
    return preset


# --- building ---------------------------------------------------------------------------

def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_type_name(args[0])}"
        return f"a list of {len(args)} values"
    return {float: "a number", int: "an integer", bool: "true/false", str: "a string"}.get(
        tp, str(tp))


def _convert(value: Any, tp: Any, path: str, fld: str, base_dir: Path) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(tp) if a is not type(None)][0]
        if dataclasses.is_dataclass(inner):
            return None if value is False else _convert(value, inner, path, fld, base_dir)
        return None if value is None else _convert(value, inner, path, fld, base_dir)
    if dataclasses.is_dataclass(tp):
        if isinstance(value, str):
            try:
                sub = (base_dir / value).resolve()
            except (OSError, ValueError) as e:  # an embedded NUL, a symlink loop
                raise InputError(path, fld, f"not a usable file path {value!r} ({e})") from None
            return _build(tp, read_yaml(sub, fld), str(sub), "", sub.parent)
        if value is not None and not isinstance(value, dict):
            raise InputError(path, fld, f"expected a mapping or a file path, got {value!r}")
        return _build(tp, value, path, fld, base_dir)
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise InputError(path, fld, f"expected {_type_name(tp)}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise InputError(path, fld, f"expected {_type_name(tp)}, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        elif len(value) != len(args):
            raise InputError(path, fld, f"expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, path, f"{fld}[{i}]", base_dir)
                     for i, (v, a) in enumerate(zip(value, args)))
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(path, fld, f"expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(path, fld, f"expected an integer, got {value!r}")
        if not -(2**63) <= value < 2**63:
            raise InputError(path, fld, f"integer {value} is out of range")
        return value
    if tp is float:
        if isinstance(value, str):
            try:  # YAML 1.1 reads "1e6" / "1.0e6" (no exponent sign) as a string
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(path, fld, f"expected a number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:  # an integer beyond float range
            raise InputError(path, fld, f"must be finite, got {value!r}") from None
        if not math.isfinite(value):
            raise InputError(path, fld, f"must be finite, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise InputError(path, fld, f"expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported parameter type {tp!r} for {fld}")  # programming error


def _key_name(key: Any) -> str:
    """A YAML key as it can stand in a one-line message (an empty key or one with a
    newline or control character is quoted)."""
    name = str(key)
    return name if name and name.isprintable() else repr(name)


def _build(cls: type[T], data: Any, path: str, prefix: str, base_dir: Path) -> T:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise InputError(path, prefix or _ROOT, f"expected a mapping, got {data!r}")
    known = _config_fields(cls)
    unknown = sorted(_key_name(k) for k in data if k not in known)
    if unknown:
        raise InputError(path, _join(prefix, unknown[0]),
                         f"unknown key (known: {', '.join(sorted(known))})")
    hints = typing.get_type_hints(cls)
    kwargs = {name: _convert(value, hints[name], path, _join(prefix, name), base_dir)
              for name, value in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:  # the class's own range checks
        raise to_input_error(e, path, prefix, cls) from None


def load_params(cls: type[T], source: str | Path | dict | None = None) -> T:
    """Load ``cls`` from a YAML path, a dict (sub-files relative to the working folder), or
    ``None`` (all defaults).

    Raises:
        InputError: missing file, invalid YAML, unknown key, wrong type or out-of-range
            value, naming the file and the dotted field.
    """
    if source is None:
        return cls()
    if isinstance(source, dict):
        return _build(cls, source, "<dict>", "", Path.cwd())
    path = Path(source)
    return _build(cls, read_yaml(path), str(path), "", path.parent)


def check_params(obj: Any, path: str | Path = "<params>", prefix: str = "") -> None:
    """Re-run the range checks of ``obj`` and of its sections, innermost first; raise
    ``InputError(path, prefix.field, reason)`` on the first that fails."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            check_params(v, path, _join(prefix, f.name))
        elif isinstance(v, tuple):
            for i, item in enumerate(v):
                if dataclasses.is_dataclass(item):
                    check_params(item, path, f"{_join(prefix, f.name)}[{i}]")
    check = getattr(obj, "__post_init__", None)
    if check is not None:
        try:
            check()
        except ValueError as e:
            raise to_input_error(e, path, prefix, type(obj)) from None
