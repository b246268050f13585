"""Request/reply messages of the localization service.

* ``<robot>/localization/srv/set_pose``: :class:`SetPoseRequest` → :class:`SetPoseReply`
  (or an error reply ``invalid_pose`` naming the problem).
* ``<robot>/localization/srv/map``: no payload → ``OccupancyGrid``.
"""

from __future__ import annotations

import msgspec

from amber.common.messages._base import FrameId, Message, NonNegative, Text
from amber.common.messages.core import Covariance6, Pose, zero_covariance


class SetPoseRequest(Message, kw_only=True):
    """Set the filter's pose (like ROS ``initialpose``), or start global localisation.

    Attributes:
        frame_id: Frame of ``pose``; must be ``map`` (or empty, meaning ``map``).
        pose: Base pose in ``map``; the orientation must be a rotation about z.
        covariance: 6×6 row-major over (x, y, z, roll, pitch, yaw); only the (x, y, yaw)
            block is used and it must be symmetric positive semi-definite. All zeros means
            the service's default spread (0.25 m, 0.25 m, 0.15 rad std dev).
        global_: On the wire ``global``: ignore ``pose`` and spread particles uniformly
            over the map's free space.
    """

    frame_id: FrameId = "map"
    pose: Pose = msgspec.field(default_factory=Pose)
    covariance: Covariance6 = msgspec.field(default_factory=zero_covariance)
    global_: bool = msgspec.field(default=False, name="global")


class SetPoseReply(Message, kw_only=True):
    """Accepted set_pose: the particle count drawn and a note."""

    particles: int = 0
    mode: FrameId = "pose"
    stamp: NonNegative = 0.0
    detail: Text = ""


__all__ = ["SetPoseReply", "SetPoseRequest"]
