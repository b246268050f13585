"""Planning ahead: the next move planned while the current one executes.

A mission asks for one arm move at a time and waits for each to arrive before it sends
the next, so every plan used to be sim time in which the arm stood still: the collision
world's refresh (the depth clouds integrated, the planning region relabelled) and the
planner's own work. Yet the next move is usually known before the current one ends:

* the caller says so: a move's goal may carry ``then`` (the goal it will send next if
  this move completes, e.g. the sweep after a transit to the sweep's start, or the stow
  after a station's last sweep);
* a sweep the planner cut short (a partial Cartesian path) is followed by a transit to
  the first pose it did not reach that the caller marked ``resumable``, by RRT-Connect
  (what the mission does after a cut).

While the trajectory executes, :class:`Lookahead` refreshes the collision world shortly
before its end (``lead``: the expected cost of that work in sim seconds) and plans those
successors from the trajectory's **planned** final joints. When the request arrives it is
served from the cache if it is the same goal (every field that shapes the plan equal)
and the measured start is within the arrival tolerance of the planned one. It is used as
it is if the collision world holds no obstacle it was not checked against (the occupancy
octree's obstacle version unchanged, the base's ``odom`` pose within ``base_shift_m`` /
``base_turn_rad``; marking never-observed voxels free only removes obstacles);
otherwise (a cloud integrated since, odometry drift at a standstill, a request long
after the look-ahead) the world is refreshed as for any request and the whole
trajectory re-checked densely in it, which is still far cheaper than planning. The arm
then first moves from the measured joints onto the plan's start (≤ the arrival
tolerance away) by a short rest-to-rest bridge within the joint limits (0.14 s at most),
which is checked for collisions like every executed sample
(:func:`bridge_start`). Anything else (a different
goal, a new cloud that added obstacles, a base that moved) is a miss and plans as before:
a cache can make a request faster, never different in what it checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np

from amber.common.params import require
from amber.services.arm_planner.model import FloatArray
from amber.services.arm_planner.timing import TimedTrajectory

PLAN_FIELDS = (
    "frame_id",
    "goal_joints",
    "goal_pose",
    "planner",
    "mode",
    "via_poses",
    "tool_speed",
    "allow_partial",
)
"""The goal fields that shape a plan (a cached plan answers a goal equal in all of them)."""


class LookaheadConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Planning ahead (:mod:`.lookahead`).

    Attributes:
        enabled: Refresh the world and plan the next move while the current one executes.
        min_lead_s: Sim seconds before a trajectory's end the look-ahead starts at least.
        max_lead_s: ... and at most (a longer trajectory starts it this long before its
            end; a shorter one at once).
        lead_margin: The lead is this many times the look-ahead's last wall duration times
            the real-time factor measured over the last plan (so it ends before the
            trajectory does, whatever the machine's load and the sim's speed), 1.
        max_world_age_s: A request within this many sim seconds of a look-ahead refresh (for
            the move that just ended, the base not moved since) plans in that world
            instead of integrating the clouds taken since, s.
        start_tolerance: A cached plan answers a request only if the measured joints are
            this close to its planned start (the move's arrival tolerance), rad.
        base_shift_m: ... and the base's ``odom`` pose this close to where it was when the
            plan was checked (odometry settles by a few 0.1 mm at a standstill; the
            environment padding is 2 cm), m.
        base_turn_rad: ... and its heading this close, rad.
    """

    enabled: bool = True
    min_lead_s: float = 0.3
    max_lead_s: float = 4.0
    lead_margin: float = 1.5
    max_world_age_s: float = 5.0
    start_tolerance: float = 0.01
    base_shift_m: float = 0.001
    base_turn_rad: float = 0.001

    def __post_init__(self) -> None:
        for name in ("min_lead_s", "max_lead_s", "lead_margin", "max_world_age_s"):
            require(getattr(self, name) >= 0, name, "must be >= 0")
        require(self.max_lead_s >= self.min_lead_s, "max_lead_s", "must be >= min_lead_s")
        require(self.start_tolerance > 0, "start_tolerance", "must be > 0")


def goal_key(goal: msgspec.Struct) -> bytes:
    """The plan-shaping fields of a move goal or plan request (:data:`PLAN_FIELDS`), as
    bytes: equal for goals built from the same poses."""
    values = [getattr(goal, name, None) for name in PLAN_FIELDS]
    return msgspec.msgpack.encode(values)


def successors(
    goal: msgspec.Struct, *, cut: bool, reached: int, resumable: list[bool]
) -> list[msgspec.Struct]:
    """The goals a move is likely followed by: its ``then`` if it completes; after a cut
    sweep (``reached`` of its via poses + goal reached), the RRT-Connect transit to the
    first pose not reached that is ``resumable`` (all are, if the list is empty)."""
    if not cut:
        return list(getattr(goal, "then", [])[:1])
    poses = [*getattr(goal, "via_poses", []), goal.goal_pose]  # type: ignore[attr-defined]
    for index in range(reached, len(poses)):
        if not resumable or (index < len(resumable) and resumable[index]):
            return [
                type(goal)(  # type: ignore[call-arg]
                    frame_id=goal.frame_id,  # type: ignore[attr-defined]
                    goal_pose=poses[index],
                    planner="rrt_connect",
                    mode=goal.mode,  # type: ignore[attr-defined]
                )
            ]
    return []


def bridge_start(
    trajectory: TimedTrajectory,
    start: FloatArray,
    dt: float,
    velocity_limit: FloatArray,
    acceleration_limit: FloatArray,
) -> tuple[TimedTrajectory, int]:
    """``trajectory`` (starting at rest) preceded by a bridge from ``start`` (the measured
    joints, rad) to its first sample: a smoothstep from rest to rest, just long enough for
    the joint limits (its peak velocity is 1.5·|offset|/τ, its peak acceleration
    6·|offset|/τ²; τ a whole number of ``dt``). For the arrival tolerance of 0.01 rad at
    the UR5's 4 rad/s² that is 0.14 s. Returns the trajectory and the bridge's sample
    count (those samples are what the cached plan's checks did not cover)."""
    offset = trajectory.positions[0] - np.asarray(start, dtype=np.float64)
    size = np.abs(offset)
    if not np.any(size > 1e-12):
        return trajectory, 0
    tau = max(
        float(np.max(np.sqrt(6.0 * size / acceleration_limit))),
        float(np.max(1.5 * size / velocity_limit)),
        dt,
    )
    n = math.ceil(tau / dt - 1e-9)
    tau = n * dt
    s = (np.arange(n) * dt / tau)[:, None]
    return (
        TimedTrajectory(
            times=np.concatenate([np.arange(n) * dt, trajectory.times + tau]),
            positions=np.vstack([start + (3.0 * s**2 - 2.0 * s**3) * offset, trajectory.positions]),
            velocities=np.vstack([6.0 * s * (1.0 - s) / tau * offset, trajectory.velocities]),
            accelerations=np.vstack([(6.0 - 12.0 * s) / tau**2 * offset, trajectory.accelerations]),
            method=trajectory.method,
        ),
        n,
    )


@dataclass
class Prepared:
    """A plan made ahead: the goal's key, the start it was planned from, the world it was
    checked in (:meth:`ArmPlanner.world_key`) and the result."""

    key: bytes
    start: FloatArray
    world: tuple[int, tuple[float, ...]]
    result: object


class PlanCache:
    """The plans made ahead for the next request (a handful; cleared on every move)."""

    def __init__(self, config: LookaheadConfig) -> None:
        self.config = config
        self._plans: list[Prepared] = []
        self.hits = 0
        self.misses = 0
        self.last_miss = ""
        """Why the last :meth:`take` found nothing ("" after a hit)."""

    def clear(self) -> None:
        """Forget every prepared plan."""
        self._plans = []

    def add(self, prepared: Prepared) -> None:
        """Keep a prepared plan."""
        self._plans.append(prepared)

    def same_world(
        self, planned: tuple[int, tuple[float, ...]], now: tuple[int, tuple[float, ...]]
    ) -> bool:
        """The same obstacles (octree obstacle version) with the base where it was (within
        ``base_shift_m`` / ``base_turn_rad``)."""
        if planned[0] != now[0] or len(planned[1]) != 3 or len(now[1]) != 3:
            return False
        (x0, y0, a0), (x1, y1, a1) = planned[1], now[1]
        return (
            math.hypot(x1 - x0, y1 - y0) <= self.config.base_shift_m
            and abs(math.remainder(a1 - a0, 2.0 * math.pi)) <= self.config.base_turn_rad
        )

    def take(self, goal: msgspec.Struct, start: FloatArray) -> Prepared | None:
        """The prepared plan for ``goal`` planned from within ``start_tolerance`` of the
        measured ``start``, removed from the cache, or ``None`` (:attr:`last_miss` says
        why). Whether it may be used as it is in the current world is
        :meth:`same_world`'s to say; if not, the caller re-checks it in that world."""
        key = goal_key(goal)
        why = f"none of {len(self._plans)} prepared plans is for this goal"
        for prepared in self._plans:
            if prepared.key != key:
                continue
            off = float(np.max(np.abs(np.asarray(start) - prepared.start)))
            if off > self.config.start_tolerance:
                why = f"the arm stands {off:.4f} rad from the planned start"
                continue
            self._plans.remove(prepared)
            self.hits += 1
            self.last_miss = ""
            return prepared
        self.misses += 1
        self.last_miss = why
        return None


def lead_s(config: LookaheadConfig, work_wall_s: float, real_time_factor: float) -> float:
    """Sim seconds before a trajectory's end to start the look-ahead: its expected sim
    duration (``work_wall_s`` wall s at ``real_time_factor``) times the margin, bounded."""
    if not math.isfinite(real_time_factor) or real_time_factor <= 0.0:
        real_time_factor = 1.0
    lead = config.lead_margin * max(0.0, work_wall_s) * real_time_factor
    return float(min(config.max_lead_s, max(config.min_lead_s, lead)))
