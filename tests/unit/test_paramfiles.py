"""The shipped params files: one per service, every parameter, each documented, equal to
the typed defaults (so a default changed on one side only fails here)."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from amber.common.params import field_docs, flat_keys, load_params, read_toml, struct_keys
from amber.paramfiles import PARAMS_TYPES, default_file, params_type

ROOT = Path(__file__).resolve().parents[2]


def _structs(value: msgspec.Struct) -> list[msgspec.Struct]:
    out = [value]
    for name in value.__struct_fields__:
        child = getattr(value, name)
        if isinstance(child, msgspec.Struct):
            out += _structs(child)
    return out


@pytest.mark.parametrize("service", sorted(PARAMS_TYPES))
def test_shipped_file_is_complete_and_equals_the_defaults(service: str) -> None:
    path = ROOT / "config" / f"{service}.toml"
    cls = params_type(service)
    assert load_params(path, cls) == cls()
    assert flat_keys(read_toml(path)) == struct_keys(cls())
    assert path.read_text() == default_file(service), f"regenerate: amber params {service}"


@pytest.mark.parametrize("service", sorted(PARAMS_TYPES))
def test_every_parameter_has_a_doc(service: str) -> None:
    for struct in _structs(params_type(service)()):
        docs = field_docs(type(struct))
        missing = [f for f in struct.__struct_fields__ if not docs.get(f)]
        assert not missing, f"{type(struct).__name__}: no doc for {missing}"
