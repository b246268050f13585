"""Service health: a liveliness token and a 1 Hz status message.

Every service declares ``<robot>/<service>/alive`` once it is ready to serve (its
state first becomes ``ok`` or ``degraded``) until it stops, and publishes a
:class:`~amber.common.messages.core.Status` on ``<robot>/<service>/status`` once per
wall second: state, last error, and the rates it measures (:class:`RateMeter`).
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from typing import Any

import zenoh

from amber.common.bus import TypedPublisher, decode_errors
from amber.common.keys import Keys
from amber.common.messages.core import Status


class RateMeter:
    """Counts events and reports their rate over a sliding window (wall clock).

    ``window_s`` is the averaging window, s.
    """

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._times: deque[float] = deque()
        self._lock = threading.Lock()

    def tick(self) -> None:
        """Record one event now."""
        now = time.monotonic()
        with self._lock:
            self._times.append(now)
            self._trim(now)

    def _trim(self, now: float) -> None:
        while self._times and now - self._times[0] > self.window_s:
            self._times.popleft()

    def rate(self) -> float:
        """Events per wall second over the window, Hz."""
        with self._lock:
            self._trim(time.monotonic())
            return len(self._times) / self.window_s


class Health:
    """Liveliness token + status publisher of one service.

    Use as a context manager; ``state``, ``last_error`` and ``meters`` may be updated at
    any time by the service.
    """

    def __init__(
        self, session: zenoh.Session, keys: Keys, service: str, *, period_s: float = 1.0
    ) -> None:
        self.service = service
        self._session = session
        self._alive_key = keys.alive(service)
        self._token: Any = None
        self._state = "starting"
        self.last_error = ""
        self.meters: dict[str, RateMeter] = {}
        self.sim_time = 0.0
        self._period_s = period_s
        self._publisher = TypedPublisher(session, keys.status(service), Status)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"health:{service}", daemon=True)

    @property
    def state(self) -> str:
        """``starting`` | ``ok`` | ``degraded`` | ``error`` | ``stopping``."""
        return self._state

    @state.setter
    def state(self, value: str) -> None:
        self._state = value
        # The liveliness token means "ready to serve": it is declared only once the
        # node has set up its queryables and reports ok/degraded, so the supervisor
        # never starts a dependant against a service that cannot answer yet.
        if value in ("ok", "degraded") and self._token is None:
            self._token = self._session.liveliness().declare_token(self._alive_key)

    def meter(self, name: str) -> RateMeter:
        """The rate meter named ``name`` (created on first use)."""
        if name not in self.meters:
            self.meters[name] = RateMeter()
        return self.meters[name]

    def error(self, message: str) -> None:
        """Record an error message (shown in status)."""
        self.last_error = message

    def snapshot(self) -> Status:
        """The current status message."""
        last_error = self.last_error or decode_errors.last_error
        return Status(
            stamp=max(0.0, self.sim_time),
            frame_id="",
            service=self.service,
            state=self.state,  # type: ignore[arg-type]
            last_error=last_error[:4000],
            rates={name: round(meter.rate(), 2) for name, meter in list(self.meters.items())[:64]},
            pid=os.getpid(),
            wall_time=time.time(),
        )

    def __enter__(self) -> Health:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.state = "stopping"
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._publisher.put(self.snapshot())
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._publisher.put(self.snapshot())
            except Exception:  # the session may be closing
                return
            self._stop.wait(self._period_s)
