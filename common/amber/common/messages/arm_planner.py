"""Request/reply messages of the arm planner (``<robot>/arm_planner/srv/*``).

Poses are of the ``detector`` frame (+z along the detector axis) in ``frame_id``; the planner
accepts ``base_link`` (or empty, meaning ``base_link``). Joint vectors are the six UR5 joints
in :data:`amber.common.robot.ARM_JOINTS` order, rad.

Error codes of these services: ``invalid_request``, ``ik_failed``, ``plan_failed``,
``collision``, ``execution_failed``, ``timeout``.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from amber.common.messages._base import (
    MAX_JOINTS,
    Finite,
    FrameId,
    Message,
    NonNegative,
    Positive,
    Stamp,
    Text,
)
from amber.common.messages.core import JointTrajectory, Pose

Joints = Annotated[list[Finite], Meta(max_length=MAX_JOINTS)]
IkModeName = Literal["6dof", "5dof"]
#: Most via poses of one Cartesian request (a station's whole sweep is a few hundred).
MAX_VIA_POSES = 4096
ViaPoses = Annotated[list[Pose], Meta(max_length=MAX_VIA_POSES)]
ToolSpeed = Annotated[float, Meta(ge=0.0, le=2.0)]
"""Detector cruise speed, m/s (0: time optimal)."""
PlannerName = Literal["auto", "cartesian", "rrt_connect", "retreat"]
"""``retreat`` (move goals only, no goal): back along the path of the last trajectory the
planner executed, from where the arm stands to that path's start — the way out after a
protective stop (those states were just traversed in the real world)."""


class IkRequest(Message, kw_only=True):
    """``arm_planner/srv/ik``: solutions for a detector pose.

    Attributes:
        pose: Target pose of ``detector`` in ``frame_id``.
        mode: ``6dof`` full pose, ``5dof`` position + detector axis (roll free).
        seed: Rank solutions by distance from this configuration (default: current joints).
        max_solutions: At most this many distinct solutions.
    """

    stamp: Stamp = 0.0
    frame_id: FrameId = "base_link"
    pose: Pose
    mode: IkModeName = "5dof"
    seed: Joints = msgspec.field(default_factory=list)
    max_solutions: Annotated[int, Meta(ge=1, le=16)] = 4


class IkSolutionMsg(msgspec.Struct, forbid_unknown_fields=True):
    """One IK solution: joints (rad), residuals (m, rad) and distance from the seed (rad)."""

    positions: Joints
    position_error: NonNegative
    angle_error: NonNegative
    distance: NonNegative


class IkReply(Message, kw_only=True):
    """Solutions ranked by joint distance from the seed (nearest first)."""

    joint_names: list[str]
    solutions: Annotated[list[IkSolutionMsg], Meta(max_length=16)]


class PlanRequest(Message, kw_only=True):
    """``arm_planner/srv/plan``: a timed trajectory from ``start`` to a goal.

    Give exactly one of ``goal_joints`` or ``goal_pose``.

    Attributes:
        start: Start joints (default: current joints).
        goal_joints: Goal configuration.
        goal_pose: Goal pose of ``detector`` in ``frame_id``.
        planner: ``auto`` (Cartesian for nearby tool goals, else direct, else RRT-Connect),
            ``cartesian`` or ``rrt_connect``.
        mode: IK mode for a pose goal (and the Cartesian line).
        via_poses: Detector poses a Cartesian path passes through, in order, before
            ``goal_pose`` (straight lines between them; needs ``planner="cartesian"``).
        tool_speed: Cruise speed of the detector along a Cartesian path, m/s; 0 = time
            optimal. The detector holds it wherever the UR5 limits allow.
        allow_partial: As in :class:`MoveGoal` (used by a move's ``then``).
    """

    stamp: Stamp = 0.0
    frame_id: FrameId = "base_link"
    start: Joints = msgspec.field(default_factory=list)
    goal_joints: Joints = msgspec.field(default_factory=list)
    goal_pose: Pose | None = None
    planner: PlannerName = "auto"
    mode: IkModeName = "5dof"
    via_poses: ViaPoses = msgspec.field(default_factory=list)
    tool_speed: ToolSpeed = 0.0
    allow_partial: bool = False


class PlanReply(Message, kw_only=True):
    """A validated, timed plan.

    Attributes:
        trajectory: Samples with positions, velocities, accelerations and times (s).
        planner: What produced the path (``cartesian``, ``direct`` or ``rrt_connect``).
        fraction: Fraction of the requested motion covered (1 for a returned plan).
        path_length: Joint-space path length, rad.
        straight_length: Joint-space distance start→goal, rad.
        planning_time_s: Wall time spent planning, validating and timing, s.
        duration_s: Trajectory duration, s.
    """

    trajectory: JointTrajectory
    planner: Text
    fraction: Annotated[float, Meta(ge=0.0, le=1.0)] = 1.0
    path_length: NonNegative = 0.0
    straight_length: NonNegative = 0.0
    planning_time_s: NonNegative = 0.0
    duration_s: NonNegative = 0.0


class MoveGoal(Message, kw_only=True):
    """``arm_planner/srv/move`` goal: plan (as :class:`PlanRequest`, from the current joints),
    execute through the sim and confirm arrival from joint states.

    Attributes:
        via_poses, tool_speed: As in :class:`PlanRequest`.
        allow_partial: With via poses: if the Cartesian path cannot reach them all (an IK
            branch ends, a collision), execute it up to the last pose it reaches instead
            of failing; ``MoveResult.poses_reached`` says how many.
        position_tolerance: Largest joint error accepted at arrival, rad.
        settle_timeout_s: Sim seconds allowed after the trajectory's end to arrive.
        then: The goal the caller will send next if this move completes (at most one is
            used; ``start`` is ignored): the planner plans it from this trajectory's end
            while the arm moves, and answers that goal from the plan if nothing changed
            (``arm_planner.lookahead``). A hint: a different next goal is planned anew.
        resumable: With via poses, per pose (via poses, then the goal): whether the caller
            resumes there by RRT-Connect if the path is cut before it (a cut sweep's
            continuation is planned ahead from the first resumable pose not reached).
            Empty: every pose is.
    """

    frame_id: FrameId = "base_link"
    goal_joints: Joints = msgspec.field(default_factory=list)
    goal_pose: Pose | None = None
    planner: PlannerName = "auto"
    mode: IkModeName = "5dof"
    via_poses: ViaPoses = msgspec.field(default_factory=list)
    tool_speed: ToolSpeed = 0.0
    allow_partial: bool = False
    position_tolerance: Positive = 0.01
    settle_timeout_s: Positive = 2.0
    then: Annotated[list[PlanRequest], Meta(max_length=1)] = msgspec.field(default_factory=list)
    resumable: Annotated[list[bool], Meta(max_length=MAX_VIA_POSES + 1)] = msgspec.field(
        default_factory=list
    )


class MoveResult(Message, kw_only=True):
    """Outcome of a successful move.

    Attributes:
        positions: Joint positions measured at arrival, rad.
        joint_error: Largest |measured − goal| joint error at arrival, rad.
        stamp: Sim time of arrival, s.
        planner: What produced the path.
        duration_s: Planned trajectory duration, s.
        detector_pose: Measured detector pose (from the arrival joints) in ``base_link``.
        started: Sim time the trajectory was handed to the sim, s (0 if unknown): the time
            before it is the planner's, ``started + duration_s`` to ``stamp`` is settling.
        poses_reached: Via poses + goal the executed path reached, in order (all of them
            unless the goal allowed a partial path); 1 for a move without via poses.
        stop_reason: Why a partial path stopped ("" if it did not).
        planned_ahead: The trajectory was planned while the previous move executed (its
            goal was that move's ``then``, or a cut sweep's continuation).
    """

    positions: Joints
    joint_error: NonNegative
    stamp: Stamp
    planner: Text
    duration_s: NonNegative
    detector_pose: Pose
    started: Stamp = 0.0
    poses_reached: Annotated[int, Meta(ge=0)] = 1
    stop_reason: Text = ""
    planned_ahead: bool = False


ServoFrame = Literal["map", "base_link"]


class ServoGoal(Message, kw_only=True):
    """``arm_planner/srv/servo`` goal: the detector follows a moving target in closed loop
    (task-space velocity IK every control period, as MoveIt Servo does).

    The target starts at ``poses[0]`` at ``start_time`` and moves along the polyline through
    ``poses`` at ``speed``; it then holds the last pose for ``hold_s``. With an ``anchor``
    (a point fixed to ``base_link``) the target is instead the point of the polyline
    nearest the anchor, moving with it: the detector keeps pace with the base whatever
    its speed (stops included), and the goal ends ``hold_s`` after the anchor passes the
    polyline's end (``map`` only). In ``map`` the
    servo compensates the base's motion from the localised pose brought forward with
    odometry (50 Hz), so the detector stays on a map-frame line while the base drives.

    Attributes:
        frame_id: Frame of ``poses``: ``map`` or ``base_link``.
        poses: Detector poses of the target's path (≥ 1).
        speed: Target speed along the path, m/s (0: hold ``poses[0]`` for ``hold_s``).
        start_time: Sim time the target starts moving, s (0 or past: on acceptance).
        hold_s: Sim seconds the target holds its last pose before the goal succeeds.
        max_error: The goal aborts (``tracking_error``) if the detector is farther than
            this from the target after ``settle_s``, m.
        settle_s: Sim seconds allowed to bring the detector onto the target first.
        anchor: ``[x, y, z]`` in ``base_link``, m, or empty (time-driven target).
        timeout: Give up after this many sim seconds (0: no limit), s.
    """

    frame_id: ServoFrame = "map"
    poses: Annotated[list[Pose], Meta(min_length=1, max_length=MAX_VIA_POSES)]
    speed: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.0
    start_time: NonNegative = 0.0
    hold_s: NonNegative = 0.0
    max_error: Positive = 0.05
    settle_s: NonNegative = 1.0
    anchor: Annotated[list[Finite], Meta(max_length=3)] = msgspec.field(default_factory=list)
    timeout: NonNegative = 0.0


class ServoResult(Message, kw_only=True):
    """Outcome of a servo goal that ran to its end.

    Attributes:
        stamp: Sim time of the end, s.
        started: Sim time the target started moving, s.
        steps: Control periods run.
        halts: Control periods that commanded a stop, by reason (``singularity``,
            ``joint_limit``, ``collision``, ``stale``).
        max_error: Largest detector-to-target distance after settling, m.
        p95_error: 95th percentile of that distance, m.
        positions: Joint positions at the end, rad.
    """

    stamp: Stamp
    started: Stamp
    steps: Annotated[int, Meta(ge=0)]
    halts: Annotated[dict[Text, Annotated[int, Meta(ge=0)]], Meta(max_length=16)] = msgspec.field(
        default_factory=dict
    )
    max_error: NonNegative = 0.0
    p95_error: NonNegative = 0.0
    positions: Joints = msgspec.field(default_factory=list)


__all__ = [
    "IkReply",
    "IkRequest",
    "IkSolutionMsg",
    "MoveGoal",
    "MoveResult",
    "PlanReply",
    "PlanRequest",
    "ServoGoal",
    "ServoResult",
]
