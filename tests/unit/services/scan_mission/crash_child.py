"""Child process of the crash test: runs a stored mission with the fakes until killed.

Usage: ``python -m scan_mission.crash_child DB MISSION_ID`` with ``tests/unit/services``
on ``sys.path``.
"""

from __future__ import annotations

import sys

from amber.common.geometry import SE2
from amber.services.scan_mission.runner import MissionRunner
from amber.services.scan_mission.store import ResultsStore
from amber.services.sim.radiation import PointSource

from .fakes import FakeRobot, fakes

ROOM = [(0.0, 0.0), (3.0, 0.0), (3.0, 2.4), (0.0, 2.4)]


def main() -> int:
    db, mission_id = sys.argv[1], sys.argv[2]
    robot = FakeRobot(
        outline=ROOM, sources=[PointSource((3.03, 1.2, 0.9), 5.0)], pose=SE2(1.5, 1.2, 0.0)
    )
    with ResultsStore(db) as store:
        state = MissionRunner(store, mission_id, **fakes(robot)).run()  # type: ignore[arg-type]
    print(state)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
