"""One stamped history buffer: recent values by sim stamp, looked up at a stamp.

What tf2's buffer does for transforms, for any value: odometry poses for pairing with a
scan (localisation), the localised pose at a reading's stamp (mission), the joints when a
cloud was taken (arm planner), the odometry that brings a late map pose forward (base
planner). Semantics every user shares:

* stamps only grow; a stamp going backwards means the sim was reset, and the history
  starts over (``resets`` counts it);
* an equal stamp replaces the newest value (a re-sent message is not a zero-length step);
* the history keeps at most ``capacity`` values and nothing older than ``keep_s`` before
  the newest;
* :meth:`at` interpolates between the two values around a stamp (with the interpolation
  given at construction), clamps to the ends within ``before`` / ``after`` s of them and
  answers None farther out; :meth:`nearest` takes the value closest in time;
* :meth:`wait_for` blocks until a value at or after a stamp has arrived.

Thread-safe: producers are subscriber callbacks, consumers control loops.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from collections.abc import Callable
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from amber.common.geometry import SE2, wrap_angle

T = TypeVar("T")

Interpolate = Callable[[T, T, float], T]
"""``(a, b, f) -> value`` a fraction ``f`` in [0, 1] of the way from ``a`` to ``b``."""


def interpolate_se2(a: SE2, b: SE2, f: float) -> SE2:
    """Linear in x, y and along the shorter way round in yaw (result wrapped)."""
    return SE2(
        a.x + f * (b.x - a.x),
        a.y + f * (b.y - a.y),
        wrap_angle(a.yaw + f * wrap_angle(b.yaw - a.yaw)),
    )


def interpolate_array(
    a: NDArray[np.float64], b: NDArray[np.float64], f: float
) -> NDArray[np.float64]:
    """Element-wise linear (joint positions, rad)."""
    return a + f * (b - a)


class StampedHistory(Generic[T]):
    """Recent values by sim stamp (see module docstring).

    Args:
        interpolate: How to blend two neighbours; None means step (the older one).
        capacity: Most values kept.
        keep_s: Values older than this before the newest are dropped, s (inf: none).
    """

    def __init__(
        self,
        interpolate: Interpolate[T] | None = None,
        *,
        capacity: int = 1000,
        keep_s: float = math.inf,
    ) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self._interpolate = interpolate
        self.keep_s = keep_s
        self._stamps: deque[float] = deque(maxlen=capacity)
        self._values: deque[T] = deque(maxlen=capacity)
        self._cond = threading.Condition()
        self.resets = 0

    def __len__(self) -> int:
        with self._cond:
            return len(self._stamps)

    def add(self, stamp: float, value: T) -> None:
        """Append ``value`` at ``stamp`` (sim s)."""
        with self._cond:
            if self._stamps and stamp < self._stamps[-1]:
                self._stamps.clear()
                self._values.clear()
                self.resets += 1
            if self._stamps and stamp == self._stamps[-1]:
                self._values[-1] = value
            else:
                self._stamps.append(stamp)
                self._values.append(value)
            while self._stamps[0] < stamp - self.keep_s:
                self._stamps.popleft()
                self._values.popleft()
            self._cond.notify_all()

    def clear(self) -> None:
        """Forget everything (not counted as a reset)."""
        with self._cond:
            self._stamps.clear()
            self._values.clear()

    def newest(self) -> tuple[float, T] | None:
        """(stamp, value) of the newest value, or None if empty."""
        with self._cond:
            return (self._stamps[-1], self._values[-1]) if self._stamps else None

    @property
    def newest_stamp(self) -> float:
        """Stamp of the newest value, −inf if empty."""
        with self._cond:
            return self._stamps[-1] if self._stamps else -math.inf

    def at(self, stamp: float, *, before: float = 0.0, after: float = 0.0) -> T | None:
        """The value at ``stamp``: interpolated inside the history, the end value within
        ``before`` s before the oldest or ``after`` s past the newest, else None."""
        with self._cond:
            if not self._stamps:
                return None
            first, last = self._stamps[0], self._stamps[-1]
            if stamp < first:
                return self._values[0] if stamp >= first - before else None
            if stamp >= last:
                return self._values[-1] if stamp <= last + after else None
            stamps = list(self._stamps)
            i = bisect.bisect_right(stamps, stamp)
            t0, t1 = stamps[i - 1], stamps[i]
            v0, v1 = self._values[i - 1], self._values[i]
        if self._interpolate is None:
            return v0
        return self._interpolate(v0, v1, (stamp - t0) / (t1 - t0))

    def nearest(self, stamp: float) -> T | None:
        """The value whose stamp is closest to ``stamp`` (the older on a tie), or None."""
        with self._cond:
            if not self._stamps:
                return None
            stamps = list(self._stamps)
            i = bisect.bisect_left(stamps, stamp)
            candidates = [k for k in (i - 1, i) if 0 <= k < len(stamps)]
            best = min(candidates, key=lambda k: abs(stamps[k] - stamp))
            return self._values[best]

    def wait_for(self, stamp: float, timeout: float) -> bool:
        """Block until a value at or after ``stamp`` arrived (True), or ``timeout`` wall s
        passed (False)."""
        with self._cond:
            return self._cond.wait_for(
                lambda: bool(self._stamps) and self._stamps[-1] >= stamp, timeout
            )
