"""The params-file helper: typed loading, overrides, errors naming the file and the key."""

from __future__ import annotations

import argparse
from pathlib import Path

import msgspec
import pytest

from amber.common.errors import ConfigError
from amber.common.params import (
    add_params_args,
    dump_toml,
    field_docs,
    load_params,
    params_from_args,
    require,
)


class Inner(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A nested table."""

    speed: float = 0.5
    """Speed, m/s."""
    rates: tuple[float, ...] = (0.1, 0.2)
    """Rates, rad/s."""

    def __post_init__(self) -> None:
        require(self.speed > 0, "speed", "must be > 0")


class Outer(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Top level.

    Attributes:
        count: Items, from the Attributes section.
    """

    count: int = 3
    name: str = "astar"
    """A plugin name."""
    inner: Inner = msgspec.field(default_factory=Inner)
    """The inner table."""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "p.toml"
    path.write_text(text)
    return path


def test_missing_keys_keep_defaults_and_values_convert(tmp_path: Path) -> None:
    params = load_params(write(tmp_path, "count = 4\n[inner]\nspeed = 1\n"), Outer)
    assert params == Outer(count=4, inner=Inner(speed=1.0))
    assert isinstance(params.inner.speed, float)


@pytest.mark.parametrize(
    ("text", "key", "what"),
    [
        ("[inner]\nspeed = 'fast'\n", "inner.speed", "Expected `float`, got `str`"),
        ("[inner]\nspeed = -1.0\n", "inner.speed", "must be > 0"),
        ("[inner]\nsped = 1.0\n", "inner.sped", "unknown parameter"),
        ("cuont = 1\n", "cuont", "unknown parameter"),
        ("[inner]\nrates = [0.1, 'x']\n", "inner.rates.1", "Expected `float`"),
    ],
)
def test_errors_name_the_file_and_the_key(tmp_path: Path, text: str, key: str, what: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_params(path, Outer)
    assert str(info.value).startswith(f"{path}: {key}: ")
    assert what in str(info.value)


def test_syntax_error_and_missing_file_name_the_file(tmp_path: Path) -> None:
    path = write(tmp_path, "count = \n")
    with pytest.raises(ConfigError, match=f"{path}: not valid TOML.*line 1"):
        load_params(path, Outer)
    with pytest.raises(ConfigError, match=r"nope\.toml not found"):
        load_params(tmp_path / "nope.toml", Outer)


def test_direct_construction_checks_ranges_too() -> None:
    with pytest.raises(ConfigError, match="`speed` must be > 0"):
        Inner(speed=0.0)


def test_set_and_flags_override_the_file_in_that_order(tmp_path: Path) -> None:
    path = write(tmp_path, "count = 4\n[inner]\nspeed = 2.0\n")
    parser = argparse.ArgumentParser()
    add_params_args(parser, "svc")
    args = parser.parse_args(["--params", str(path), "--set", "inner.speed=3", "--set", "count=5"])
    params = params_from_args(args, "svc", Outer, {"count": 6, "name": None})
    assert (params.count, params.inner.speed, params.name) == (6, 3.0, "astar")
    bad = parser.parse_args(["--params", str(path), "--set", "inner.speed=-1"])
    with pytest.raises(ConfigError, match=f"{path}: inner.speed: must be > 0"):
        params_from_args(bad, "svc", Outer)


def test_absent_default_file_means_defaults(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    parser = argparse.ArgumentParser()
    add_params_args(parser, "svc")
    assert params_from_args(parser.parse_args([]), "svc", Outer) == Outer()
    (tmp_path / "config").mkdir()
    (tmp_path / "config" / "svc.toml").write_text("count = 9\n")
    assert params_from_args(parser.parse_args([]), "svc", Outer).count == 9


def test_dump_round_trips_with_every_doc(tmp_path: Path) -> None:
    value = Outer(count=7, inner=Inner(speed=0.25, rates=(1.0,)))
    text = dump_toml(value, "header")
    assert load_params(write(tmp_path, text), Outer) == value
    assert "# Items, from the Attributes section.\ncount = 7" in text
    assert "# Speed, m/s.\nspeed = 0.25" in text
    assert field_docs(Outer) == {
        "count": "Items, from the Attributes section.",
        "name": "A plugin name.",
        "inner": "The inner table.",
    }
