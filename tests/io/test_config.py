"""The one config loader: types, sections, sub-files, presets; every mistake is one clear
``InputError(file, field, reason)``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from freecap_graph.io.config import (
    check_non_negative,
    check_params,
    load_params,
    require,
    resolve_preset,
)
from freecap_graph.io.errors import InputError


@dataclass(frozen=True)
class Inner:
    sigma_m: float = 0.1
    count: int = 2

    def __post_init__(self) -> None:
        check_non_negative(self, "sigma_m")
        require(self.count >= 1, "count", f"must be >= 1, got {self.count}")


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    mode: Literal["a", "b"] = "a"
    enabled: bool = True
    xy_m: tuple[float, float] = (0.0, 0.0)
    items: tuple[Inner, ...] = ()
    limit_m: float | None = None
    inner: Inner = field(default_factory=lambda: Inner(sigma_m=0.5))
    extra: Inner | None = field(default_factory=Inner)
    note: str = field(default="", metadata={"in_config": False})

    def __post_init__(self) -> None:
        if self.mode == "b" and not self.enabled:
            raise ValueError("mode b needs on")  # names no field: the section is reported


def _load(tmp_path, text, name="c.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return load_params(Outer, path), path


def test_values_are_typed(tmp_path):
    p, _ = _load(tmp_path, "xy_m: [1, 2]\nlimit_m: 3\nitems: [{count: 4}]\ninner: {count: 3}\n"
                           "mode: b\n")
    assert p.xy_m == (1.0, 2.0) and all(type(v) is float for v in p.xy_m)
    assert type(p.limit_m) is float and p.items == (Inner(count=4),) and p.mode == "b"
    # a section mapping overrides the section class's defaults, not the field's default
    assert p.inner == Inner(count=3)
    assert load_params(Outer, None) == Outer() and load_params(Outer, {}) == Outer()


def test_yaml11_exponent_string_is_a_number(tmp_path):
    assert _load(tmp_path, "limit_m: 1e6\n")[0].limit_m == 1e6


def test_null_section_is_defaults_false_is_none(tmp_path):
    p, _ = _load(tmp_path, "inner:\nextra: false\nlimit_m:\n")
    assert p.inner == Inner() and p.extra is None and p.limit_m is None
    assert _load(tmp_path, "extra:\n")[0].extra == Inner()


def test_section_from_a_relative_file(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "inner.yaml").write_text("count: 5\n")
    p, _ = _load(tmp_path, "inner: sub/inner.yaml\nextra: sub/inner.yaml\n")
    assert p.inner == Inner(count=5) == p.extra


def test_error_in_a_sub_file_names_that_file(tmp_path):
    (tmp_path / "inner.yaml").write_text("count: 0\n")
    with pytest.raises(InputError) as e:
        _load(tmp_path, "inner: inner.yaml\n")
    assert e.value.path == str(tmp_path / "inner.yaml") and e.value.field == "count"
    with pytest.raises(InputError) as e:
        _load(tmp_path, "inner: nope.yaml\n")
    assert e.value.path.endswith("nope.yaml") and e.value.field == "inner"
    assert e.value.reason == "file not found"


@pytest.mark.parametrize("text, fld, reason", [
    ("nme: y\n", "nme", "unknown key (known: enabled, extra, inner, items, limit_m, mode, name, "
                        "xy_m)"),
    ("note: y\n", "note", "unknown key"),
    ("mode: c\n", "mode", "expected one of 'a', 'b', got 'c'"),
    ("enabled: 1\n", "enabled", "expected true/false"),
    ("name: 3\n", "name", "expected a string"),
    ("xy_m: [1]\n", "xy_m", "expected 2 values, got 1"),
    ("xy_m: 1\n", "xy_m", "expected a list of 2 values"),
    ("xy_m: [1, x]\n", "xy_m[1]", "expected a number, got 'x'"),
    ("limit_m: .inf\n", "limit_m", "must be finite"),
    ("inner: {count: 1.5}\n", "inner.count", "expected an integer"),
    ("inner: {count: 0}\n", "inner.count", "must be >= 1, got 0"),
    ("inner: {sigma_m: -1}\n", "inner.sigma_m", "must be >= 0, got -1.0"),
    ("items: [{}, {count: 0}]\n", "items[1].count", "must be >= 1"),
    ("inner: [1]\n", "inner", "expected a mapping or a file path"),
    ("extra: true\n", "extra", "expected a mapping or a file path"),
    ("mode: b\nenabled: false\n", "<root>", "mode b needs on"),
    ("[1, 2]\n", "<root>", "expected a mapping"),
    ("inner: {count: 1\n", "yaml", "not valid YAML"),
])
def test_mistakes_name_file_and_field(tmp_path, text, fld, reason):
    with pytest.raises(InputError) as e:
        _load(tmp_path, text)
    assert e.value.path == str(tmp_path / "c.yaml")
    assert e.value.field == fld
    assert reason in e.value.reason
    assert str(e.value) == f"{e.value.path}: {fld}: {e.value.reason}"  # one line


def test_dict_source_and_missing_file(tmp_path):
    with pytest.raises(InputError) as e:
        load_params(Outer, {"inner": {"count": -1}})
    assert (e.value.path, e.value.field) == ("<dict>", "inner.count")
    with pytest.raises(InputError) as e:
        load_params(Outer, tmp_path / "none.yaml")
    assert (e.value.field, e.value.reason) == ("config", "file not found")


def test_presets_by_name(tmp_path):
    (tmp_path / "small.yaml").write_text("name: s\n")
    (tmp_path / "shared.yaml").write_text("")
    assert resolve_preset("small", tmp_path) == tmp_path / "small.yaml"
    assert resolve_preset(tmp_path / "x.yaml", tmp_path) == tmp_path / "x.yaml"  # a path
    with pytest.raises(InputError) as e:
        resolve_preset("big", tmp_path, hidden=("shared",))
    assert e.value.field == "preset" and e.value.reason.endswith("(presets: small)")


def test_check_params_names_the_nested_field():
    bad = Outer(items=(Inner(),))
    object.__setattr__(bad.items[0], "count", 0)  # as if built around __post_init__
    with pytest.raises(InputError) as e:
        check_params(bad, "here")
    assert (e.value.path, e.value.field) == ("here", "items[0].count")
    check_params(Outer())
