"""Base types for wire messages: constrained scalars and the versioned Struct base.

Every message is a :class:`msgspec.Struct` encoded as a MessagePack *map* with field
names, so any MessagePack client can read it. Decoding validates in C: types, finite
floats where a finite value is required (NaN and ±inf fail the range check), value
ranges, array lengths, unknown fields and the schema version.
"""

from __future__ import annotations

from typing import Annotated

import msgspec
from msgspec import Meta

#: Schema version carried by every message; a decoder rejects any other value.
SCHEMA_VERSION = 1

#: Largest magnitude accepted for a "finite" float. Rejects NaN and ±inf.
FINITE_LIMIT = 1.0e12

Finite = Annotated[float, Meta(ge=-FINITE_LIMIT, le=FINITE_LIMIT)]
"""A float that must be finite (NaN/inf rejected on decode)."""

NonNegative = Annotated[float, Meta(ge=0.0, le=FINITE_LIMIT)]
"""A finite float ≥ 0."""

Positive = Annotated[float, Meta(gt=0.0, le=FINITE_LIMIT)]
"""A finite float > 0."""

Stamp = Annotated[float, Meta(ge=0.0, le=FINITE_LIMIT)]
"""Simulation time in seconds (≥ 0)."""

FrameId = Annotated[str, Meta(max_length=64)]
"""Name of a coordinate frame (REP-105: ``map``, ``odom``, ``base_link``, ...)."""

Name = Annotated[str, Meta(max_length=128)]
"""A short identifier (joint name, service name, goal id)."""

Text = Annotated[str, Meta(max_length=4096)]
"""Free text such as an error message."""

Version = Annotated[int, Meta(ge=SCHEMA_VERSION, le=SCHEMA_VERSION)]

#: Array length limits. Generous for real data, small enough to refuse a memory bomb.
MAX_BEAMS = 8192
MAX_JOINTS = 32
MAX_TRAJECTORY_POINTS = 100_000
MAX_PATH_POSES = 200_000
MAX_POINTS = 1_000_000
MAX_GRID_CELLS = 25_000_000
MAX_ITEMS = 100_000


def finite_list(max_length: int) -> object:
    """Annotated ``list[float]`` type of finite values with a length limit."""
    return Annotated[list[Finite], Meta(max_length=max_length)]


class Message(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Base of every wire message.

    ``version`` is the schema version; decoders reject unknown versions so a
    newer sender fails loudly instead of being misread.
    """

    version: Version = SCHEMA_VERSION


class Stamped(Message, kw_only=True):
    """A message with a header: ``stamp`` (sim seconds) and ``frame_id``."""

    stamp: Stamp = 0.0
    frame_id: FrameId = ""
