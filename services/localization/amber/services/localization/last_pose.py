"""The last localised pose on disk, so a restarted localisation resumes where the robot
is instead of at the operator's start pose (Nav2's AMCL keeps its last pose for the same
reason). No bus here.

The file belongs to one launch of the stack (the supervisor gives each launch its own
path), so a new sim run never inherits a pose from an old one. It is replaced
atomically (write to a temporary file, then ``os.replace``), so a kill -9 mid-write
leaves the previous pose, never a torn file.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class StoredPose:
    """A pose in ``map`` (m, m, rad) at sim time ``stamp`` (s)."""

    x: float
    y: float
    yaw: float
    stamp: float


def save_pose(path: Path, pose: StoredPose) -> None:
    """Atomically replace ``path`` with ``pose``."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"x": pose.x, "y": pose.y, "yaw": pose.yaw, "stamp": pose.stamp}))
    os.replace(tmp, path)


def load_pose(path: Path) -> StoredPose | None:
    """The stored pose, or None if there is none or it is not a valid finite pose."""
    try:
        data = json.loads(path.read_text())
        pose = StoredPose(
            float(data["x"]), float(data["y"]), float(data["yaw"]), float(data["stamp"])
        )
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not all(math.isfinite(v) for v in (pose.x, pose.y, pose.yaw, pose.stamp)):
        return None
    return pose
