"""Messages shared by every action (goal accepted, cancel, result by goal id)."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from amber.common.messages._base import Finite, Message, Name, NonNegative, Text


class GoalAccepted(Message, kw_only=True):
    """Reply to an accepted goal."""

    goal_id: Name


class CancelRequest(Message, kw_only=True):
    """Cancel the goal ``goal_id``."""

    goal_id: Name


class ResultRequest(Message, kw_only=True):
    """Fetch the state/result of ``goal_id``; the server waits up to ``wait_s`` (≤ 30 s) for it to end."""

    goal_id: Name
    wait_s: Annotated[float, Meta(ge=0.0, le=30.0)] = 0.0


class ActionStatus(Message, kw_only=True):
    """State of a goal; ``result`` is the encoded result message once it succeeded."""

    goal_id: Name
    state: Literal["accepted", "executing", "succeeded", "aborted", "canceled", "rejected"]
    error_code: Name = ""
    error_message: Text = ""
    result: bytes = b""


class Progress(Message, kw_only=True):
    """Generic feedback: goal id, fraction done and a note."""

    goal_id: Name = ""
    stamp: NonNegative = 0.0
    fraction: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.0
    detail: Text = ""
    values: Annotated[dict[Name, Finite], Meta(max_length=32)] = msgspec.field(default_factory=dict)
