"""Request/reply and actions over a real in-process Zenoh session (no network)."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest
import zenoh

from amber.common.bus import ActionClient, ActionServer, GoalHandle, QueryServer, call
from amber.common.errors import AmberError, RemoteError, ServiceUnavailable
from amber.common.keys import ActionKeys
from amber.common.messages import Ack, Twist
from amber.common.messages.actions import Progress
from amber.common.session import SessionOptions, open_session


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    with open_session(SessionOptions(mode="peer", connect=[], listen=[])) as s:
        yield s


def test_query_round_trip_and_error_codes(session: zenoh.Session) -> None:
    def handler(request: Twist) -> Ack:
        if request.linear_x > 1.0:
            raise AmberError("too fast", code="too_fast")
        return Ack(detail=f"{request.linear_x:.1f}")

    QueryServer(session, "t/srv/echo", Twist, handler)
    assert call(session, "t/srv/echo", Twist(linear_x=0.5), Ack).detail == "0.5"
    with pytest.raises(RemoteError) as info:
        call(session, "t/srv/echo", Twist(linear_x=2.0), Ack)
    assert info.value.code == "too_fast"
    # A malformed request gets an error reply and the server keeps serving.
    replies = list(
        session.get(
            "t/srv/echo",
            payload=b"\xc1junk",
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=2.0,
        )
    )
    assert replies and replies[0].err is not None
    assert call(session, "t/srv/echo", Twist(linear_x=0.1), Ack).ok


def test_no_service_times_out(session: zenoh.Session) -> None:
    with pytest.raises(ServiceUnavailable):
        call(session, "t/srv/nobody", None, Ack, timeout=0.3)


def test_action_accept_feedback_result_and_cancel(session: zenoh.Session) -> None:
    keys = ActionKeys.under("t/srv/act")
    release = threading.Event()

    def execute(handle: GoalHandle, feedback: object) -> Ack:
        assert callable(feedback)
        feedback(Progress(goal_id=handle.goal_id, fraction=0.5))
        while not release.is_set():
            if handle.cancel_requested.wait(0.01):
                raise AmberError("canceled", code="canceled")
        return Ack(detail="done")

    def validate(goal: Twist) -> None:
        if goal.linear_x < 0:
            raise AmberError("no reversing", code="invalid_goal")

    ActionServer(session, keys, Twist, Progress, execute, validate)
    client = ActionClient(session, keys, Ack)
    with pytest.raises(RemoteError) as info:
        client.send(Twist(linear_x=-1.0))
    assert info.value.code == "invalid_goal"

    first = client.send(Twist(linear_x=1.0))
    assert client.cancel(first).goal_id == first
    assert client.wait(first, timeout=10).state == "canceled"

    second = client.send(Twist(linear_x=1.0))
    release.set()
    status = client.wait(second, timeout=10)
    assert client.result(status).detail == "done"
    # The result stays fetchable by goal id.
    assert client.status(second).state == "succeeded"
    with pytest.raises(RemoteError) as unknown:
        client.status("nope")
    assert unknown.value.code == "unknown_goal"
