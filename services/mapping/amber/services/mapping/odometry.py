"""Wheel odometry history that knows when its ``odom`` frame restarted. No bus."""

from __future__ import annotations

import math
import threading

from amber.common.geometry import SE2
from amber.common.history import StampedHistory, interpolate_se2


class OdometryFrames:
    """Odometry poses (``odom`` frame) by stamp, with the count of frame restarts.

    A new ``Odometry.epoch`` means the driver restarted and its ``odom`` frame with it:
    the history is dropped (a pose is never interpolated or differenced across two
    frames) and :attr:`restarts` goes up. :meth:`at` returns a pose together with the
    restart count of its frame, read atomically, so a consumer that sees the count change
    knows that this pose is the first it gets in the new frame.

    Args:
        keep_s: History kept, sim s.
    """

    def __init__(self, keep_s: float) -> None:
        self.history: StampedHistory[SE2] = StampedHistory(interpolate_se2, keep_s=keep_s)
        self._lock = threading.Lock()
        self.epoch: int | None = None
        self.restarts = 0

    def add(self, stamp: float, epoch: int, pose: SE2) -> bool:
        """Buffer one pose (stamp in sim s); True if it starts a new frame."""
        with self._lock:
            restarted = self.epoch is not None and epoch != self.epoch
            if restarted:
                self.history.clear()
                self.restarts += 1
            self.epoch = epoch
            self.history.add(stamp, pose)
            return restarted

    @property
    def newest_stamp(self) -> float:
        """Stamp of the newest pose, sim s (−inf if none)."""
        return self.history.newest_stamp

    def at(self, stamp: float) -> tuple[SE2 | None, int]:
        """(pose at ``stamp``, interpolated or the newest if ``stamp`` is later; None if
        the history starts after ``stamp``) and the restart count of its frame."""
        with self._lock:
            return self.history.at(stamp, after=math.inf), self.restarts
