"""Scan-mission messages: the mission spec, progress, measurements, requests.

Keys: ``<robot>/scan_mission/srv/{start,status,cancel,resume,list}``,
``<robot>/scan_mission/state`` (:class:`MissionProgress`) and
``<robot>/scan_mission/measurements`` (:class:`MeasurementRecord`).

Lengths in m, times in simulation seconds, dose rates in µSv/h, positions in ``map``.
"""

from __future__ import annotations

import itertools
import re
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from amber.common.messages._base import (
    MAX_ITEMS,
    Finite,
    Message,
    Name,
    NonNegative,
    Stamp,
    Text,
)

MissionId = Annotated[str, Meta(max_length=64, pattern=r"^[A-Za-z0-9_.\-]*$")]
"""A mission id: letters, digits, ``_ . -`` (it names a results directory); "" = current."""

MissionState = Literal["planning", "running", "paused", "canceled", "completed", "failed"]

#: The states a mission ends in (a resume may start it again from canceled or failed).
END_STATES: tuple[MissionState, ...] = ("completed", "canceled", "failed")
"""``planning``: map → stations; ``running``; ``paused``: a dependency is unavailable and
the runner waits for it; ``canceled`` (resumable); ``completed``; ``failed`` (resumable)."""

PointStatus = Literal["measured", "unreachable", "skipped"]
"""``measured``: a real reading; ``unreachable``: the arm or base could not get there (the
row carries the reason, never a copied value); ``skipped``: planned but not attempted
because the map shows no collision-free base pose that reaches it (an obstacle in front
of that wall part); the reason says so."""

#: Largest number of scan heights a spec may ask for.
MAX_HEIGHTS = 64

ScanMode = Literal["sweep", "stop", "drive"]
"""``sweep``: continuous rows at a constant detector speed; ``stop``: stop and measure;
``drive``: the base drives along each straight, free wall section while the arm servoes
the detector along the row (sweep stations where it cannot drive)."""

#: Default detector speed along a sweep row, m/s (chosen by measurement:
#: docs/scan_mission.md, "Sweep speed").
DEFAULT_SWEEP_SPEED = 0.35


class MissionSpec(Message, kw_only=True):
    """What to scan.

    Attributes:
        walls: ``"all"`` or a list of wall ids (as numbered by the map's wall extraction,
            CCW around the room starting at the wall nearest the robot's start).
        goal: Optional ``[x, y, yaw]`` (m, m, rad in ``map``): start at this station as in
            the seed — the mission starts on the wall this pose faces, at its position along
            the wall, and continues wall after wall around the room.
        spacing: Along-wall distance between scan columns, m (the actual spacing is ≤ it).
            In ``sweep`` mode the columns are the waypoints of the rows and the cells the
            readings are binned into for the per-point rows; the readings themselves come
            every 0.1 s along the rows.
        heights: Detector heights above the floor, m, strictly increasing: an explicit
            override of the rows. ``None`` (default): rows ``row_pitch`` apart (at most)
            across ``band``, each at the centre of its strip.
        row_pitch: Largest vertical distance between rows when ``heights`` is not given, m.
        band: ``[low, high]`` heights of the wall band to survey, m; ``None`` (default): the
            band the station planner's reach model reaches at the standoff (reported in
            the plan and summary as ``band``). Area coverage is scored on this band.
        mode: ``sweep`` (default): the detector moves along each row at ``sweep_speed``
            and every 0.1 s reading is stored with its path; ``stop``: the seed's
            stop-and-measure, ``dwell`` seconds at every point; ``drive``: along each
            straight, free wall section the base drives parallel to the wall at
            ``sweep_speed`` while the arm servoes the detector along the row, one pass
            per row; the rest (corners, obstacles, short sections) is swept from
            stations as in ``sweep``.
        sweep_speed: Constant detector speed along the rows in ``sweep`` mode, m/s
            (docs/scan_mission.md says how the default was chosen).
        standoff: Detector centre to wall distance, m. 0.12 by default, the value the
            whole-room runs are measured with. At 0.08 the lowest row (0.5 m) failed on the
            real stack; that was later traced to the UR5 wrist meeting the chassis (see
            ``ReachModel.chassis_margin`` in the mission's station planner), not to the
            standoff, so smaller standoffs may work but are not measured.
        overlap: Along-wall overlap between consecutive station sections, m.
        dwell: Detector integration time per point, s.
        followups: After the survey, characterise each candidate source with follow-up
            scans (fine grids at two standoffs; the service's ``[runner.followup]``
            params); ``False``: the survey alone.
        name: Free label stored with the mission.
        world: Label of the world the mission runs in (reports only; never read).
    """

    walls: (
        Literal["all"]
        | Annotated[
            list[Annotated[int, Meta(ge=0, le=10_000)]], Meta(min_length=1, max_length=1000)
        ]
    ) = "all"
    goal: Annotated[list[Finite], Meta(min_length=3, max_length=3)] | None = None
    spacing: Annotated[float, Meta(ge=0.01, le=2.0)] = 0.10
    heights: (
        Annotated[
            list[Annotated[float, Meta(gt=0.0, le=5.0)]],
            Meta(min_length=1, max_length=MAX_HEIGHTS),
        ]
        | None
    ) = None
    row_pitch: Annotated[float, Meta(ge=0.02, le=1.0)] = 0.10
    band: (
        Annotated[list[Annotated[float, Meta(ge=0.0, le=5.0)]], Meta(min_length=2, max_length=2)]
        | None
    ) = None
    mode: ScanMode = "sweep"
    sweep_speed: Annotated[float, Meta(gt=0.0, le=1.0)] = DEFAULT_SWEEP_SPEED
    standoff: Annotated[float, Meta(ge=0.01, le=0.5)] = 0.12
    overlap: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.10
    dwell: Annotated[float, Meta(gt=0.0, le=600.0)] = 1.0
    followups: bool = True
    name: Name = ""
    world: Name = ""

    def __post_init__(self) -> None:
        heights = self.heights or []
        if any(b <= a for a, b in itertools.pairwise(heights)):
            raise ValueError("heights must be strictly increasing")
        if self.band is not None and self.band[1] <= self.band[0]:
            raise ValueError("band must be [low, high] with low < high")
        if isinstance(self.walls, list) and len(set(self.walls)) != len(self.walls):
            raise ValueError("walls lists a wall twice")


class StartRequest(Message, kw_only=True):
    """Start a mission; ``mission_id`` "" lets the service choose one."""

    spec: MissionSpec = msgspec.field(default_factory=MissionSpec)
    mission_id: MissionId = ""


class MissionRef(Message, kw_only=True):
    """Names a mission (status, cancel, resume); "" means the current or latest one."""

    mission_id: MissionId = ""


class ListRequest(Message, kw_only=True):
    """List stored missions, newest first, at most ``limit``."""

    limit: Annotated[int, Meta(ge=1, le=1000)] = 50


class PointCounts(msgspec.Struct, forbid_unknown_fields=True):
    """Scan-point tallies of a mission."""

    planned: Annotated[int, Meta(ge=0)] = 0
    measured: Annotated[int, Meta(ge=0)] = 0
    unreachable: Annotated[int, Meta(ge=0)] = 0
    skipped: Annotated[int, Meta(ge=0)] = 0

    @property
    def done(self) -> int:
        """Points with a final row (measured, unreachable or skipped)."""
        return self.measured + self.unreachable + self.skipped


class MissionProgress(Message, kw_only=True):
    """``<robot>/scan_mission/state`` and the reply of status/cancel/resume/start.

    Attributes:
        mission_id: The mission.
        state: See :data:`MissionState`.
        stamp: Sim time of this progress, s.
        station: Index of the current station (0-based), -1 before the first.
        stations: Number of planned stations.
        wall_id: Wall being scanned, -1 if none.
        points: Tallies.
        fraction: Share of planned points with a final row, 0–1.
        detail: Human note (current step or the last error).
        error_code: Machine-readable code of the failure or pause cause, "" if none.
        reporting: True while the service, after an end state, still fits the sources and
            writes the report (a whole-room fit takes minutes); a client that reads the
            report waits until it is False.
    """

    mission_id: MissionId
    state: MissionState
    stamp: Stamp = 0.0
    station: Annotated[int, Meta(ge=-1)] = -1
    stations: Annotated[int, Meta(ge=0)] = 0
    wall_id: Annotated[int, Meta(ge=-1)] = -1
    points: PointCounts = msgspec.field(default_factory=PointCounts)
    fraction: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.0
    detail: Text = ""
    error_code: Name = ""
    reporting: bool = False


class MissionListing(Message, kw_only=True):
    """Reply of ``list``."""

    missions: Annotated[list[MissionProgress], Meta(max_length=1000)] = msgspec.field(
        default_factory=list
    )


class MeasurementRecord(Message, kw_only=True):
    """One stored row (``<robot>/scan_mission/measurements``), the documented results columns.

    Attributes:
        mission_id, point_id: Identity; a point has at most one row per mission.
        seq: Order in which rows were stored (1-based).
        wall_id: Wall the point lies on.
        x, y, z: Detector position in ``map``, m: from measured joint states and the
            localised pose at the reading's stamp when measured; the planned position
            otherwise.
        u, v: Along-wall position from the wall's start and height above the floor, m.
        dose_rate_usv_h, counts, dwell_s: The reading; ``None`` unless measured.
        stamp: Sim time the row was taken, s.
        status: See :data:`PointStatus`.
        reason: Why a point is unreachable or skipped, "" when measured.
        kind: ``survey``: a planned point's row (stored); ``followup``: one reading of a
            follow-up scan around a candidate source, published as it is stored (the
            store keeps it in its readings with the detector's path; ``point_id`` is then
            a reading number, never a plan's point id).
    """

    mission_id: MissionId
    point_id: Annotated[int, Meta(ge=0)]
    seq: Annotated[int, Meta(ge=0)] = 0
    wall_id: Annotated[int, Meta(ge=0)]
    x: Finite
    y: Finite
    z: Finite
    u: Finite
    v: Finite
    dose_rate_usv_h: NonNegative | None = None
    counts: Annotated[int, Meta(ge=0, le=2**53)] | None = None
    dwell_s: NonNegative | None = None
    stamp: Stamp = 0.0
    status: PointStatus = "measured"
    reason: Text = ""
    kind: Literal["survey", "followup"] = "survey"

    def __post_init__(self) -> None:
        has_reading = self.dose_rate_usv_h is not None
        if self.status == "measured" and not has_reading:
            raise ValueError("a measured row needs dose_rate_usv_h")
        if self.status != "measured" and (has_reading or self.counts is not None):
            raise ValueError("only a measured row carries a reading")
        if self.status != "measured" and not self.reason:
            raise ValueError(f"a {self.status} row needs a reason")


def valid_mission_id(text: str) -> bool:
    """True if ``text`` is a non-empty mission id (safe as a directory name)."""
    return (
        bool(text)
        and len(text) <= 64
        and re.fullmatch(r"[A-Za-z0-9_.\-]+", text) is not None
        and text not in {".", ".."}
    )


__all__ = [
    "MAX_ITEMS",
    "ListRequest",
    "MeasurementRecord",
    "MissionId",
    "MissionListing",
    "MissionProgress",
    "MissionRef",
    "MissionSpec",
    "MissionState",
    "PointCounts",
    "PointStatus",
    "ScanMode",
    "StartRequest",
    "valid_mission_id",
]
