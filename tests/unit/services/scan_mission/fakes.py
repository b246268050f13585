"""Fake base, arm, sensors, kinematics and clock for runner tests (no bus, no sim).

The fake robot lives in a polygon room: the base teleports to navigation goals, the
arm puts the detector exactly where asked unless a rule forbids it, the lidar ray-casts
the room, and the detector samples Poisson counts from :mod:`amber.services.sim.radiation`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from amber.common.codec import encode
from amber.common.geometry import SE2, se2_to_matrix3d
from amber.common.messages.base_planner import NavigateGoal
from amber.common.messages.core import JointState, LaserScan, RadiationReading
from amber.common.robot import ARM_JOINTS, MOUNTS
from amber.services.scan_mission.errors import DependencyUnavailable, MoveFailed
from amber.services.scan_mission.runner import MoveTiming, Tolerances
from amber.services.sim.radiation import PointSource, counts_to_dose_rate, dose_rate, sample_counts

from .synthetic import ray_scan


@dataclass
class FakeRobot:
    """Shared state of the fakes.

    Attributes:
        outline: Room polygon (CCW), m.
        sources: Radiation sources.
        pose: True base pose.
        localisation_error: Constant offset of the localised pose from the truth.
        localisation_jumps: Number of upcoming localised poses that are 4 m and 143° off
            (a filter that jumped to a wrong place).
        tool: Detector pose in base_link (4×4).
        now: Sim time, s.
        arm_refuses: Rule (detector position in map) → True if no arm move gets there.
        cartesian_refuses: Rule for the Cartesian planner only (RRT gets there).
        base_refuses: Rule (goal pose) → True if the base cannot get there.
        outage: Number of upcoming sensor calls that report the sensors unavailable.
        base_failures: Codes the next navigate calls fail with (one per call, popped
            first), e.g. ``localization_stale`` while the localisation lags.
        arm_failures: Codes the next arm moves fail with (one per call, popped first).
        stale_after_failure: Sim seconds each base failure costs (the planner's time).
        moves: Log of arm (planner, seed) attempts.
        navigations: Log of base goals.
        placed: True detector poses (map) after each successful arm move.
        last_arm_failed: Whether the latest arm move failed (a protective stop may have
            latched there, :class:`FakeSafety`).
    """

    outline: Sequence[tuple[float, float]]
    sources: Sequence[PointSource] = ()
    background: float = 0.1
    pose: SE2 = field(default_factory=lambda: SE2(1.0, 1.0, 0.0))
    localisation_error: SE2 = field(default_factory=lambda: SE2(0.0, 0.0, 0.0))
    localisation_jumps: int = 0
    tool: np.ndarray = field(default_factory=lambda: np.eye(4))
    now: float = 0.0
    arm_refuses: Callable[[np.ndarray], bool] = lambda _p: False
    cartesian_refuses: Callable[[np.ndarray], bool] = lambda _p: False
    base_refuses: Callable[[SE2], bool] = lambda _p: False
    outage: int = 0
    base_failures: list[str] = field(default_factory=list)
    arm_failures: list[str] = field(default_factory=list)
    stale_after_failure: float = 0.0
    moves: list[tuple[str, int]] = field(default_factory=list)
    navigations: list[SE2] = field(default_factory=list)
    placed: list[np.ndarray] = field(default_factory=list)
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(5))
    sweep_refuses: Callable[[np.ndarray], bool] = lambda _p: False
    sweeps: list[float] = field(default_factory=list)
    tool_log: list[tuple[float, np.ndarray]] = field(default_factory=list)
    last_arm_failed: bool = False

    def detector_in_map(self) -> np.ndarray:
        return np.asarray(se2_to_matrix3d(self.pose) @ self.tool)

    def set_tool(self, tool: np.ndarray) -> None:
        """The tool pose from now on (logged, so readings can look back in time)."""
        self.tool = np.array(tool)
        self.tool_log.append((self.now, self.tool.copy()))

    def tool_at(self, stamp: float) -> np.ndarray:
        """The tool pose (base_link) at sim time ``stamp``: the last logged one before it."""
        best = None
        for t, pose in self.tool_log:
            if t <= stamp + 1e-9:
                best = pose
            else:
                break
        return np.array(best if best is not None else self.tool)


class FakeBase:
    def __init__(self, robot: FakeRobot) -> None:
        self.robot = robot

    def navigate(self, pose: SE2, tolerances: Tolerances) -> None:
        # what the bus adapter sends must encode (numpy scalars do not)
        encode(NavigateGoal(goal=pose.to_pose(), xy_tolerance=tolerances.xy))
        self.robot.navigations.append(pose)
        if self.robot.base_failures:
            code = self.robot.base_failures.pop(0)
            self.robot.now += self.robot.stale_after_failure
            raise MoveFailed(f"navigate rejected: {code}: fake", code=code)
        if self.robot.base_refuses(pose):
            raise MoveFailed("no path to the goal")
        self.robot.now += pose.distance(self.robot.pose) / 0.5 + 2.0
        self.robot.pose = pose


class FakeArm:
    def __init__(self, robot: FakeRobot) -> None:
        self.robot = robot

    def move_to(
        self, tool_pose: np.ndarray, *, planner: str = "rrt_connect", ik_seed: int = 0
    ) -> None:
        self.robot.moves.append((planner, ik_seed))
        self.robot.last_arm_failed = True
        if self.robot.arm_failures:
            code = self.robot.arm_failures.pop(0)
            raise MoveFailed(f"{code}: fake", code=code)
        target = se2_to_matrix3d(self.robot.pose) @ tool_pose
        if self.robot.arm_refuses(target[:3, 3]):
            raise MoveFailed("IK: no solution")
        if planner == "cartesian" and self.robot.cartesian_refuses(target[:3, 3]):
            raise MoveFailed("cartesian path in collision")
        self.robot.last_arm_failed = False
        self.robot.now += 0.5
        self.robot.set_tool(tool_pose)
        self.robot.placed.append(self.robot.detector_in_map())

    def sweep(self, tool_poses: Sequence[np.ndarray], *, speed: float) -> MoveTiming | None:
        """Straight lines at ``speed`` through the poses, logged every 5 ms; stops before
        the first pose ``sweep_refuses`` (reporting how many it reached)."""
        self.robot.moves.append(("sweep", 0))
        self.robot.sweeps.append(speed)
        self.robot.last_arm_failed = True
        if self.robot.arm_failures:
            code = self.robot.arm_failures.pop(0)
            raise MoveFailed(f"{code}: fake", code=code)
        # The planner's time before the trajectory starts (the detector stands still).
        self.robot.now += 0.3
        reached = 0
        for pose in tool_poses:
            target = se2_to_matrix3d(self.robot.pose) @ pose
            if self.robot.sweep_refuses(target[:3, 3]) or self.robot.arm_refuses(target[:3, 3]):
                break
            start = self.robot.tool.copy()
            length = float(np.linalg.norm(pose[:3, 3] - start[:3, 3]))
            steps = max(1, math.ceil(length / speed / 0.005))
            for k in range(1, steps + 1):
                here = np.array(pose)
                here[:3, 3] = start[:3, 3] + (pose[:3, 3] - start[:3, 3]) * k / steps
                self.robot.now += length / speed / steps
                self.robot.set_tool(here)
            reached += 1
        if reached == 0:
            raise MoveFailed("cartesian path: no pose reached")
        self.robot.last_arm_failed = False
        # Arrival is confirmed from joint states after the trajectory's end (settling).
        self.robot.now += 0.3
        self.robot.placed.append(self.robot.detector_in_map())
        return MoveTiming(0.0, 0.0, 0.0, reached)

    def stow(self) -> None:
        self.robot.last_arm_failed = False
        self.robot.set_tool(np.eye(4))

    def retreat(self) -> None:
        self.robot.moves.append(("retreat", 0))
        self.robot.last_arm_failed = False
        self.robot.set_tool(np.eye(4))


class FakeSafety:
    """A protective stop latched by each failed arm move, one per fault text in ``stops``
    (the stop is seen by the first check after the failed move)."""

    def __init__(self, robot: FakeRobot, stops: list[str]) -> None:
        self.robot = robot
        self.stops = list(stops)
        self.latched: str | None = None
        self.unlocks = 0

    def protective_stop(self) -> str | None:
        if self.latched is None and self.stops and self.robot.last_arm_failed:
            self.latched = self.stops.pop(0)
            self.robot.last_arm_failed = False
        return self.latched

    def unlock(self) -> None:
        self.latched = None
        self.unlocks += 1


class FakeSensors:
    def __init__(self, robot: FakeRobot) -> None:
        self.robot = robot

    def _check(self) -> None:
        if self.robot.outage > 0:
            self.robot.outage -= 1
            raise DependencyUnavailable("localization pose is stale")

    def latest_scan(self) -> LaserScan | None:
        self._check()
        lidar = self.robot.pose * SE2(MOUNTS.lidar_xyz[0], MOUNTS.lidar_xyz[1], MOUNTS.lidar_yaw)
        ranges, angle_min, inc = ray_scan(
            self.robot.outline, lidar, beams=360, noise=0.005, seed=int(self.robot.now)
        )
        r = [float(v) if math.isfinite(v) else math.inf for v in ranges]
        return LaserScan(
            angle_min=angle_min,
            angle_max=angle_min + inc * (len(r) - 1),
            angle_increment=inc,
            range_min=0.05,
            range_max=8.0,
            ranges=r,
            stamp=self.robot.now,
        )

    def pose_at(self, stamp: float) -> SE2:
        self._check()
        if self.robot.localisation_jumps > 0:
            self.robot.localisation_jumps -= 1
            return self.robot.pose * SE2(4.0, 0.0, 2.5)
        return self.robot.pose * self.robot.localisation_error

    def joint_states(self) -> JointState:
        self._check()
        return JointState(name=list(ARM_JOINTS), position=[0.0] * 6, stamp=self.robot.now)

    def integrate_radiation(self, dwell_s: float) -> RadiationReading:
        self._check()
        where = self.robot.detector_in_map()[:3, 3]
        rate = float(
            dose_rate(
                where,
                self.robot.sources,
                background=self.robot.background,
                detector_radius=MOUNTS.detector_radius,
            )[0]
        )
        counts = sample_counts(rate, dwell_s, self.robot.rng)
        self.robot.now += dwell_s
        return RadiationReading(
            dose_rate_usv_h=counts_to_dose_rate(counts, dwell_s),
            counts=counts,
            dwell_s=dwell_s,
            stamp=self.robot.now,
        )

    def readings_between(self, start: float, end: float) -> list[RadiationReading]:
        """0.1 s readings ending every 0.1 s of ``[start, end]``, from the dose averaged
        over the tool's logged path in each window (advances the clock to ``end``)."""
        self._check()
        out = []
        t = math.floor(start * 10 + 1e-6) / 10 + 0.1
        while t <= end + 1e-9:
            if t - 0.1 >= start - 1e-9:
                where = np.array(
                    [
                        (se2_to_matrix3d(self.robot.pose) @ self.robot.tool_at(s))[:3, 3]
                        for s in np.linspace(t - 0.1, t, 6)[1:]
                    ]
                )
                rate = float(
                    np.mean(
                        dose_rate(
                            where,
                            self.robot.sources,
                            background=self.robot.background,
                            detector_radius=MOUNTS.detector_radius,
                        )
                    )
                )
                counts = sample_counts(rate, 0.1, self.robot.rng)
                out.append(
                    RadiationReading(
                        dose_rate_usv_h=counts_to_dose_rate(counts, 0.1),
                        counts=counts,
                        dwell_s=0.1,
                        stamp=float(t),
                    )
                )
            t += 0.1
        self.robot.now = max(self.robot.now, end)
        return out

    def joints_at(self, stamp: float) -> JointState:
        self._check()
        return JointState(name=list(ARM_JOINTS), position=[0.0] * 6, stamp=stamp)


class FakeKinematics:
    """'Measured' joints → the pose the fake arm really held at their stamp."""

    def __init__(self, robot: FakeRobot) -> None:
        self.robot = robot

    def detector_in_base(self, joint_state: JointState) -> np.ndarray:
        if joint_state.stamp >= self.robot.now - 1e-9:
            return np.array(self.robot.tool)
        return self.robot.tool_at(joint_state.stamp)


class FakeClock:
    def __init__(self, robot: FakeRobot) -> None:
        self.robot = robot

    def now(self) -> float:
        return self.robot.now


def fakes(robot: FakeRobot) -> dict[str, object]:
    """Keyword arguments for :class:`MissionRunner` built on ``robot``."""
    return {
        "base": FakeBase(robot),
        "arm": FakeArm(robot),
        "sensors": FakeSensors(robot),
        "kinematics": FakeKinematics(robot),
        "clock": FakeClock(robot),
    }
