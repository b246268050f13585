"""A one-slot mailbox between a Zenoh callback and a worker thread.

A node that processes the latest sensor message (a scan) on its own thread keeps only
the newest one: a message that arrives before the previous one was taken replaces it
and is counted as dropped, so a slow consumer falls behind by at most one message
instead of queueing a backlog.
"""

from __future__ import annotations

import threading
from typing import Generic, TypeVar

T = TypeVar("T")


class LatestSlot(Generic[T]):
    """Holds at most one unprocessed value; ``put`` replaces it (counting the drop)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._value: T | None = None
        self.dropped = 0
        """Values replaced before anyone took them."""
        self.closed = False

    def put(self, value: T) -> None:
        """Store ``value`` (from any thread), replacing an untaken one."""
        with self._cond:
            if self._value is not None:
                self.dropped += 1
            self._value = value
            self._cond.notify_all()

    def get(self, timeout: float) -> T | None:
        """Take the value, waiting up to ``timeout`` wall s; None if none came or closed."""
        with self._cond:
            if self._value is None and not self.closed:
                self._cond.wait(timeout)
            value, self._value = self._value, None
            return value

    def close(self) -> None:
        """Wake a waiting :meth:`get` for good (the node is stopping)."""
        with self._cond:
            self.closed = True
            self._cond.notify_all()
