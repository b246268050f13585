"""The mission sequencer: stations → lidar lines → arm moves → dwell → stored measurement.

:class:`MissionRunner` drives a planned mission through small interfaces so it runs the
same against the Zenoh services (the node's adapters) and against fakes in unit tests:

* :class:`BaseMover` — ``navigate(pose, tolerances)`` to a ``map`` pose;
* :class:`ArmMover` — ``move_to(tool_pose, planner=..., ik_seed=...)`` for a ``detector``
  pose in ``base_link``;
* :class:`Sensors` — latest lidar scan, localised pose at a stamp, measured joint
  states, a radiation integration over a dwell;
* :class:`Kinematics` — forward kinematics of the detector from joint positions;
* :class:`Clock` — simulation time.

A move that fails raises :class:`~amber.services.scan_mission.errors.MoveFailed` (the
runner retries, then records the point unreachable with the reason); a dependency that
does not answer raises :class:`~amber.services.scan_mission.errors.DependencyUnavailable`
(the runner pauses and polls until it is back, or gives up after ``pause_timeout_s``,
leaving the mission resumable). A ``MoveFailed`` whose code says a dependency is stale
or away (the base planner's ``localization_stale``, ``service_unavailable``, a timeout)
is a pause too, never an unreachable station: the runner waits in sim time for the
localisation to be fresh again and retries the same goal.

Per point: Cartesian move from the previous point first (neighbours are a spacing
apart), RRT-Connect with re-seeded IK as fallback. A point the arm cannot reach from a
station is deferred once to the next station if that station's reach model covers it
(the next section starts at the last point minus the overlap), otherwise stored as
unreachable with every attempt's reason — never with a copied value.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, Literal, Protocol, TypeVar

import msgspec
import numpy as np
from numpy.typing import NDArray

from amber.common.geometry import SE2, matrix_to_quat, se2_to_matrix3d
from amber.common.messages.core import JointState, LaserScan, RadiationReading
from amber.common.messages.mission import MeasurementRecord, MissionProgress, MissionState
from amber.common.robot import ARM_JOINTS, MOUNTS
from amber.services.scan_mission.drive import DrivePass
from amber.services.scan_mission.errors import (
    ARM_DEPENDENCY_CODES,
    BASE_DEPENDENCY_CODES,
    DependencyUnavailable,
    DiskFull,
    MissionError,
    MoveFailed,
)
from amber.services.scan_mission.estimate import (
    Estimate,
    EstimatedSource,
    SourceEstimator,
    binned_readings,
    encode_estimate,
)
from amber.services.scan_mission.followup import (
    FollowupConfig,
    cut_columns,
    followup_points,
    plan_followups,
)
from amber.services.scan_mission.lines import (
    LINE_EXTRACTORS,
    LineExtractor,
    SplitAndMerge,
    scan_to_points,
    within_reach,
)
from amber.services.scan_mission.scan_points import (
    ScanPoint,
    Wall,
    refine_with_lines,
    wall_correction,
    wall_from_segment,
)
from amber.services.scan_mission.stations import ReachModel, RoomPlan, Station, facing_pose
from amber.services.scan_mission.store import ResultsStore, SweepReading

FloatArray = NDArray[np.float64]
T = TypeVar("T")
log = logging.getLogger(__name__)


class Tolerances(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Goal tolerances of a base move."""

    xy: float = 0.05
    """Position tolerance, m."""
    yaw: float = 0.05
    """Yaw tolerance, rad."""


class BaseMover(Protocol):
    """Moves the base; raises ``MoveFailed`` or ``DependencyUnavailable``."""

    def navigate(self, pose: SE2, tolerances: Tolerances) -> None:
        """Drive to ``pose`` (``map``) and return once within ``tolerances``."""
        ...


@dataclass(frozen=True)
class MoveTiming:
    """Where an arm move's sim time went (from the arm planner's result).

    Attributes:
        started: Sim time the trajectory went to the sim, s (before: planning).
        duration: Planned trajectory duration, s (at the UR5 limits / the tool speed).
        arrived: Sim time arrival was confirmed, s (after ``started + duration``: settling).
        reached: For a sweep, how many of its poses the executed path reached (``None``:
            all of them).
        stop_reason: For a sweep cut short, why the planner stopped there ("" otherwise).
    """

    started: float
    duration: float
    arrived: float
    reached: int | None = None
    stop_reason: str = ""


@dataclass(frozen=True)
class NextMove:
    """The arm move that follows the next one, as a hint to the arm planner (which plans it
    while the arm moves): ``"stow"``, or ``"sweep"`` through ``poses`` (4×4 in
    ``base_link``) at ``speed`` m/s (as :meth:`ArmMover.sweep`)."""

    kind: Literal["stow", "sweep"]
    poses: tuple[FloatArray, ...] = ()
    speed: float = 0.0


class ArmHints(Protocol):
    """An :class:`ArmMover` that takes hints about what follows its next move (optional)."""

    def hint(self, then: NextMove | None, resumable: Sequence[bool] = ()) -> None:
        """``then``: the move the runner sends after the next one if that one completes;
        ``resumable``: for a sweep, per pose, whether the runner resumes there after a
        cut. Applies to the next move only."""
        ...


class ArmMover(Protocol):
    """Moves the arm; raises ``MoveFailed`` or ``DependencyUnavailable``.

    The moves may return a :class:`MoveTiming` (used for the time budget) or ``None``.
    """

    def move_to(
        self, tool_pose: FloatArray, *, planner: str = "rrt_connect", ik_seed: int = 0
    ) -> MoveTiming | None:
        """Move the ``detector`` frame to ``tool_pose`` (4×4 in ``base_link``) and confirm arrival.

        ``planner``: ``"cartesian"`` (straight line from the current pose) or
        ``"rrt_connect"``; ``ik_seed`` selects the IK seed/restart so a retry explores
        another solution branch.
        """
        ...

    def sweep(self, tool_poses: Sequence[FloatArray], *, speed: float) -> MoveTiming | None:
        """Move the detector from where it is through ``tool_poses`` (4×4 in ``base_link``)
        along straight lines at the constant tool speed ``speed`` (m/s) and confirm arrival.

        If the arm can follow the lines only part of the way it stops at the last pose it
        reaches and says how many in ``MoveTiming.reached``; if it cannot start, it raises
        ``MoveFailed``."""
        ...

    def stow(self) -> MoveTiming | None:
        """Move to the stowed configuration (before the base drives)."""
        ...

    def retreat(self) -> MoveTiming | None:
        """Move back along the last executed path to its start (after a protective stop)."""
        ...


class Driver(Protocol):
    """Drive mode: base and arm together; raises ``MoveFailed`` or ``DependencyUnavailable``."""

    def drive(
        self,
        base_path: Sequence[SE2],
        speed: float,
        tool_path: Sequence[FloatArray],
        start_time: float,
        anchor: tuple[float, float, float],
    ) -> tuple[float, float]:
        """From ``start_time`` (sim s) drive the base along ``base_path`` (``map``) at the
        signed ``speed`` (m/s) while the arm servoes the detector on ``tool_path`` (4×4
        poses in ``map``) at the point nearest ``anchor`` (``base_link``, m), bringing it
        there first; returns the sim times (start, end) of the motion once both are
        done."""
        ...


class Sensors(Protocol):
    """Sensor access; raises ``DependencyUnavailable`` when a stream is absent or stale."""

    def latest_scan(self) -> LaserScan | None:
        """Most recent lidar scan (lidar frame), or ``None`` if none arrived."""
        ...

    def pose_at(self, stamp: float) -> SE2:
        """Localised base pose in ``map`` at sim time ``stamp`` (interpolated)."""
        ...

    def joint_states(self) -> JointState:
        """Latest measured arm joint states."""
        ...

    def integrate_radiation(self, dwell_s: float) -> RadiationReading:
        """A detector reading integrated over ``dwell_s`` sim seconds from now."""
        ...

    def readings_between(self, start: float, end: float) -> list[RadiationReading]:
        """The detector's own readings (0.1 s each) whose integration window lies inside
        ``[start, end]`` sim seconds, in order."""
        ...

    def joints_at(self, stamp: float) -> JointState:
        """Measured arm joint states at sim time ``stamp`` (interpolated)."""
        ...


class Kinematics(Protocol):
    """Forward kinematics of the detector."""

    def detector_in_base(self, joint_state: JointState) -> FloatArray:
        """4×4 pose of the ``detector`` frame in ``base_link`` for measured joints."""
        ...


class ArmSafety(Protocol):
    """The arm controller's safety state (a UR controller's protective stop)."""

    def protective_stop(self) -> str | None:
        """The fault of a protective stop latched since the last :meth:`unlock`, else None."""
        ...

    def unlock(self) -> None:
        """Unlock the protective stop so the arm may move again."""
        ...


class Clock(Protocol):
    """Simulation time, s."""

    def now(self) -> float:
        """Current sim time."""
        ...


class RunnerConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Runner policy.

    Attributes:
        tolerances: Base goal tolerances.
        arm_attempts: (planner, ik_seed) tried per point after the Cartesian move.
        lidar_radius: Scan points farther than this from the shoulder are ignored, m (wide
            enough to see a second wall near corners, which fixes the along-wall pose).
        use_lidar: Re-place points against the lidar lines at each station.
        repark_threshold: If the lidar puts the base closer to (or farther from) the wall
            it faces than planned by more than this, m, the base moves by the difference
            once before scanning. The map's walls can sit up to half a cell (2.5 cm) off
            the real ones, and the reach model keeps the wrist only ~1 cm clear of the
            chassis for the low row: parking against the real wall keeps it clear.
        correct_pose: Correct the localised pose at each station by fitting the lidar
            lines onto the map's walls (rotation and the offsets the walls constrain);
            measurement positions use the corrected pose.
        pause_poll_s: Sim seconds between polls while paused.
        pause_timeout_s: Sim seconds of unavailability before the mission fails.
        pause_wall_timeout_s: Wall-clock bound of a pause too (a stalled sim clock never
            reaches ``pause_timeout_s``).
        reach: The station planner's reach model (deferral decisions).
        sweep_max_distance: A sweep reading counts for a planned point's cell only if the
            detector was within the standoff plus this of the wall face, m (readings while
            the arm turns away are stored but fill no cell).
        still_readings_s: Sim seconds of readings taken standing at a pose a sweep could
            not continue from (so its cell is measured before the arm moves on).
        line_extractor: Line extractor plugin of the station lidar fit (``LINE_EXTRACTORS``).
        lines: Split-and-merge parameters of the station lidar fit.
        drive_look_rad: Drive mode: the base first stops at a section's start turned
            this far towards the wall, so the depth cameras see the space beside it, rad.
        followup: Follow-up scans at the estimator's candidates after the survey.
        pose_agreement_m, pose_agreement_rad: On arriving at a station the localised pose
            must lie within this of the goal the base planner just reported reached
            (within its few-cm tolerance), m and rad. Farther, the localisation jumped and
            is not trusted: the mission pauses ("waiting for a dependency") and checks
            again every ``pause_poll_s`` until it agrees or ``pause_timeout_s`` fails the
            mission resumably, instead of placing the station's targets from a wrong pose
            (one l_room station was localised 4.95 m off and its 12 targets lost).
        settle_window_s, settle_xy_m, settle_yaw_rad, settle_timeout_s: The station pose
            is taken once the base is still: its localised pose moved less than
            ``settle_xy_m`` (m) and ``settle_yaw_rad`` (rad) over the last
            ``settle_window_s`` sim s, waiting at most ``settle_timeout_s`` sim s. Under
            load the zero velocity command can reach the sim late and the base goes on
            turning after the planner reported the goal reached (a CI run's first station
            taken 0.18 rad from where the base stopped).
        reseed_after_ik_failure: Try the re-seeded attempts (``ik_seed`` > 0: the k-th IK
            branch, by the arm planner's IK query) even after an RRT-Connect attempt found no
            collision-free IK solution for the pose at all. Off: that pose has no branch to
            re-seed from (the move's IK tries 48 starts, the query 24), and each hopeless
            query cost planner time the mission waited for (200–250 per wall with
            follow-ups, docs/BENCHMARKS.md).
    """

    tolerances: Tolerances = msgspec.field(default_factory=Tolerances)
    arm_attempts: tuple[tuple[str, int], ...] = (
        ("rrt_connect", 0),
        ("rrt_connect", 1),
        ("rrt_connect", 2),
    )
    lidar_radius: float = 2.5
    use_lidar: bool = True
    repark_threshold: float = 0.01
    correct_pose: bool = True
    pause_poll_s: float = 1.0
    pause_timeout_s: float = 300.0
    pause_wall_timeout_s: float = 900.0
    reach: ReachModel = msgspec.field(default_factory=ReachModel)
    sweep_max_distance: float = 0.06
    still_readings_s: float = 0.3
    line_extractor: str = "split_and_merge"
    lines: SplitAndMerge = msgspec.field(default_factory=SplitAndMerge)
    drive_look_rad: float = 0.6
    followup: FollowupConfig = msgspec.field(default_factory=FollowupConfig)
    reseed_after_ik_failure: bool = False
    pose_agreement_m: float = 0.25
    pose_agreement_rad: float = 0.25
    settle_window_s: float = 0.2
    settle_xy_m: float = 0.003
    settle_yaw_rad: float = 0.005
    settle_timeout_s: float = 3.0


#: Point ids of the published follow-up readings start here (never a plan's point id):
#: follow-up ``f``'s ``k``-th reading is ``FOLLOWUP_POINT_ID0 + f * FOLLOWUP_ID_STRIDE + k``.
FOLLOWUP_POINT_ID0 = 1_000_000_000
FOLLOWUP_ID_STRIDE = 100_000


class MissionRunner:
    """Runs (or resumes) one stored mission to completion, cancel or failure.

    Args:
        store: The results store holding the mission and its plan.
        mission_id: The mission.
        base, arm, sensors, kinematics, clock: The interfaces (module docstring).
        config: Policy.
        on_progress: Called with each progress update (e.g. publish ``state``).
        on_measurement: Called with each stored row (e.g. publish ``measurements``).
        true_pose: Optional ground-truth base pose (evaluation only; stored, never used).
        safety: Optional protective-stop state: after a failed arm move with a stop
            latched, the runner records the fault, unlocks, backs the arm off along its
            last path and goes on with the next attempt (a re-plan).
        estimator: The mission's source estimator. With it (and ``config.followup``
            enabled) the runner follows the survey with follow-up scans at its candidates
            (:meth:`_run_followups`); without it the survey is the mission.
    """

    def __init__(
        self,
        store: ResultsStore,
        mission_id: str,
        *,
        base: BaseMover,
        arm: ArmMover,
        sensors: Sensors,
        kinematics: Kinematics,
        clock: Clock,
        config: RunnerConfig | None = None,
        on_progress: Callable[[MissionProgress], None] | None = None,
        on_measurement: Callable[[MeasurementRecord], None] | None = None,
        true_pose: Callable[[], SE2 | None] | None = None,
        safety: ArmSafety | None = None,
        driver: Driver | None = None,
        estimator: SourceEstimator | None = None,
    ) -> None:
        self.driver = driver
        self.store = store
        self.estimator = estimator
        self._prefix = ""
        self.safety = safety
        self.protective_stops: list[str] = []
        self.mission_id = mission_id
        self.base = base
        self.arm = arm
        self.sensors = sensors
        self.kinematics = kinematics
        self.clock = clock
        self.config = config or RunnerConfig()
        self.on_progress = on_progress
        self.on_measurement = on_measurement
        self.true_pose = true_pose
        self._cancel = threading.Event()
        self._station = -1
        self._wall = -1
        self.spec = store.mission(mission_id).spec
        self.plan: RoomPlan = store.plan(mission_id)
        self._points = {p.point_id: p for p in self.plan.points}
        self._walls = {w.wall_id: w for w in self.plan.walls}
        self._extractor: LineExtractor = LINE_EXTRACTORS.create(
            self.config.line_extractor, self.config.lines
        )
        self._correction = SE2(0.0, 0.0, 0.0)
        self._budget: dict[str, float] = {}
        self._localised = SE2(0.0, 0.0, 0.0)
        self.unstored_end: MissionProgress | None = None
        """How the run ended when that could not be stored (a full disk), else None."""

    # ------------------------------------------------------------ control

    def cancel(self) -> None:
        """Ask the runner to stop after the current step (the mission stays resumable)."""
        self._cancel.set()

    @property
    def canceled(self) -> bool:
        """True once :meth:`cancel` was called."""
        return self._cancel.is_set()

    def run(self) -> MissionState:
        """Visit every station with points that have no row yet; return the final state.

        A full results disk stops the run at the first write that fails: ``failed`` with
        code ``disk_full`` and the disk named, told through ``on_progress`` and
        :attr:`unstored_end` only (the store cannot take it). The stored state is the last
        one written, so ``resume`` continues once space is freed; no point is lost or
        doubled (each row is one transaction).
        """
        try:
            return self._run()
        except DiskFull as exc:
            progress = msgspec.structs.replace(
                self.store.progress(self.mission_id),  # reads still work on a full disk
                state="failed",
                stamp=max(0.0, self._now()),
                station=self._station,
                stations=len(self.plan.stations),
                wall_id=self._wall,
                detail=f"{exc.message[:4000]}; free space, then resume",
                error_code=exc.code,
            )
            self.unstored_end = progress
            if self.on_progress is not None:
                self.on_progress(progress)
            return "failed"

    def _run(self) -> MissionState:
        sim_start, wall_start = self._now(), time.monotonic()
        try:
            self._set_state("running", "started")
            for point_id, reason in sorted(self.plan.blocked.items()):
                self._store_outcome(self._points[point_id], "skipped", reason)
            if self.spec.mode == "drive" and self.driver is not None:
                for index, section in enumerate(self.plan.passes):
                    if self.canceled:
                        break
                    self._drive_section(index, section)
            deferred: dict[int, list[int]] = {}
            for station in self.plan.stations:
                if self.canceled:
                    break
                done = self.store.done_point_ids(self.mission_id)
                pending = [
                    pid
                    for pid in deferred.pop(station.index, []) + station.point_ids
                    if pid not in done
                ]
                pending = list(dict.fromkeys(pending))
                if pending:
                    self._run_station(station, pending, deferred)
            if self.canceled:
                state: MissionState = "canceled"
                self._finish(state, "canceled by request", "", sim_start, wall_start)
                return state
            # Points still without a row were deferred past the last station.
            done = self.store.done_point_ids(self.mission_id)
            for point in self.plan.points:
                if point.point_id not in done:
                    self._store_outcome(point, "unreachable", "no station could reach it")
            self._run_followups()
            if self.canceled:
                self._finish("canceled", "canceled by request", "", sim_start, wall_start)
                return "canceled"
            self._stow()
            self._finish("completed", "all stations visited", "", sim_start, wall_start)
            return "completed"
        except DiskFull:
            raise
        except MissionError as exc:
            self._finish("failed", exc.message, exc.code, sim_start, wall_start)
            return "failed"

    # ------------------------------------------------------------- steps

    def _run_station(
        self, station: Station, pending: list[int], deferred: dict[int, list[int]]
    ) -> None:
        try:
            self._run_station_steps(station, pending, deferred)
        finally:
            self._flush_budget()

    def _run_station_steps(
        self, station: Station, pending: list[int], deferred: dict[int, list[int]]
    ) -> None:
        self._station, self._wall = station.index, station.wall_id
        self._progress(f"station {station.index + 1}/{len(self.plan.stations)}: driving")
        arrival = self._arrive(
            [station.pose, *station.alternatives],
            station.wall_id,
            station.index,
            f"station {station.index + 1}/{len(self.plan.stations)}",
        )
        if isinstance(arrival, str):
            if not self.canceled:
                self._defer_or_fail(station, pending, deferred, arrival)
            return
        localised, fitted = arrival
        self._progress(
            f"station {station.index + 1}/{len(self.plan.stations)}: "
            f"{'sweeping' if self.spec.mode == 'sweep' else 'scanning'} {len(pending)} points"
        )
        world_to_base = np.linalg.inv(se2_to_matrix3d(localised))
        targets: dict[int, FloatArray] = {}
        for point_id in pending:
            point = self._points[point_id]
            target = point
            if fitted:
                target = refine_with_lines(
                    point, self._walls[point.wall_id], fitted, self.spec.standoff
                ).point
            targets[point_id] = world_to_base @ target.tool_pose()
        if self.spec.mode in ("sweep", "drive"):  # drive: stations are its sweep fallback
            failed = self._sweep_station(station, pending, targets)
        else:
            failed = self._stop_station(pending, targets)
        if self.canceled:
            return
        if failed:
            ids = [pid for pid, _ in failed]
            reasons_by_id = dict(failed)
            nxt = self._next_station(station)
            for pid in ids:
                if nxt is not None and self._reachable_from(nxt, self._points[pid]):
                    deferred.setdefault(nxt.index, []).append(pid)
                else:
                    self._store_outcome(
                        self._points[pid], "unreachable", "arm: " + reasons_by_id[pid]
                    )

    def _arrive(
        self, poses: Sequence[SE2], wall_id: int, index: int, label: str
    ) -> tuple[SE2, list[Wall]] | str:
        """Drive to the first of ``poses`` the base reaches (facing wall ``wall_id``),
        re-park against the real wall if the lidar says the gap is off, correct the
        localised pose by the lidar lines and store it as base pose ``index``.

        Returns the corrected localised pose and the fitted lidar walls (``map``), or why
        no pose was reached."""
        self._stow_before_driving()
        reached, reasons = None, []
        began = self._now()
        for pose in poses:
            if self.canceled:
                return "canceled"
            try:
                self._navigate(pose)
                reached = pose
                break
            except MoveFailed as exc:
                reasons.append(f"({pose.x:.2f}, {pose.y:.2f}, {pose.yaw:.2f}): {exc.message}")
        began = self._spend("base_motion", began)
        if reached is None:
            return "base could not reach the station or its alternatives: " + "; ".join(reasons)
        arrived, localised = self._settled_pose(reached)
        fitted = self._fitted_walls(localised) if self.config.use_lidar else []
        offset = wall_gap_error(self._walls[wall_id], reached, fitted, localised)
        if abs(offset) > self.config.repark_threshold and not self.canceled:
            # move along the heading so the gap to the real wall is the planned one
            c, s = math.cos(localised.yaw), math.sin(localised.yaw)
            goal = SE2(
                float(localised.x - offset * c), float(localised.y - offset * s), reached.yaw
            )
            self._progress(f"{label}: re-parking {offset * 100:+.1f} cm from the wall")
            try:
                self._navigate(goal)
                arrived, localised = self._settled_pose(goal)
                fitted = self._fitted_walls(localised)
            except MoveFailed as exc:
                log.warning("%s: re-parking failed (%s); scanning from here", label, exc.message)
        self._correction = SE2(0.0, 0.0, 0.0)
        if fitted and self.config.correct_pose:
            found = wall_correction(self.plan.walls, fitted, np.array([localised.x, localised.y]))
            if found is not None:
                d_theta, shift, _ = found
                # p ↦ R(p − r) + r + t as a transform composed on the left of map poses.
                r = np.array([localised.x, localised.y])
                c, s = np.cos(d_theta), np.sin(d_theta)
                offset = r + shift - np.array([c * r[0] - s * r[1], s * r[0] + c * r[1]])
                self._correction = SE2(float(offset[0]), float(offset[1]), float(d_theta))
                fitted = [_moved(w, self._correction) for w in fitted]
                localised = self._correction * localised
        self._localised = localised
        self.store.record_base_pose(
            self.mission_id,
            index,
            arrived,
            localised,
            self.true_pose() if self.true_pose else None,
        )
        self._spend("repark_settle", began)
        return localised, fitted

    def _settled_pose(self, reached: SE2) -> tuple[float, SE2]:
        """The sim time and localised pose once the base is still (``settle_*``), agreeing
        with ``reached`` (:meth:`_pose_agreeing_with`)."""
        cfg = self.config
        began_sim, began_wall = self._now(), time.monotonic()
        while True:
            now, pose = self._call(partial(self._pose_agreeing_with, reached))
            earlier = self._call(partial(self.sensors.pose_at, now - cfg.settle_window_s))
            moved = math.hypot(pose.x - earlier.x, pose.y - earlier.y)
            turned = abs(math.remainder(pose.yaw - earlier.yaw, math.tau))
            if moved <= cfg.settle_xy_m and turned <= cfg.settle_yaw_rad:
                return now, pose
            if self._now() - began_sim >= cfg.settle_timeout_s or (
                time.monotonic() - began_wall > 5 * cfg.settle_timeout_s
            ):
                log.warning(
                    "the base was still moving %.3f sim s after arriving (%.1f mm, %.2f deg "
                    "in %.2f s); taking the pose as is",
                    self._now() - began_sim,
                    moved * 1000,
                    math.degrees(turned),
                    cfg.settle_window_s,
                )
                return now, pose
            if self._wait_sim(cfg.settle_window_s / 2, 5 * cfg.settle_window_s, 0.01):
                return now, pose

    def _pose_agreeing_with(self, reached: SE2) -> tuple[float, SE2]:
        """The sim time now and the localised pose then, if it agrees with ``reached``
        (the goal the base planner has just reported reached) within
        ``pose_agreement_m`` / ``pose_agreement_rad``.

        Raises:
            DependencyUnavailable: it does not: the localisation jumped since the base
                planner's last pose (the caller pauses and asks again).
        """
        now = self.clock.now()
        pose = self.sensors.pose_at(now)
        gap = math.hypot(pose.x - reached.x, pose.y - reached.y)
        turn = abs(math.remainder(pose.yaw - reached.yaw, math.tau))
        if gap > self.config.pose_agreement_m or turn > self.config.pose_agreement_rad:
            raise DependencyUnavailable(
                f"localisation not trusted: its pose ({pose.x:.2f}, {pose.y:.2f}, "
                f"{pose.yaw:.2f} rad) is {gap:.2f} m and {math.degrees(turn):.0f} deg from "
                f"the station the base planner reached ({reached.x:.2f}, {reached.y:.2f}, "
                f"{reached.yaw:.2f} rad)"
            )
        return now, pose

    def _stop_station(
        self, pending: list[int], targets: dict[int, FloatArray]
    ) -> list[tuple[int, str]]:
        """Stop and measure at each point in turn; returns the points that failed."""
        previous_ok = False
        failed: list[tuple[int, str]] = []
        for point_id in pending:
            if self.canceled:
                break
            error = self._move_arm(targets[point_id], previous_ok)
            if error is not None:
                previous_ok = False
                failed.append((point_id, error))
                continue
            previous_ok = True
            self._measure(self._points[point_id])
        return failed

    # -------------------------------------------------------------- sweeps

    def _rows(self, pending: list[int]) -> list[list[int]]:
        """Pending points as sweep rows, top row first, alternating direction (zig-zag),
        each row in column order along the station's section."""
        by_height: dict[float, list[int]] = {}
        for pid in pending:
            by_height.setdefault(round(self._points[pid].v, 6), []).append(pid)
        rows = []
        for k, v in enumerate(sorted(by_height, reverse=True)):
            row = sorted(by_height[v], key=lambda pid: (self._points[pid].column, pid))
            rows.append(row if k % 2 == 0 else row[::-1])
        return rows

    def _sweep_station(
        self, station: Station, pending: list[int], targets: dict[int, FloatArray]
    ) -> list[tuple[int, str]]:
        """Sweep the station's rows; returns the points left without a reading.

        One constant-speed Cartesian path through every row (zig-zag, row changes
        included), so the arm does not stop between rows. Where the arm planner cannot
        continue it (the IK branch of the high rows is not the one of the low rows), it
        executes the path up to the last pose it reaches; the runner then moves to the
        next pose by RRT-Connect (a new branch) and sweeps on from there. A pose the arm
        cannot get to at all is passed over (its point is left to the caller: deferred to
        the next station or stored unreachable with the reasons).
        """
        path = self._sweep_path(self._rows(pending), targets, 0.45 * self.spec.spacing)
        left = set(pending)
        reasons = self._follow_path(
            station.index,
            path,
            self.spec.sweep_speed,
            lambda pids, readings: self._store_sweep(station, pids, readings, left),
            after=NextMove("stow"),  # the stow before the next drive
        )
        for pid in pending:
            if pid in left and pid not in reasons:
                reasons[pid] = "sweep: no reading within the point's cell"
        return [(pid, reasons[pid]) for pid in pending if pid in left]

    def _follow_path(
        self,
        station_index: int,
        path: list[tuple[list[int], FloatArray]],
        speed: float,
        store: Callable[[list[int], Sequence[RadiationReading]], None],
        after: NextMove | None = None,
    ) -> dict[int, str]:
        """Sweep ``path`` (poses in ``base_link`` with the ids each stands for) at ``speed``
        m/s, handing each executed piece's readings to ``store`` with the ids it swept;
        returns why ids were passed over (``_sweep_station`` says how a cut is handled).

        Each move tells the arm planner what follows it (:class:`NextMove`, planned while
        the arm moves): a transit, the sweep from where it ends (``after`` if it is the
        last pose); a sweep, ``after`` (the arm move that follows the path) and the poses a
        cut sweep resumes at (those that stand for points: a cut inside a U-turn resumes at
        the next row)."""
        reasons: dict[int, str] = {}
        i = 0
        while i < len(path) and not self.canceled:
            pids, pose = path[i]
            if not pids:  # inside a U-turn where a cut path stopped: go on to the next row
                i += 1
                continue
            rest = path[i + 1 :]
            self._hint(NextMove("sweep", tuple(p for _, p in rest), speed) if rest else after)
            error = self._move_arm(pose, False)
            if error is not None:
                for pid in pids:
                    reasons[pid] = "transit to the sweep: " + error
                i += 1
                continue
            if i == len(path) - 1:
                self._still_readings(pids, store)
                break
            # From here the detector stands at the sweep's first pose until the sweep's
            # trajectory starts (the planner's time): those readings are its cell's too.
            began = self._now()
            self._hint(after, [bool(ids) for ids, _ in rest])
            try:
                timing = self._call(
                    partial(self.arm.sweep, [p for _, p in rest], speed=speed),
                    transient=ARM_DEPENDENCY_CODES,
                )
            except MoveFailed as exc:
                # Not even the first segment: measure here standing, then move on.
                self._spend("planner_wait", began)
                fault = self._recover_from_stop()
                if fault is not None:
                    for pid in pids:
                        reasons.setdefault(pid, f"sweep: protective stop: {fault}")
                    i += 1
                    continue
                for pid in pids:
                    reasons.setdefault(pid, "sweep: " + exc.message)
                self._still_readings(pids, store)
                i += 1
                continue
            ended = self._now()
            self._arm_budget(timing, began, ended, "sweep_dwell")
            reached = len(path) - i - 1
            if timing is not None and timing.reached is not None:
                if timing.reached < reached:
                    log.info(
                        "station %d: sweep cut after %d of %d poses (%s); moving on by RRT-Connect",
                        station_index,
                        timing.reached,
                        reached,
                        timing.stop_reason or "no reason given",
                    )
                reached = min(reached, timing.reached)
            readings = self._call(partial(self.sensors.readings_between, began, ended))
            swept = [pid for ids, _ in path[i : i + 1 + reached] for pid in ids]
            store(swept, readings)
            i += 1 + reached
        return reasons

    def _hint(self, then: NextMove | None, resumable: Sequence[bool] = ()) -> None:
        """Tell the arm (if it takes hints, :class:`ArmHints`) what follows its next move."""
        hint = getattr(self.arm, "hint", None)
        if hint is not None:
            hint(then, resumable)

    # -------------------------------------------------------------- drive

    def _drive_section(self, index: int, section: DrivePass) -> None:
        """Drive one wall section, one pass per row (alternating direction), storing every
        reading with its measured path; points left without a reading stay pending for
        the sweep stations."""
        assert self.driver is not None
        done = self.store.done_point_ids(self.mission_id)
        pending = [pid for pid in section.point_ids if pid not in done]
        if not pending:
            return
        wall = self._walls[section.wall_id]
        station = Station(
            index=len(self.plan.stations) + index,
            wall_id=wall.wall_id,
            pose=section.base_pose(wall, section.u_start),
            alternatives=[],
            point_ids=list(section.point_ids),
        )
        self._station, self._wall = station.index, wall.wall_id
        label = f"drive section {index + 1}/{len(self.plan.passes)} (wall {wall.wall_id})"
        rows = sorted({round(self._points[pid].v, 6) for pid in pending}, reverse=True)
        speed = self.spec.sweep_speed
        left = set(pending)
        began = self._now()
        self._progress(f"{label}: driving to the start")
        self._stow_before_driving()
        # First facing the wall diagonally, so the depth cameras see the space beside the
        # base the arm is about to reach into (the planner treats unseen space as an
        # obstacle); the stow request integrates that view. The ends are turnable poses.
        look = SE2(station.pose.x, station.pose.y, station.pose.yaw - self.config.drive_look_rad)
        try:
            for pose in (look, station.pose):
                self._navigate(pose)
                self._stow_before_driving()
        except MoveFailed as exc:
            log.warning("%s: start not reached (%s); left to the stations", label, exc.message)
            return
        began = self._spend("base_motion", began)
        self._correction = SE2(0.0, 0.0, 0.0)
        here = section.u_start  # the base's end of the section (it reverses every row)
        queue = list(rows)
        retried: set[float] = set()
        while queue:
            v = queue.pop(0)
            if self.canceled:
                return
            forward = here == section.u_start
            a, b = (section.u_start, section.u_end) if forward else (section.u_end, section.u_start)
            # Onto the row by the planner (RRT-Connect if need be): the high and the low
            # rows need different IK branches, which a servo cannot switch between.
            localised = self._call(partial(self.sensors.pose_at, self._call(self.clock.now)))
            self._localised = localised
            first = section.tool_pose(wall, a, v, self.spec.standoff)
            error = self._move_arm(np.linalg.inv(se2_to_matrix3d(localised)) @ first, False)
            began = self._spend("repark_settle", began)
            if error is not None:
                # Once more at the end: the space beside the base may not have been seen by
                # the depth cameras yet (unknown space is an obstacle to the planner).
                log.warning("%s: arm could not reach row %.2f (%s)", label, v, error)
                if v not in retried:
                    retried.add(v)
                    queue.append(v)
                continue
            base_path = [section.base_pose(wall, a), section.base_pose(wall, b)]
            tool_path = [
                section.tool_pose(wall, a, v, self.spec.standoff),
                section.tool_pose(wall, b, v, self.spec.standoff),
            ]
            self._progress(f"{label}: row at {v:.2f} m ({len(queue)} more)")
            now = self._call(self.clock.now)
            lead = 0.3  # the servo takes over the standing arm before the base moves
            try:
                start, end = self._call(
                    partial(
                        self.driver.drive,
                        base_path,
                        speed if forward else -speed,
                        tool_path,
                        now + lead,
                        (section.ahead, -(section.offset - self.spec.standoff), 0.0),
                    ),
                    transient=ARM_DEPENDENCY_CODES | BASE_DEPENDENCY_CODES,
                )
            except MoveFailed as exc:
                log.warning("%s: row %.2f failed (%s)", label, v, exc.message)
                self._recover_from_stop()
                self._spend("sweep_dwell", began)
                return
            here = b
            self._spend("sweep_dwell", began)
            began = self._now()
            readings = self._call(partial(self.sensors.readings_between, start, end))
            row_ids = [pid for pid in pending if round(self._points[pid].v, 6) == v]
            self._store_sweep(station, row_ids, readings, left)

    def _sweep_path(
        self, rows: list[list[int]], targets: dict[int, FloatArray], reach_back: float
    ) -> list[tuple[list[int], FloatArray]]:
        """The poses of a station's sweep with the points each one stands for.

        A row change straight up from a row's last point would be two right-angle
        corners, where the joint path has kinks the time parameterisation can only pass at
        a crawl. Instead each row change is a half circle (diameter = the row gap) whose
        apex is at the last column, entered a radius before that column and left a radius
        after the next row's first one: the path stays smooth and never goes beyond the
        section's columns (beyond them lies the next wall at a corner, and the detector
        only keeps the standoff there). The last and first points' cells are measured
        from the arc (it passes within a radius of both); their entries carry them.
        ``reach_back``: how far back along a row an arc may begin at most, m.
        """
        path: list[tuple[list[int], FloatArray]] = []
        for k, row in enumerate(rows):
            poses = [([pid], targets[pid]) for pid in row]
            if k > 0 and path and len(poses) > 1 and len(path) > 1:
                end_ids, end = path.pop()
                start_ids, start = poses.pop(0)
                arc = _u_turn(path[-1][1], end, start, poses[0][1], reach_back)
                if arc:
                    arc[0] = (end_ids + arc[0][0], arc[0][1])
                    arc[-1] = (start_ids + arc[-1][0], arc[-1][1])
                    path.extend(arc)
                else:
                    path.extend([(end_ids, end), (start_ids, start)])
            path.extend(poses)
        return path

    def _still_readings(
        self, point_ids: list[int], store: Callable[[list[int], Sequence[RadiationReading]], None]
    ) -> None:
        """Readings with the detector standing at the last pose, for its cell."""
        began = self._now()
        window = self.config.still_readings_s
        readings = self._call(partial(self.sensors.readings_between, began, began + window))
        self._spend("sweep_dwell", began)
        store(point_ids, readings)

    def _store_sweep(
        self,
        station: Station,
        point_ids: list[int],
        readings: Sequence[RadiationReading],
        left: set[int],
    ) -> None:
        """Locate each reading along the detector's measured path, bin the readings into
        the swept points' cells, and store both in one transaction."""
        located = [
            self._locate(station.index, r, partial(self._nearest_wall, station)) for r in readings
        ]
        if not located:
            return
        mids = np.array([r.mid for r in located])
        rows_gap = self._row_gap()
        # Each reading fills at most one cell: the swept point nearest it (along the wall
        # and in height), if the reading lies within that point's cell and near its wall.
        inf = np.inf
        cost = np.full((len(point_ids), len(located)), inf)
        for k, pid in enumerate(point_ids):
            point = self._points[pid]
            wall = self._walls[point.wall_id]
            rel = mids[:, :2] - np.asarray(wall.start)
            du = rel @ wall.direction - point.u
            dv = mids[:, 2] - point.v
            d = rel @ wall.normal
            inside = (
                (np.abs(du) <= self.spec.spacing / 2 + 1e-9)
                & (np.abs(dv) <= rows_gap / 2 + 1e-9)
                & (d >= 0.0)
                & (d <= self.spec.standoff + self.config.sweep_max_distance)
            )
            cost[k, inside] = np.hypot(du[inside], dv[inside])
        owner = np.argmin(cost, axis=0)
        owned = np.isfinite(cost[owner, np.arange(len(located))])
        records: list[MeasurementRecord] = []
        for k, pid in enumerate(point_ids):
            point = self._points[pid]
            chosen = [located[i] for i in np.nonzero(owned & (owner == k))[0]]
            if not chosen:
                continue
            dwell = sum(r.dwell_s for r in chosen)
            centre = np.mean([r.mid for r in chosen], axis=0)
            records.append(
                MeasurementRecord(
                    mission_id=self.mission_id,
                    point_id=pid,
                    wall_id=point.wall_id,
                    x=float(centre[0]),
                    y=float(centre[1]),
                    z=float(centre[2]),
                    u=point.u,
                    v=point.v,
                    dose_rate_usv_h=sum(r.dose_rate_usv_h * r.dwell_s for r in chosen) / dwell,
                    counts=sum(r.counts for r in chosen),
                    dwell_s=dwell,
                    stamp=max(r.stamp for r in chosen),
                    status="measured",
                )
            )
        stored = self.store.record_sweep(self.mission_id, located, records, self._localised)
        for record in stored:
            left.discard(record.point_id)
            if self.on_measurement:
                self.on_measurement(record)
        for record in records:
            left.discard(record.point_id)
        self._progress(
            f"station {station.index + 1}/{len(self.plan.stations)}: "
            f"swept {len(located)} readings, {len(records)} points"
        )

    def _row_gap(self) -> float:
        """Vertical extent of a point's cell: the row pitch of the plan's rows, m."""
        heights = sorted(set(self.plan.heights)) or sorted({p.v for p in self.plan.points})
        gaps = [b - a for a, b in itertools.pairwise(heights)]
        return min(gaps) if gaps else self.spec.row_pitch

    def _locate(
        self, index: int, reading: RadiationReading, wall_of: Callable[[FloatArray], int]
    ) -> SweepReading:
        """A reading with the detector's measured path over its integration window
        (``index``: the station's, or a follow-up's base pose; ``wall_of``: the wall a
        detector position faces)."""
        t0, t1 = reading.stamp - reading.dwell_s, reading.stamp
        joints0 = self._call(partial(self.sensors.joints_at, t0))
        joints1 = self._call(partial(self.sensors.joints_at, t1))
        mid_joints = self._call(partial(self.sensors.joints_at, 0.5 * (t0 + t1)))
        base = self._correction * self._call(partial(self.sensors.pose_at, 0.5 * (t0 + t1)))
        world = se2_to_matrix3d(base)
        start = world @ self.kinematics.detector_in_base(joints0)
        end = world @ self.kinematics.detector_in_base(joints1)
        mid = world @ self.kinematics.detector_in_base(mid_joints)
        return SweepReading(
            station=index,
            wall_id=wall_of(mid[:3, 3]),
            stamp=reading.stamp,
            dwell_s=reading.dwell_s,
            counts=reading.counts,
            dose_rate_usv_h=reading.dose_rate_usv_h,
            start=(float(start[0, 3]), float(start[1, 3]), float(start[2, 3])),
            end=(float(end[0, 3]), float(end[1, 3]), float(end[2, 3])),
            orientation=matrix_to_quat(mid[:3, :3]),
            joints_start=tuple(_arm_positions(joints0)),
            joints_end=tuple(_arm_positions(joints1)),
            base=base,
        )

    def _nearest_wall(self, station: Station, position: FloatArray) -> int:
        """The wall (of the station's points) whose face is nearest ``position``."""
        ids = {self._points[pid].wall_id for pid in station.point_ids} or {station.wall_id}
        best = min(
            ids,
            key=lambda wid: (
                abs(self._walls[wid].distance(position))
                + max(0.0, -self._walls[wid].along(position))
                + max(0.0, self._walls[wid].along(position) - self._walls[wid].length)
            ),
        )
        return int(best)

    # ---------------------------------------------------------- follow-ups

    def _estimate(self, start: Estimate | None = None) -> Estimate | None:
        """The estimator's fit for the follow-up decisions (``None``: nothing to fit): the
        survey binned per cell and the follow-ups' readings (``binned_readings``: a
        whole room's sweep readings cost the fit minutes; the report fits them all,
        starting from the estimate stored here as stage ``followup``)."""
        if self.estimator is None:
            return None
        readings = binned_readings(
            self.store.rows(self.mission_id), self.store.readings(self.mission_id)
        )
        if not len(readings):
            return None
        estimate = self.estimator.estimate(readings, self.plan.walls, start)
        self.store.save_estimate(self.mission_id, "followup", encode_estimate(estimate))
        return estimate

    def _run_followups(self) -> None:
        """Follow-up scans after the survey, round after round.

        Each round refits the sources to every stored reading and plans, for each
        candidate whose uncertainty is above the goals and whose budget is not spent, a
        fine grid at two or more standoffs (:mod:`~amber.services.scan_mission.followup`).
        A round's follow-ups are stored before the first one runs, and each is marked done
        once swept, so a resumed mission runs only the ones left (from the stored
        candidate positions, whatever a refit would now say) and never loses a reading.
        Their sim time is booked under ``followup_*`` in the time budget.
        """
        cfg = self.config.followup
        if not (cfg.enabled and self.spec.followups) or self.estimator is None:
            return
        estimate: Estimate | None = None
        for round_index in range(cfg.rounds):
            if self.canceled:
                return
            stored = self.store.followups(self.mission_id)
            planned = [f for f in stored if f["round"] == round_index]
            if not planned:
                self._progress(f"follow-ups: estimating (round {round_index + 1})")
                began = self._now()
                self._prefix = "followup_"
                try:
                    estimate = self._estimate(estimate)
                    self._spend("estimate", began)
                finally:
                    self._prefix = ""
                    self._flush_budget()
                if estimate is None or not estimate.sources:
                    return
                spent, done = self._candidate_history(estimate.sources, stored)
                plans = plan_followups(
                    estimate.sources,
                    self.plan.walls,
                    cfg,
                    spent_s=spent,
                    rounds_done=done,
                    ranges=self.plan.ranges,
                )
                if not plans:
                    self._progress(
                        "follow-ups: every candidate meets its goals or spent its budget"
                    )
                    return
                planned = self.store.add_followups(
                    self.mission_id,
                    round_index,
                    [(p.wall_id, p.u, p.z, len(p.points), p.round) for p in plans],
                )
            for followup in planned:
                if self.canceled:
                    return
                if followup["state"] == "planned":
                    self._run_followup(followup)

    def _candidate_history(
        self, sources: Sequence[EstimatedSource], stored: Sequence[dict[str, Any]]
    ) -> tuple[list[float], list[int]]:
        """Per candidate: sim s and rounds its earlier follow-ups took (the stored ones on
        its wall within ``match_radius``)."""
        radius = self.config.followup.match_radius
        spent: list[float] = []
        done: list[int] = []
        for source in sources:
            mine = [
                f
                for f in stored
                if f["wall_id"] == source.wall_id
                and math.hypot(float(f["u"]) - source.u, float(f["z"]) - source.z) <= radius
            ]
            spent.append(sum(float(f["sim_s"]) for f in mine))
            done.append(len(mine))
        return spent, done

    def _run_followup(self, followup: dict[str, Any]) -> None:
        """Drive to a base pose that reaches the follow-up's grid, sweep its rows standoff
        by standoff, store every reading tagged with the follow-up's number."""
        cfg = self.config.followup
        number = int(followup["followup"])
        index = len(self.plan.stations) + number
        wall = self._walls[int(followup["wall_id"])]
        label = f"follow-up {number + 1} (wall {wall.wall_id})"
        began = self._now()
        self._station, self._wall = index, wall.wall_id
        self._prefix = "followup_"
        published = [int(followup.get("readings", 0) or 0)]
        state, reason = "done", ""
        try:
            points = followup_points(
                wall,
                float(followup["u"]),
                float(followup["z"]),
                cfg,
                round_index=int(followup["shift"]),
                u_range=self.plan.ranges.get(wall.wall_id),
            )
            points = cut_columns(points, int(followup["points"]))
            poses = self._followup_poses(wall, float(followup["u"]), points)
            if not points or not poses:
                state, reason = "failed", "no base pose reaches the follow-up grid"
                return
            self._progress(f"{label}: driving")
            arrival = self._arrive(poses, wall.wall_id, index, label)
            if isinstance(arrival, str):
                state, reason = ("planned", "") if self.canceled else ("failed", arrival)
                return
            localised, fitted = arrival
            reach = self.config.reach.reachable(
                localised,
                np.array([p.position for p in points]),
                np.array([p.into_wall for p in points]),
            )
            world_to_base = np.linalg.inv(se2_to_matrix3d(localised))
            targets: dict[int, FloatArray] = {}
            for k, point in enumerate(points):
                if not reach[k]:
                    continue
                target = point
                if fitted:
                    standoff = abs(wall.distance(np.asarray(point.position)))
                    target = refine_with_lines(point, wall, fitted, standoff).point
                targets[k] = world_to_base @ target.tool_pose()
            self._progress(
                f"{label}: sweeping {len(targets)} of {len(points)} points "
                f"at {len(cfg.standoffs)} standoffs"
            )

            def keep(_ids: list[int], readings: Sequence[RadiationReading]) -> None:
                published[0] = self._store_followup(
                    number, index, wall.wall_id, readings, published[0]
                )

            for rows in _followup_rows(points, wall, set(targets)):
                if self.canceled:
                    break
                path = self._sweep_path(rows, targets, 0.45 * cfg.spacing)
                self._follow_path(index, path, cfg.sweep_speed, keep)
            if self.canceled:
                state = "planned"
        finally:
            self._prefix = ""
            self._flush_budget()
            self.store.finish_followup(
                self.mission_id, number, state, max(0.0, self._now() - began), reason
            )
            if reason:
                log.warning("%s: %s", label, reason)

    def _followup_poses(self, wall: Wall, u: float, points: Sequence[ScanPoint]) -> list[SE2]:
        """Base poses to try for a follow-up grid, best first: facing the wall at the
        candidate, at the survey stations' distance for the nearest standoff plus each
        of ``base_setbacks``, those the reach model says reach the most points first; then
        the survey's own stations on that wall (known to be free) that reach any."""
        if not points:
            return []
        reach = self.config.reach
        position = np.array([p.position for p in points])
        into = np.array([p.into_wall for p in points])
        on_wall = [s for s in self.plan.stations if s.wall_id == wall.wall_id]
        distances = [abs(wall.distance(np.array([s.pose.x, s.pose.y]))) for s in on_wall]
        nearest = min(abs(wall.distance(np.asarray(p.position))) for p in points)
        station_distance = float(np.median(distances)) if distances else None
        if station_distance is None:
            return []
        base = station_distance - self.spec.standoff + nearest
        scored: list[tuple[int, int, SE2]] = []
        for k, setback in enumerate(self.config.followup.base_setbacks):
            pose = facing_pose(wall, u, base + setback)
            scored.append((int(reach.reachable(pose, position, into).sum()), -k, pose))
        for k, station in enumerate(on_wall):
            for pose in [station.pose, *station.alternatives]:
                count = int(reach.reachable(pose, position, into).sum())
                # Behind every facing pose that reaches as much (they were tried first).
                scored.append((count, -100 - k, pose))
        best = max(c for c, _, _ in scored)
        if best == 0:
            return []
        facing = sorted(
            (x for x in scored[: len(self.config.followup.base_setbacks)] if x[0] == best),
            key=lambda x: -x[1],
        )
        fallback = sorted(
            (x for x in scored[len(self.config.followup.base_setbacks) :] if x[0] > 0),
            key=lambda x: (-x[0], -x[1]),
        )
        return [pose for _, _, pose in facing + fallback][:8]

    def _store_followup(
        self,
        number: int,
        index: int,
        wall_id: int,
        readings: Sequence[RadiationReading],
        published: int,
    ) -> int:
        """Store a follow-up sweep's readings (tagged ``number``) with their paths, publish
        each as a ``followup`` row; returns how many of the follow-up's are published."""
        located = [self._locate(index, r, lambda _p: wall_id) for r in readings]
        if not located:
            return published
        self.store.record_sweep(self.mission_id, located, [], self._localised, followup=number)
        wall = self._walls[wall_id]
        for r in located:
            if self.on_measurement:
                mid = np.asarray(r.mid)
                self.on_measurement(
                    MeasurementRecord(
                        mission_id=self.mission_id,
                        point_id=FOLLOWUP_POINT_ID0 + number * FOLLOWUP_ID_STRIDE + published,
                        wall_id=wall_id,
                        x=float(mid[0]),
                        y=float(mid[1]),
                        z=float(mid[2]),
                        u=wall.along(mid[:2]),
                        v=float(mid[2]),
                        dose_rate_usv_h=r.dose_rate_usv_h,
                        counts=r.counts,
                        dwell_s=r.dwell_s,
                        stamp=r.stamp,
                        status="measured",
                        kind="followup",
                    )
                )
            published += 1
        self._progress(f"follow-up {number + 1}: {published} readings")
        return published

    # --------------------------------------------------------- time budget

    def _spend(self, category: str, since: float) -> float:
        """Book the sim time since ``since`` to ``category``; returns now."""
        now = self._now()
        key = self._prefix + category
        self._budget[key] = self._budget.get(key, 0.0) + max(0.0, now - since)
        return now

    def _arm_budget(
        self, timing: MoveTiming | None, began: float, ended: float, motion: str
    ) -> None:
        """Split an arm move's sim time: planner wait, motion (its trajectory), settling."""
        total = max(0.0, ended - began)
        if timing is None or timing.started <= 0.0:
            key = self._prefix + motion
            self._budget[key] = self._budget.get(key, 0.0) + total
            return
        wait = max(0.0, timing.started - began) + max(0.0, ended - timing.arrived)
        settle = max(0.0, timing.arrived - timing.started - timing.duration)
        moving = max(0.0, total - wait - settle)
        for category, value in (
            ("planner_wait", wait),
            ("repark_settle", settle),
            (motion, moving),
        ):
            key = self._prefix + category
            self._budget[key] = self._budget.get(key, 0.0) + value

    def _flush_budget(self) -> None:
        if self._budget:
            self.store.add_time(self.mission_id, self._budget)
            self._budget = {}

    def _stow(self) -> str | None:
        """Stow the arm; ``None`` on success, else the reason (also in the progress)."""
        began = self._now()
        try:
            timing = self._call(self.arm.stow, transient=ARM_DEPENDENCY_CODES)
            self._arm_budget(timing, began, self._now(), "arm_transit")
            return None
        except MoveFailed as exc:
            self._spend("planner_wait", began)
            log.warning("station %d: stow failed (%s)", self._station, exc.message)
            self._progress(f"stow failed: {exc.message}", exc.code)
            return exc.message

    def _stow_before_driving(self) -> None:
        """Stow the arm before the base drives, backing it off first if a stow fails. The
        base never drives with the arm out: the base planner's footprint is the chassis,
        and a driving base would sweep an extended arm through the walls. A stow is done only if it arrived *and* no protective stop latched: a
        stop that halts the arm within the arrival tolerance of the stow still leaves it
        touching something, locked.

        Raises:
            MissionError: ``arm_not_stowed`` if the arm cannot be stowed.
        """
        reason = self._stowed_or_why()
        if reason is None:
            return
        if self._recover_from_stop() is None:  # no stop: back off along the last path
            try:
                self._call(self.arm.retreat, transient=ARM_DEPENDENCY_CODES)
            except MoveFailed as exc:
                log.warning("station %d: no back-off before the stow (%s)", self._station, exc)
        again = self._stowed_or_why()
        if again is not None:
            raise MissionError(
                f"the arm could not be stowed ({again}); the base does not drive with the arm out",
                code="arm_not_stowed",
            )

    def _stowed_or_why(self) -> str | None:
        """Stow; None if the arm is stowed with no protective stop latched, else why not."""
        reason = self._stow()
        if reason is not None:
            return reason
        fault = self._latched_stop()
        if fault is None:
            return None
        log.warning("station %d: stow ended in a protective stop (%s)", self._station, fault)
        return f"protective stop during the stow: {fault}"

    def _latched_stop(self) -> str | None:
        """The fault of a protective stop latched and not yet handled, else None."""
        return None if self.safety is None else self._call(self.safety.protective_stop)

    def _navigate(self, pose: SE2) -> None:
        """Drive the base to ``pose``; the drive must end with no protective stop latched.

        An arm contact while the base drives (the arm stowed: a part of it beyond the
        chassis outline the base planner plans, or something the planner did not know of
        above the chassis) stops the mission: the arm cannot back off along a path it did
        not take, and the base must not drive on into whatever it touched. The base
        adapter cancels the drive when the stop fires.

        Raises:
            MissionError: ``protective_stop`` if a stop latched during the drive.
            MoveFailed: the base did not get there.
        """
        try:
            self._call(
                partial(self.base.navigate, pose, self.config.tolerances),
                transient=BASE_DEPENDENCY_CODES,
                ready=self._localisation_fresh,
            )
        finally:
            fault = self._latched_stop()
            if fault is not None:
                self.protective_stops.append(fault)
                log.warning("station %d: %s while the base drove", self._station, fault)
                self._progress(f"protective stop while the base drove: {fault}", "protective_stop")
                raise MissionError(
                    f"the arm touched something while the base drove ({fault}); "
                    "the base stopped there",
                    code="protective_stop",
                )

    def _move_arm(self, tool: FloatArray, previous_ok: bool) -> str | None:
        """Try the arm moves; ``None`` on success, else the joined failure reasons."""
        attempts: list[tuple[str, int]] = ([("cartesian", 0)] if previous_ok else []) + list(
            self.config.arm_attempts
        )
        reasons: list[str] = []
        no_branch = False
        for planner, seed in attempts:
            if no_branch and seed > 0 and not self.config.reseed_after_ik_failure:
                reasons.append(f"{planner}#{seed}: skipped (no collision-free IK branch)")
                continue
            began = self._now()
            try:
                timing = self._call(
                    partial(self.arm.move_to, tool, planner=planner, ik_seed=seed),
                    transient=ARM_DEPENDENCY_CODES,
                )
                self._arm_budget(timing, began, self._now(), "arm_transit")
                return None
            except MoveFailed as exc:
                self._spend("planner_wait", began)
                reasons.append(f"{planner}#{seed}: {exc.message}")
                no_branch |= planner == "rrt_connect" and exc.code == "ik_failed"
                fault = self._recover_from_stop()
                if fault is not None:
                    reasons.append(f"protective stop: {fault}")
        return "; ".join(reasons)

    def _recover_from_stop(self) -> str | None:
        """After a failed arm move: if a protective stop is latched, record it, unlock and
        back the arm off along its last path (then stow if that fails). Returns the fault."""
        fault = self._latched_stop()
        if fault is None or self.safety is None:
            return None
        self.protective_stops.append(fault)
        log.warning("station %d: %s; backing off and re-planning", self._station, fault)
        self._progress(f"protective stop: {fault}; backing off", "protective_stop")
        self._call(self.safety.unlock)
        try:
            self._call(self.arm.retreat, transient=ARM_DEPENDENCY_CODES)
        except MoveFailed as exc:
            log.warning("back-off failed (%s); stowing", exc.message)
            self._stow()
        return fault

    def _measure(self, point: ScanPoint) -> None:
        dwell = self.spec.dwell
        began = self._now()
        reading = self._call(partial(self.sensors.integrate_radiation, dwell))
        self._spend("sweep_dwell", began)
        joints = self._call(self.sensors.joint_states)
        # The pose at the middle of the dwell: the detector stood still all along.
        pose = self._call(
            partial(self.sensors.pose_at, max(0.0, reading.stamp - reading.dwell_s / 2))
        )
        # The station's wall-line correction of the localised pose (identity without lines).
        pose = self._correction * pose
        detector = se2_to_matrix3d(pose) @ self.kinematics.detector_in_base(joints)
        x, y, z = (float(v) for v in detector[:3, 3])
        record = MeasurementRecord(
            mission_id=self.mission_id,
            point_id=point.point_id,
            wall_id=point.wall_id,
            x=x,
            y=y,
            z=z,
            u=point.u,
            v=point.v,
            dose_rate_usv_h=reading.dose_rate_usv_h,
            counts=reading.counts,
            dwell_s=reading.dwell_s,
            stamp=reading.stamp,
            status="measured",
        )
        stored = self.store.record(record, pose)
        if stored is not None and self.on_measurement:
            self.on_measurement(stored)
        self._progress(
            f"station {self._station + 1}/{len(self.plan.stations)}: point {point.point_id} measured"
        )

    def _defer_or_fail(
        self, station: Station, pending: list[int], deferred: dict[int, list[int]], reason: str
    ) -> None:
        nxt = self._next_station(station)
        for pid in pending:
            point = self._points[pid]
            if nxt is not None and pid in station.point_ids and self._reachable_from(nxt, point):
                deferred.setdefault(nxt.index, []).append(pid)
            else:
                self._store_outcome(point, "unreachable", reason)

    def _next_station(self, station: Station) -> Station | None:
        index = station.index + 1
        return self.plan.stations[index] if index < len(self.plan.stations) else None

    def _reachable_from(self, station: Station, point: ScanPoint) -> bool:
        reach = self.config.reach
        return bool(
            reach.reachable(station.pose, np.array([point.position]), np.array([point.into_wall]))[
                0
            ]
        )

    def _fitted_walls(self, pose: SE2) -> list[Wall]:
        """Walls seen by the lidar now, in ``map`` via the localised pose."""
        scan = self._call(self.sensors.latest_scan)
        if scan is None:
            return []
        points = scan_to_points(
            scan.ranges, scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max
        )
        # The scan is placed by the localised pose at its own stamp: the newest scan may be
        # from a moment before ``pose``'s, with the base still turning, and placed by
        # ``pose`` its lines were rotated and shifted (1.4° is 6 cm at 2.5 m) and the
        # correction followed them (a two_rooms station 15 cm off).
        at_scan = self._call(partial(self.sensors.pose_at, scan.stamp))
        lidar = at_scan * SE2(MOUNTS.lidar_xyz[0], MOUNTS.lidar_xyz[1], MOUNTS.lidar_yaw)
        in_map = lidar.apply(points)
        shoulder = pose.apply(ReachModel.shoulder_in_base()[:2].reshape(1, 2))[0]
        near = within_reach(in_map, shoulder, self.config.lidar_radius)
        robot = np.array([pose.x, pose.y])
        return [wall_from_segment(s, -1, robot) for s in self._extractor.extract(near)]

    def _store_outcome(self, point: ScanPoint, status: str, reason: str) -> None:
        record = MeasurementRecord(
            mission_id=self.mission_id,
            point_id=point.point_id,
            wall_id=point.wall_id,
            x=point.position[0],
            y=point.position[1],
            z=point.position[2],
            u=point.u,
            v=point.v,
            stamp=self._now(),
            status=status,  # type: ignore[arg-type]
            reason=reason[:4000],
        )
        stored = self.store.record(record)
        if stored is not None and self.on_measurement:
            self.on_measurement(stored)

    # ----------------------------------------------------------- plumbing

    def _call(
        self,
        fn: Callable[[], T],
        *,
        transient: frozenset[str] = frozenset(),
        ready: Callable[[], object] | None = None,
    ) -> T:
        """Call ``fn``; while a dependency is away, pause and retry the same call.

        A dependency is away when ``fn`` raises ``DependencyUnavailable``, or
        ``MoveFailed`` with a code in ``transient`` (e.g. the base planner rejecting a
        goal because the localisation lags). While paused the runner waits
        ``pause_poll_s`` sim seconds between tries and, if ``ready`` is given, retries only
        once ``ready()`` stops raising ``DependencyUnavailable`` (e.g. the localised pose
        is fresh). It gives up after ``pause_timeout_s`` sim seconds (or
        ``pause_wall_timeout_s`` wall seconds if the sim clock stalls) with a
        resumable ``MissionError``.
        """
        paused_sim: float | None = None
        paused_wall = 0.0
        while True:
            try:
                result = fn()
            except (DependencyUnavailable, MoveFailed) as exc:
                if isinstance(exc, MoveFailed) and exc.code not in transient:
                    if paused_sim is not None:
                        # The dependency is back (it answered); the move itself failed,
                        # which the caller handles while the mission runs again.
                        self._set_state("running", "dependency back")
                    raise
                code = (
                    "dependency_unavailable" if isinstance(exc, DependencyUnavailable) else exc.code
                )
                if paused_sim is None:
                    paused_sim, paused_wall = self._now(), time.monotonic()
                    self._set_state("paused", f"waiting for a dependency: {exc.message}", code)
                self._wait_while_paused(paused_sim, paused_wall, exc, code, ready)
                continue
            if paused_sim is not None:
                self._set_state("running", "dependency back")
            return result

    def _wait_while_paused(
        self,
        paused_sim: float,
        paused_wall: float,
        cause: MissionError,
        code: str,
        ready: Callable[[], object] | None,
    ) -> None:
        """Wait ``pause_poll_s`` sim seconds (and for ``ready``); raise once timed out."""
        while True:
            self._check_pause_timeout(paused_sim, paused_wall, cause, code)
            # Sim time: the dependency catches up with the sim, not with the wall clock.
            # Bounded in wall time per poll so a stalled clock still reaches the timeout.
            poll = self.config.pause_poll_s
            if self._wait_sim(poll, max(1.0, 5 * poll), 0.05) or self._cancel.is_set():
                raise MissionError("canceled while paused", code="canceled") from cause
            if ready is None:
                return
            try:
                ready()
                return
            except DependencyUnavailable as exc:
                cause = exc

    def _wait_sim(self, duration_s: float, wall_limit_s: float, poll_wall_s: float) -> bool:
        """Wait ``duration_s`` sim seconds, or ``wall_limit_s`` wall seconds if the sim
        clock stalls, polling every ``poll_wall_s`` wall seconds; True if canceled."""
        start_sim, start_wall = self._now(), time.monotonic()
        while self._now() - start_sim < duration_s:
            if time.monotonic() - start_wall > wall_limit_s:
                return False
            if self._cancel.wait(poll_wall_s):
                return True
        return False

    def _check_pause_timeout(
        self, paused_sim: float, paused_wall: float, cause: MissionError, code: str
    ) -> None:
        sim_paused = self._now() - paused_sim
        wall_paused = time.monotonic() - paused_wall
        if (
            sim_paused >= self.config.pause_timeout_s
            or wall_paused >= self.config.pause_wall_timeout_s
        ):
            raise MissionError(
                f"dependency unavailable for {sim_paused:.0f} sim s ({wall_paused:.0f} wall s): "
                f"{cause.message}",
                code=code,
            ) from cause

    def _localisation_fresh(self) -> None:
        """Raises ``DependencyUnavailable`` unless a localised pose at the current sim time exists."""
        self.sensors.pose_at(float(self.clock.now()))

    def _now(self) -> float:
        try:
            return float(self.clock.now())
        except DependencyUnavailable:
            return 0.0

    def _set_state(self, state: MissionState, detail: str, error_code: str = "") -> None:
        self.store.set_state(self.mission_id, state, detail, error_code)
        self._progress(detail, error_code)

    def _finish(
        self, state: MissionState, detail: str, code: str, sim_start: float, wall_start: float
    ) -> None:
        self._flush_budget()
        row = self.store.mission(self.mission_id)
        sim_elapsed = row.sim_elapsed + max(0.0, self._now() - sim_start)
        wall_elapsed = row.wall_elapsed + (time.monotonic() - wall_start)
        if code == "canceled":
            state = "canceled"
        self.store.set_state(
            self.mission_id, state, detail, code, sim_elapsed=sim_elapsed, wall_elapsed=wall_elapsed
        )
        self._progress(detail, code)

    def _progress(self, detail: str, error_code: str = "") -> None:
        if self.on_progress is None:
            return
        progress = self.store.progress(self.mission_id)
        self.on_progress(
            msgspec.structs.replace(
                progress,
                stamp=max(0.0, self._now()),
                station=self._station,
                stations=len(self.plan.stations),
                wall_id=self._wall,
                detail=detail[:4096],
                error_code=error_code,
            )
        )


def wall_gap_error(
    wall: Wall,
    planned: SE2,
    fitted: Sequence[Wall],
    localised: SE2,
    max_error: float = 0.06,
    min_length: float = 0.5,
) -> float:
    """Planned minus measured distance from the base centre to the wall it faces, m.

    ``planned``: the station pose against the map's ``wall``; measured: the localised
    pose against the lidar line the base looks straight at (its room-side normal within
    ~25° of the reverse heading, at least ``min_length`` long) whose gap is closest to
    the planned one. Positive: the base is too close. 0 if no such line lies within
    ``max_error`` of the plan: the map is off by half a cell at most, so a bigger
    difference means the line is something else (the stowed arm, an object by the
    wall), not a reason to move.
    """
    heading = np.array([np.cos(localised.yaw), np.sin(localised.yaw)])
    robot = np.array([localised.x, localised.y])
    at = np.array([planned.x, planned.y])
    planned_gap = abs(float(np.dot(at - np.asarray(wall.start), wall.normal)))
    best: float | None = None
    for line in fitted:
        if float(np.dot(line.normal, heading)) > -0.9 or line.length < min_length:
            continue
        error = planned_gap - abs(float(np.dot(robot - np.asarray(line.start), line.normal)))
        if abs(error) <= max_error and (best is None or abs(error) < abs(best)):
            best = error
    return 0.0 if best is None else best


#: Poses inside each U-turn between rows (its two ends come on top).
U_TURN_POSES = 7


def _u_turn(
    before: FloatArray, end: FloatArray, start: FloatArray, after: FloatArray, reach_back: float
) -> list[tuple[list[int], FloatArray]]:
    """Poses (4×4) of the half ellipse from row to row: ``end`` is the row's last point
    (reached from ``before``), ``start`` the next row's first (continuing to ``after``).
    The apex lies at the last column; the ends lie ``min(radius, reach_back)`` back
    along each row (inside the end points' cells, so a cut path that stops there still
    measures them); across, the semi-axis is half the row gap. The detector keeps
    ``end``'s orientation. Empty if the geometry is degenerate."""
    a, b = end[:3, 3], start[:3, 3]
    chord = b - a
    radius = float(np.linalg.norm(chord)) / 2
    direction = a - before[:3, 3]
    if radius < 1e-6:
        return []
    direction = direction - (direction @ chord) / (chord @ chord) * chord
    length = float(np.linalg.norm(direction))
    # The arc needs its radius of row on both sides (rows of one point have none).
    back = float(np.linalg.norm(after[:3, 3] - b))
    if length < min(radius, reach_back) + 1e-6 or back < min(radius, reach_back) + 1e-6:
        return []
    direction /= length
    along = min(radius, reach_back)
    centre = (a + b) / 2 - along * direction
    out: list[tuple[list[int], FloatArray]] = []
    for k in range(U_TURN_POSES + 2):
        theta = math.pi * k / (U_TURN_POSES + 1)
        pose = end.copy()
        pose[:3, 3] = (
            centre
            - radius * math.cos(theta) * chord / (2 * radius)
            + along * math.sin(theta) * direction
        )
        out.append(([], pose))
    return out


def _arm_positions(joints: JointState) -> list[float]:
    """The UR5 joints of a joint state in ``ARM_JOINTS`` order (all values if unnamed)."""
    index = {n: i for i, n in enumerate(joints.name)}
    if all(j in index for j in ARM_JOINTS):
        return [float(joints.position[index[j]]) for j in ARM_JOINTS]
    return [float(v) for v in joints.position]


def _moved(wall: Wall, transform: SE2) -> Wall:
    """``wall`` with both ends moved by ``transform`` (``map`` → ``map``)."""
    a, b = transform.apply(np.array([wall.start, wall.end]))
    return Wall(wall.wall_id, (float(a[0]), float(a[1])), (float(b[0]), float(b[1])))


def _followup_rows(
    points: Sequence[ScanPoint], wall: Wall, keep: set[int]
) -> list[list[list[int]]]:
    """A follow-up grid's point indices (only those in ``keep``) as sweep rows, one list
    of rows per standoff (nearest first, as laid out): each standoff's rows top to bottom,
    alternating direction along the wall (zig-zag)."""
    by_standoff: dict[float, dict[float, list[int]]] = {}
    for k, point in enumerate(points):
        if k not in keep:
            continue
        standoff = round(abs(wall.distance(np.asarray(point.position))), 4)
        by_standoff.setdefault(standoff, {}).setdefault(round(point.v, 6), []).append(k)
    out = []
    for rows in by_standoff.values():
        ordered = []
        for j, v in enumerate(sorted(rows, reverse=True)):
            row = sorted(rows[v], key=lambda k: points[k].u)
            ordered.append(row if j % 2 == 0 else row[::-1])
        out.append(ordered)
    return out
