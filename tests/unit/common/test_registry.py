"""Plugin slot registries: names in order, creation, clear errors."""

from __future__ import annotations

import pytest

from amber.common.errors import ConfigError
from amber.common.registry import Registry


def test_registry_creates_by_name_and_lists_names_in_order() -> None:
    slot: Registry[str] = Registry("greeter")
    slot.register("plain", lambda name: f"hello {name}")
    slot.register("loud", lambda name: f"HELLO {name.upper()}", note="needs caps")
    assert slot.names() == ("plain", "loud")
    assert slot.create("loud", "ada") == "HELLO ADA"
    assert slot.describe() == "plain, loud (needs caps)"
    with pytest.raises(ConfigError, match=r"unknown greeter 'quiet'; known: plain, loud \(needs"):
        slot.create("quiet", "ada")
    with pytest.raises(ValueError, match="already registered"):
        slot.register("plain", lambda name: name)
