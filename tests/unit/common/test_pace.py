"""The holder's side of a pace hold: one hold message on entry, renewals while the work
runs, one release on exit; nested and concurrent holds share one; a failing bus never
fails the work."""

from __future__ import annotations

import threading

import pytest

from amber.common.errors import ConfigError
from amber.common.messages.core import PaceHold
from amber.common.pace import PaceHolder


class Outbox:
    """Records what the holder publishes; ``renewed`` is set at the first renewal."""

    def __init__(self) -> None:
        self.messages: list[PaceHold] = []
        self.renewed = threading.Event()
        self.lock = threading.Lock()

    def put(self, message: PaceHold) -> None:
        with self.lock:
            self.messages.append(message)
            if sum(m.holding for m in self.messages) >= 2:
                self.renewed.set()


def test_a_hold_publishes_hold_then_release_with_its_source_and_lease() -> None:
    out = Outbox()
    holder = PaceHolder(out.put, "arm_planner", lambda: 12.5, lease_s=60.0)
    with holder.hold():
        assert holder.holding
        assert [m.holding for m in out.messages] == [True]
    assert not holder.holding
    assert [m.holding for m in out.messages] == [True, False]
    assert {m.source for m in out.messages} == {"arm_planner"}
    assert {m.lease_s for m in out.messages} == {60.0}
    assert {m.stamp for m in out.messages} == {12.5}


def test_nested_holds_send_one_hold_and_one_release() -> None:
    out = Outbox()
    holder = PaceHolder(out.put, "scan_mission", lambda: 0.0, lease_s=60.0)
    with holder.hold():
        with holder.hold():
            pass
        assert holder.holding  # the inner release must not end the outer hold
    assert [m.holding for m in out.messages] == [True, False]


def test_a_long_hold_is_renewed_before_its_lease_lapses() -> None:
    out = Outbox()
    holder = PaceHolder(out.put, "arm_planner", lambda: 0.0, lease_s=0.05)
    with holder.hold():
        # the renewer sends every half lease: wait for it (bounded), not for a fixed time
        assert out.renewed.wait(timeout=5.0)
    sent = [m.holding for m in out.messages]
    assert sent[-1] is False and sent.count(False) == 1
    # no renewal after the release
    assert all(sent[:-1])


def test_a_failing_bus_never_fails_the_work() -> None:
    def broken(_message: PaceHold) -> None:
        raise RuntimeError("session closed")

    holder = PaceHolder(broken, "arm_planner", lambda: 0.0)
    with holder.hold():
        result = 6 * 7
    assert result == 42
    assert holder.failed == 2 and holder.sent == 0


def test_holds_from_several_threads_share_one_and_end_once() -> None:
    out = Outbox()
    holder = PaceHolder(out.put, "scan_mission", lambda: 0.0, lease_s=60.0)
    entered = threading.Barrier(4)
    leave = threading.Event()

    def work() -> None:
        with holder.hold():
            entered.wait(timeout=5.0)
            leave.wait(timeout=5.0)

    threads = [threading.Thread(target=work) for _ in range(3)]
    for thread in threads:
        thread.start()
    entered.wait(timeout=5.0)  # all three inside their hold
    assert [m.holding for m in out.messages] == [True]
    leave.set()
    for thread in threads:
        thread.join(timeout=5.0)
    assert [m.holding for m in out.messages] == [True, False]


def test_a_release_without_a_hold_and_a_bad_lease_are_errors() -> None:
    holder = PaceHolder(lambda _m: None, "x", lambda: 0.0)
    with pytest.raises(RuntimeError, match="released more often"):
        holder.release()
    with pytest.raises(ConfigError, match="lease"):
        PaceHolder(lambda _m: None, "x", lambda: 0.0, lease_s=0.0)
