"""The scan-mission service logic behind start/status/cancel/resume/list (no bus here).

:class:`MissionService` owns the results store and at most one running mission (a
worker thread running a :class:`~amber.services.scan_mission.runner.MissionRunner`). The
node maps its methods onto the query keys and gives it the bus-backed dependencies:
``get_map`` (occupancy grid from the localisation), ``get_pose`` (localised base pose)
and ``make_runner`` (a runner wired to the base, arm and sensors). When a mission ends
(completed, canceled or failed) its report is written to ``<results_dir>/<mission_id>/``.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from amber.common.geometry import SE2
from amber.common.messages.mission import (
    END_STATES,
    ListRequest,
    MissionListing,
    MissionProgress,
    MissionRef,
    StartRequest,
    valid_mission_id,
)
from amber.common.robot import BASE
from amber.services.scan_mission.drive import plan_passes
from amber.services.scan_mission.errors import MissionBusy, MissionError, UnknownMission
from amber.services.scan_mission.estimate import (
    PoissonMLEstimator,
    SourceEstimator,
    decode_estimate,
    encode_estimate,
    mission_readings,
)
from amber.services.scan_mission.report import write_report
from amber.services.scan_mission.runner import MissionRunner
from amber.services.scan_mission.stations import (
    GridMap,
    StationConfig,
    footprint_free,
    plan_room,
)
from amber.services.scan_mission.store import ResultsStore

log = logging.getLogger("amber.scan_mission")


class ReportWorker:
    """One daemon thread that draws every report, in order.

    One thread because matplotlib caches an open font per thread (its font cache is
    keyed by thread id): drawing each report on its mission's own thread left one more
    font file open, and its memory held, per mission (seen in the reliability soak). A
    daemon thread, not a ``ThreadPoolExecutor``, because the executor's workers are
    joined at interpreter exit: a SIGTERM while a report was drawn (seconds on a busy
    machine) then outlasted the supervisor's stop deadline and got the service SIGKILLed.
    """

    def __init__(self) -> None:
        self._queue: queue.Queue[tuple[Future[Any], Callable[[], Any]] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._work, name="report", daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[[], Any]) -> Future[Any]:
        """Queue ``fn``; its future holds the result or the exception."""
        future: Future[Any] = Future()
        self._queue.put((future, fn))
        return future

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            future, fn = item
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(fn())
            except BaseException as exc:  # handed to whoever waits on the future
                future.set_exception(exc)

    def shutdown(self, timeout: float) -> bool:
        """Stop after the queued reports, waiting at most ``timeout`` wall s; True if done."""
        self._queue.put(None)
        self._thread.join(timeout)
        return not self._thread.is_alive()


#: File name of the results database inside the results directory.
STORE_NAME = "results.sqlite"
#: Wall seconds a start/resume waits for the ended mission's report to be written.
REPORT_WAIT_S = 120.0


@dataclass
class ServiceConfig:
    """Service settings.

    Attributes:
        results_dir: Where the store and the per-mission report folders go.
        station: Station layout parameters.
        estimator: Source estimator (algorithm slot).
        evaluation: Optional callable giving a report's ``evaluation`` block (ground truth
            is only available in simulation; never used by the pipeline itself).
        stop_report_wait_s: Wall seconds a stop (SIGTERM) waits for a report still being
            drawn before the service exits without it (``amber mission report`` redraws
            it from the store); below the supervisor's stop deadline.
    """

    results_dir: Path = Path("results")
    station: StationConfig = field(default_factory=StationConfig)
    estimator: SourceEstimator = field(default_factory=PoissonMLEstimator)
    evaluation: Callable[[ResultsStore, str, Any], dict[str, Any] | None] | None = None
    stop_report_wait_s: float = 3.0


class MissionService:
    """start/status/cancel/resume/list over one results store; one mission runs at a time."""

    def __init__(
        self,
        config: ServiceConfig,
        *,
        get_map: Callable[[], GridMap],
        get_pose: Callable[[], SE2],
        make_runner: Callable[[ResultsStore, str], MissionRunner],
    ) -> None:
        self.config = config
        self.store = ResultsStore(Path(config.results_dir) / STORE_NAME)
        self.get_map = get_map
        self.get_pose = get_pose
        self.make_runner = make_runner
        self._lock = threading.Lock()
        self._runner: MissionRunner | None = None
        self._thread: threading.Thread | None = None
        self._current: str | None = None
        self._grid: GridMap | None = None
        self._latest: dict[str, MissionProgress] = {}
        # Missions accepted but not (yet) stored: planning, or planning failed.
        self._unplanned: dict[str, MissionProgress] = {}
        # Missions whose end could not be stored (a full disk): their state until resumed.
        self._unstored: dict[str, MissionProgress] = {}
        self._cancel_planning = threading.Event()
        # Set once the running mission has ended and only its report is left to write.
        self._reporting = threading.Event()
        self._report_thread = ReportWorker()

    # ------------------------------------------------------------ handlers

    def start(self, request: StartRequest) -> MissionProgress:
        """Accept a new mission at once (state ``planning``) and plan + run it in the worker.

        The reply carries the mission id; planning (map → walls → stations, seconds under
        load) happens off the query thread so the start query never times out. Follow the
        mission with ``status`` or ``scan_mission/state``: ``planning`` → ``running`` → ...
        A planning failure ends the mission ``failed`` with code ``planning_failed`` (or
        ``dependency_unavailable`` if the map/pose could not be had).
        """
        with self._lock:
            self._ensure_idle()
            mission_id = (
                request.mission_id or time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:6]
            )
            if not valid_mission_id(mission_id):
                raise MissionError(f"invalid mission id {mission_id!r}", code="invalid_request")
            if self.store.has_mission(mission_id) or mission_id in self._unplanned:
                raise MissionError(f"mission {mission_id} already exists", code="invalid_request")
            progress = MissionProgress(
                mission_id=mission_id, state="planning", detail="planning from the map"
            )
            self._unplanned[mission_id] = progress
            self._latest[mission_id] = progress
            self._runner = None
            self._current = mission_id
            self._cancel_planning.clear()
            self._reporting.clear()
            self._thread = threading.Thread(
                target=self._plan_and_run,
                args=(mission_id, request),
                name=f"mission:{mission_id}",
                daemon=True,
            )
            self._thread.start()
            return progress

    def _plan_and_run(self, mission_id: str, request: StartRequest) -> None:
        """Worker: plan from the map and the localised pose, store the plan, run it."""
        try:
            grid = self.get_map()
            pose = self.get_pose()
            plan = plan_room(grid, request.spec, pose, config=self.config.station)
            if request.spec.mode == "drive":
                turn_radius = BASE.circumscribed_radius + self.config.station.turn_clearance
                plan.passes = plan_passes(
                    partial(footprint_free, grid),
                    lambda pose: bool(
                        grid.clearance_at(np.array([[pose.x, pose.y]]))[0] >= turn_radius
                    ),
                    plan.walls,
                    plan.points,
                    request.spec,
                    self.config.station.drive,
                )
            if not plan.points:
                raise MissionError("the plan has no scan points", code="planning_failed")
            with self._lock:
                if self._cancel_planning.is_set():
                    raise MissionError("canceled while planning", code="canceled")
                self.store.create_mission(mission_id, request.spec, plan)
                self._grid = grid
                runner = self.make_runner(self.store, mission_id)
                self._runner = runner
                del self._unplanned[mission_id]
                # From now on the runner's progress (or the store) tells the state.
                self._latest.pop(mission_id, None)
        except Exception as exc:
            error = exc if isinstance(exc, MissionError) else None
            if error is None:
                log.exception("planning mission %s crashed", mission_id)
            state = "canceled" if error is not None and error.code == "canceled" else "failed"
            failed = MissionProgress(
                mission_id=mission_id,
                state=state,  # type: ignore[arg-type]
                detail=(error.message if error else "internal error while planning")[:4096],
                error_code=(error.code if error else "internal_error"),
            )
            log.warning("mission %s not started: %s", mission_id, failed.detail)
            self._unplanned[mission_id] = failed
            self._latest[mission_id] = failed
            return
        finally:
            self._cancel_planning.clear()
        self._run(runner, mission_id)

    def resume(self, request: MissionRef) -> MissionProgress:
        """Continue a stored mission from its last stored point (nothing redone)."""
        with self._lock:
            self._ensure_idle()
            mission_id = self._resolve(request.mission_id)
            if mission_id in self._unplanned:
                raise MissionError(
                    f"mission {mission_id} was never planned "
                    f"({self._unplanned[mission_id].detail}); start a new one",
                    code="not_resumable",
                )
            if self.store.mission(mission_id).state == "completed":
                raise MissionError(
                    f"mission {mission_id} is already completed", code="mission_completed"
                )
            if self._grid is None:
                try:
                    self._grid = self.get_map()
                except MissionError:
                    self._grid = None  # the report is drawn without the map
            self._launch(mission_id)
            return self.store.progress(mission_id)

    def status(self, request: MissionRef) -> MissionProgress:
        """Progress of a mission ("" = the current or latest).

        For the running mission this is the runner's latest progress (station, step);
        otherwise the stored state.
        """
        mission_id = self._resolve(request.mission_id)
        unplanned = self._unplanned.get(mission_id)
        if unplanned is not None:
            return unplanned
        latest = self._latest.get(mission_id)
        running = mission_id == self._current and self._alive()
        ended = self._reporting.is_set() or (latest is not None and latest.state in END_STATES)
        if running and ended:
            # The runner has ended (its end state may be published a moment before its
            # thread marks it so); the thread now fits the sources and writes the report.
            # A follower that read "not reporting" here wrote its scored report first and
            # had it overwritten by the service's (corridor: no source scores).
            return msgspec.structs.replace(
                latest or self.store.progress(mission_id), reporting=True
            )
        if latest is not None and running:
            return latest
        unstored = self._unstored.get(mission_id)
        if unstored is not None:
            return unstored
        return self.store.progress(mission_id)

    def note_progress(self, progress: MissionProgress) -> None:
        """Record a runner's progress (wire it into the runner's ``on_progress``)."""
        self._latest[progress.mission_id] = progress

    def cancel(self, request: MissionRef) -> MissionProgress:
        """Ask the running mission to stop (it stays resumable)."""
        mission_id = self._resolve(request.mission_id)
        with self._lock:
            if self._current == mission_id and self._alive():
                if self._runner is not None:
                    self._runner.cancel()
                else:  # still planning: it ends canceled before running
                    self._cancel_planning.set()
                    return self._unplanned[mission_id]
            else:
                raise MissionError(f"mission {mission_id} is not running", code="not_running")
        return self.store.progress(mission_id)

    def list(self, request: ListRequest) -> MissionListing:
        """Stored missions, newest first."""
        unplanned = list(reversed(self._unplanned.values()))
        stored = [
            self._unstored.get(m) or self.store.progress(m)
            for m in self.store.mission_ids(request.limit)
        ]
        return MissionListing(missions=(unplanned + stored)[: request.limit])

    # ------------------------------------------------------------- running

    def wait(self, timeout: float | None = None) -> bool:
        """Wait (wall clock) for the running mission's thread; True if none is left running."""
        thread = self._thread
        if thread is not None:
            thread.join(timeout)
        return not self._alive()

    def shutdown(self, timeout: float = 30.0) -> None:
        """Cancel the running mission, wait (at most ``timeout`` wall s) for it to end,
        give a report being drawn ``stop_report_wait_s``, close the store."""
        with self._lock:
            runner = self._runner
            self._cancel_planning.set()
        if runner is not None and self._alive():
            runner.cancel()
        deadline = time.monotonic() + timeout
        thread = self._thread
        while thread is not None and thread.is_alive() and not self._reporting.is_set():
            thread.join(min(0.1, max(0.0, deadline - time.monotonic())))
            if time.monotonic() >= deadline:
                break
        if not self._report_thread.shutdown(self.config.stop_report_wait_s):
            log.warning(
                "stopping without the report of mission %s (still being drawn): "
                "`amber mission report %s` draws it from the store",
                self._current,
                self._current,
            )
            return  # the report thread still reads the store: the process exit closes it
        self.store.close()

    def _alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _ensure_idle(self) -> None:
        if self._alive() and self._reporting.is_set() and self._thread is not None:
            # The mission has ended and its report is being written: a resume or a new
            # start right after "canceled"/"failed" waits for that rather than failing.
            self._thread.join(REPORT_WAIT_S)
        if self._alive():
            raise MissionBusy(f"mission {self._current} is running; cancel it first")

    def _resolve(self, mission_id: str) -> str:
        if mission_id:
            if mission_id in self._unplanned:
                return mission_id
            self.store.mission(mission_id)  # raises UnknownMission
            return mission_id
        if self._current is not None:
            return self._current
        latest = self.store.latest_mission()
        if latest is None:
            raise UnknownMission("no mission is stored yet")
        return latest

    def _launch(self, mission_id: str) -> None:
        self._unstored.pop(mission_id, None)
        runner = self.make_runner(self.store, mission_id)
        self._runner = runner
        self._current = mission_id
        self._reporting.clear()
        self._thread = threading.Thread(
            target=self._run, args=(runner, mission_id), name=f"mission:{mission_id}", daemon=True
        )
        self._thread.start()

    def _run(self, runner: MissionRunner, mission_id: str) -> None:
        try:
            state = runner.run()
            log.info("mission %s ended: %s", mission_id, state)
        except Exception:
            log.exception("mission %s crashed", mission_id)
            self.store.set_state(
                mission_id, "failed", "internal error (see the service log)", "internal_error"
            )
        self._reporting.set()
        if runner.unstored_end is not None:
            self._unstored[mission_id] = runner.unstored_end
            log.error("mission %s stopped: %s", mission_id, runner.unstored_end.detail)
            return  # no report: it could not be written either (resume writes it)
        try:
            self._report_thread.submit(lambda: self.write_report(mission_id)).result()
        except Exception:
            log.exception("report of mission %s failed", mission_id)

    def write_report(self, mission_id: str, out_dir: Path | None = None) -> Path:
        """Estimate sources and write the report of ``mission_id``; returns its folder."""
        plan = self.store.plan(mission_id)
        rows = self.store.rows(mission_id)
        readings = mission_readings(rows, self.store.readings(mission_id))
        # Start from the follow-ups' last estimate (the runner stored it), if any.
        saved = self.store.saved_estimate(mission_id, "followup")
        start = decode_estimate(saved) if saved is not None else None
        estimate = (
            self.config.estimator.estimate(readings, plan.walls, start)
            if len(readings.counts)
            else None
        )
        if estimate is not None:
            self.store.save_estimate(mission_id, "final", encode_estimate(estimate))
        evaluation = (
            self.config.evaluation(self.store, mission_id, estimate)
            if self.config.evaluation
            else None
        )
        folder = out_dir or Path(self.config.results_dir) / mission_id
        write_report(
            self.store,
            mission_id,
            folder,
            grid=self._grid,
            estimate=estimate,
            evaluation=evaluation,
        )
        return folder
