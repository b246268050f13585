"""The robot's physical state on disk, so a restarted sim finds the robot where it was.

The sim is the robot's driver. A real driver that restarts finds the robot standing
where it stopped, with the clock still running; the simulated world would instead come
back at the world file's start pose, at t = 0, teleporting the robot and running time
backwards for every service. With ``--state-file`` the sim stores its clock, the base's
true pose and the arm's joints every :data:`SAVE_PERIOD_S` sim seconds (replaced
atomically: a kill -9 mid-write leaves the previous state) and a restart continues from
it: clock at the stored stamp plus one save period (so it never runs backwards past a
stamp already published), base and arm at rest where stored. The motion of the last
save period before the kill is lost (at most ~0.1 sim s of driving or arm travel).

The file belongs to one launch of the stack, like localisation's last pose: a new
launch starts from the world's start pose. It is the sim's own ground truth and is read
by nothing else. No bus here.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Annotated

import msgspec
from msgspec import Meta

#: Sim seconds between two stores of the state.
SAVE_PERIOD_S = 0.1

Finite = Annotated[float, Meta(ge=-1e9, le=1e9)]


class SimState(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """The stored state.

    Attributes:
        stamp: Sim time of the state, s.
        base: True base pose in ``map``: x, y (m), yaw (rad).
        arm: Arm joint positions, rad, in ``ARM_JOINTS`` order.
    """

    stamp: Annotated[float, Meta(ge=0.0, le=1e9)]
    base: Annotated[list[Finite], Meta(min_length=3, max_length=3)]
    arm: Annotated[list[Finite], Meta(min_length=6, max_length=6)]


def save_state(path: Path, state: SimState) -> None:
    """Atomically replace ``path`` with ``state``."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(msgspec.json.encode(state))
    os.replace(tmp, path)


def load_state(path: Path) -> SimState | None:
    """The stored state, or None if there is none or it is not a valid finite state."""
    try:
        state = msgspec.json.decode(path.read_bytes(), type=SimState)
    except (OSError, msgspec.DecodeError, msgspec.ValidationError):
        return None
    values = [state.stamp, *state.base, *state.arm]
    return state if all(math.isfinite(v) for v in values) else None
