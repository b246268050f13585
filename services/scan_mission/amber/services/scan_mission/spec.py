"""Mission specs from TOML/JSON files or mappings, validated.

The schema itself is :class:`amber.common.messages.mission.MissionSpec`; this module turns
user input into it with errors that name the offending key.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import msgspec

from amber.common.errors import ConfigError
from amber.common.messages.mission import MissionSpec


def spec_from_mapping(data: Mapping[str, Any], *, source: str = "<spec>") -> MissionSpec:
    """Validate a plain mapping (e.g. parsed TOML) as a mission spec.

    Raises:
        ConfigError: naming ``source`` and the offending key.
    """
    try:
        return msgspec.convert(dict(data), MissionSpec)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {exc}") from exc


def load_spec(path: str | Path) -> MissionSpec:
    """Load a ``.toml`` or ``.json`` mission spec file.

    Raises:
        ConfigError: unreadable file, bad syntax or invalid values (the key is named).
    """
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{file}: cannot read: {exc}") from exc
    try:
        data = json.loads(text) if file.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{file}: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{file}: a mission spec must be a table/object")
    return spec_from_mapping(data, source=str(file))
