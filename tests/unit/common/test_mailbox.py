"""The one-slot mailbox keeps the newest value and counts what it replaced."""

from __future__ import annotations

import threading

from amber.common.mailbox import LatestSlot


def test_newest_value_wins_and_replaced_ones_are_counted() -> None:
    slot: LatestSlot[int] = LatestSlot()
    for value in (1, 2, 3):
        slot.put(value)
    assert slot.get(timeout=0.0) == 3
    assert slot.dropped == 2
    assert slot.get(timeout=0.0) is None


def test_get_waits_for_a_value_from_another_thread() -> None:
    slot: LatestSlot[str] = LatestSlot()
    waiting = threading.Event()

    def produce() -> None:
        waiting.wait(5.0)
        slot.put("scan")

    thread = threading.Thread(target=produce)
    thread.start()
    waiting.set()
    assert slot.get(timeout=5.0) == "scan"
    thread.join()
    assert slot.dropped == 0


def test_close_wakes_a_waiting_consumer() -> None:
    slot: LatestSlot[int] = LatestSlot()
    result: list[int | None] = []
    consumer = threading.Thread(target=lambda: result.append(slot.get(timeout=30.0)))
    consumer.start()
    slot.close()
    consumer.join(timeout=5.0)
    assert not consumer.is_alive() and result == [None]
