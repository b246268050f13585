"""Shared worlds for the sim's unit tests."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from amber.common.world import World, load_world, parse_world

ROOT = Path(__file__).resolve().parents[4]


def room_world(obstacles: list[dict[str, Any]] | None = None, **extra: Any) -> World:
    """A 6 × 5 m rectangular room, optionally with obstacles (a fresh World)."""
    data: dict[str, Any] = {
        "name": "test_room",
        "room": {
            "outline": [[0.0, 0.0], [6.0, 0.0], [6.0, 5.0], [0.0, 5.0]],
            "attenuation_per_m": 15.0,
        },
        "robot": {"start": [3.0, 2.5, 0.0]},
        "obstacles": obstacles or [],
        **extra,
    }
    return parse_world(data)


@pytest.fixture
def default_room() -> World:
    """The shipped default room."""
    return load_world(ROOT / "worlds/default_room.toml")
