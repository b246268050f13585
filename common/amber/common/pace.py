"""The holder's side of a pace hold (``<robot>/sim/cmd/pace``, :class:`PaceHold`).

A service that computes while the robot stands waiting for the answer (the arm planner
planning a move, the mission estimating sources) holds the sim's pace for as long as it
works. The sim then paces at no more than its hold factor (real time by default), so
those waits cost the sim seconds they would cost a robot with this computer, not
``rtf`` times as many, and a mission's sim time no longer grows with the machine's load.

:class:`PaceHolder` is bus-agnostic: it is given the function that publishes one
message, so it is unit-testable without Zenoh. Holds nest (a counter) and are thread-safe;
while one is in force a timer thread renews it every half lease, and the last release
publishes ``holding=False`` at once. A holder that dies stops renewing and its hold lapses
after one lease.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from amber.common.errors import ConfigError
from amber.common.messages.core import PaceHold

log = logging.getLogger(__name__)

DEFAULT_LEASE_S = 2.0
"""Lease of each hold message, wall s: long enough that one lost renewal (sent every
half lease) does not let the hold lapse, short enough that a dead holder's ends soon."""


class PaceHolder:
    """Publishes ``source``'s pace hold while any :meth:`hold` block runs.

    Args:
        publish: Sends one :class:`PaceHold` (for example a typed publisher's ``put``).
            A send that raises is logged and counted (``failed``), never passed on: a
            lost hold only costs sim time, never the work it brackets.
        source: This holder's name on the bus (one hold per source at the sim).
        now: The holder's sim time, s (stamps the messages).
        lease_s: Lease of each message, wall s; renewed every ``lease_s / 2``.
    """

    def __init__(
        self,
        publish: Callable[[PaceHold], None],
        source: str,
        now: Callable[[], float],
        *,
        lease_s: float = DEFAULT_LEASE_S,
    ) -> None:
        if not lease_s > 0.0:
            raise ConfigError(f"pace hold lease must be > 0 wall s, got {lease_s}")
        self._publish = publish
        self.source = source
        self._now = now
        self.lease_s = lease_s
        self._depth = 0
        self._lock = threading.Lock()
        self._renewer: tuple[threading.Thread, threading.Event] | None = None
        self.sent = 0
        self.failed = 0

    @contextmanager
    def hold(self) -> Iterator[None]:
        """Hold the sim's pace for the block (nested blocks share one hold)."""
        self.acquire()
        try:
            yield
        finally:
            self.release()

    @property
    def holding(self) -> bool:
        """Whether a hold is in force."""
        with self._lock:
            return self._depth > 0

    def acquire(self) -> None:
        """Start (or nest into) the hold."""
        with self._lock:
            self._depth += 1
            if self._depth > 1:
                return
            self._send(holding=True)
            # Each hold has its own renewer and stop event: a quick release and re-acquire
            # never leaves an old renewer running.
            released = threading.Event()
            thread = threading.Thread(
                target=self._renew, args=(released,), name=f"pace-hold-{self.source}", daemon=True
            )
            self._renewer = (thread, released)
            thread.start()

    def release(self) -> None:
        """End one level of the hold; the last level tells the sim at once."""
        with self._lock:
            if self._depth == 0:
                raise RuntimeError("pace hold released more often than acquired")
            self._depth -= 1
            if self._depth > 0:
                return
            renewer, self._renewer = self._renewer, None
            if renewer is not None:
                renewer[1].set()
            self._send(holding=False)
        if renewer is not None:
            renewer[0].join()

    def _renew(self, released: threading.Event) -> None:
        while not released.wait(self.lease_s / 2.0):
            with self._lock:
                if released.is_set():
                    return
                self._send(holding=True)

    def _send(self, *, holding: bool) -> None:
        message = PaceHold(
            stamp=max(0.0, self._now()), source=self.source, holding=holding, lease_s=self.lease_s
        )
        try:
            self._publish(message)
        except Exception as exc:  # a closed session must not fail the work it brackets
            self.failed += 1
            log.debug("pace hold of %s not sent: %s", self.source, exc)
            return
        self.sent += 1
