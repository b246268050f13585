"""Drive mode's layout: the wall sections along which the base drives while the arm
servoes the detector on the row (``mode = "drive"``).

The base drives parallel to the wall with the wall on its right (heading along the
wall's direction, whose left is the room), its centre ``standoff + detector_side`` from
the face, the detector ``detector_ahead`` ahead of ``base_link`` and ``detector_side`` to
its right, facing the wall. A section is a maximal run of detector positions along the
wall where the base footprint (grown by ``clearance``) is free in the map; sections
shorter than ``min_length`` are dropped, and each is trimmed until the base can turn in
place at both ends (they are navigation goals, and a pose the base cannot turn at is
only reached by docking along arcs). Corners (where the chassis would meet the next
wall), obstacles and short walls thus fall outside every section: their points are left
to the sweep stations (the fallback), which run after the sections.

Rows are passes along the whole section, alternating direction (the base reverses: no
turn in place between rows). The alternative, a vertical zig-zag while the base creeps,
moves the UR5 through its whole band every column (the arm's wrist reverses every
``spacing``) and keeps the base below 2 cm/s, so with the band's 12 rows and the UR5's
acceleration limits it is slower than passes at the sweep speed; see
docs/scan_mission.md ("Drive mode") for the measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import msgspec
import numpy as np

from amber.common.geometry import SE2
from amber.common.messages.mission import MissionSpec
from amber.common.params import require
from amber.services.scan_mission.scan_points import ScanPoint, Wall, detector_pose

FloatArray = np.ndarray


class DriveConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Drive-mode layout (m).

    Attributes:
        detector_ahead: The detector's position ahead of ``base_link`` while driving, m
            (ahead of the pedestal, where the UR5 reaches the whole band to the side).
        detector_side: The detector's distance to the right of ``base_link``, m.
        clearance: Base footprint margin kept free in the map along a section, m.
        step: Sampling step of the free-space check along the wall, m.
        min_length: Shorter sections are left to the sweep stations, m.
        arm_ahead: The footprint shifted this far ahead must be free too, m: reaching to
            the side, the UR5's elbow and forearm stand ahead of the detector, so a
            section ends that much before a wall or obstacle ahead.
    """

    detector_ahead: float = 0.55
    detector_side: float = 0.6
    clearance: float = 0.08
    step: float = 0.05
    min_length: float = 1.0
    arm_ahead: float = 0.35

    def __post_init__(self) -> None:
        for name in ("detector_side", "step", "min_length"):
            require(getattr(self, name) > 0, name, "must be > 0")
        require(self.clearance >= 0, "clearance", "must be >= 0")
        require(self.arm_ahead >= 0, "arm_ahead", "must be >= 0")


@dataclass
class DrivePass:
    """One drivable wall section.

    Attributes:
        wall_id: The wall.
        u_start, u_end: Detector range along the wall, m (``u_start < u_end``).
        offset: Base centre's distance from the wall face, m.
        ahead: The detector's position ahead of ``base_link``, m.
        point_ids: The planned points inside the range (every row).
    """

    wall_id: int
    u_start: float
    u_end: float
    offset: float
    ahead: float
    point_ids: list[int] = field(default_factory=list)

    def base_pose(self, wall: Wall, u: float) -> SE2:
        """Base pose (``map``) with the detector at ``u`` along the wall."""
        xy = np.asarray(wall.start) + (u - self.ahead) * wall.direction + self.offset * wall.normal
        d = wall.direction
        return SE2(float(xy[0]), float(xy[1]), math.atan2(float(d[1]), float(d[0])))

    def tool_pose(self, wall: Wall, u: float, v: float, standoff: float) -> FloatArray:
        """Detector pose (4×4, ``map``) at ``u`` along the wall, ``v`` high, facing it."""
        xy = np.asarray(wall.start) + u * wall.direction + standoff * wall.normal
        return detector_pose(np.array([xy[0], xy[1], v]), -wall.normal)

    def to_json(self) -> list[object]:
        """JSON-able form (the store's plan)."""
        return [self.wall_id, self.u_start, self.u_end, self.offset, self.ahead, self.point_ids]

    @classmethod
    def from_json(cls, data: list[object]) -> DrivePass:
        """Inverse of :meth:`to_json`."""
        wall_id, u0, u1, offset, ahead, ids = data
        assert isinstance(ids, list)
        return cls(
            int(str(wall_id)),
            float(str(u0)),
            float(str(u1)),
            float(str(offset)),
            float(str(ahead)),
            [int(i) for i in ids],
        )


def plan_passes(
    is_free: object,
    turnable: object,
    walls: list[Wall],
    points: list[ScanPoint],
    spec: MissionSpec,
    config: DriveConfig | None = None,
) -> list[DrivePass]:
    """The drivable sections of the walls that have points.

    ``is_free(pose: SE2, clearance: float) -> bool`` says whether the base footprint grown
    by the clearance is free in the map at a pose (the station planner's check);
    ``turnable(pose: SE2) -> bool`` whether the base can turn in place there.
    """
    assert callable(is_free) and callable(turnable)
    c = config or DriveConfig()
    offset = spec.standoff + c.detector_side
    by_wall: dict[int, list[ScanPoint]] = {}
    for p in points:
        by_wall.setdefault(p.wall_id, []).append(p)
    passes: list[DrivePass] = []
    for wall in walls:
        mine = by_wall.get(wall.wall_id)
        if not mine:
            continue
        lo = min(p.u for p in mine)
        hi = max(p.u for p in mine)
        us = np.arange(lo, hi + 1e-9, c.step)
        probe = DrivePass(wall.wall_id, lo, hi, offset, c.detector_ahead)
        free = [
            bool(is_free(probe.base_pose(wall, float(u)), c.clearance))
            and bool(is_free(probe.base_pose(wall, float(u) + c.arm_ahead), c.clearance))
            for u in us
        ]
        run_start: float | None = None
        for u, ok in zip([*us, math.inf], [*free, False], strict=True):
            if ok and run_start is None:
                run_start = float(u)
            elif not ok and run_start is not None:
                end = float(u) - c.step if math.isfinite(u) else float(us[-1])
                while end - run_start >= c.min_length and not turnable(
                    probe.base_pose(wall, run_start)
                ):
                    run_start += c.step
                while end - run_start >= c.min_length and not turnable(probe.base_pose(wall, end)):
                    end -= c.step
                if end - run_start >= c.min_length:
                    ids = [p.point_id for p in mine if run_start - 1e-9 <= p.u <= end + 1e-9]
                    passes.append(
                        DrivePass(wall.wall_id, run_start, end, offset, c.detector_ahead, ids)
                    )
                run_start = None
    return passes
