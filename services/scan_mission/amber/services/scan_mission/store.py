"""Durable results store: SQLite in WAL mode with ``synchronous=FULL``.

Every measurement is its own transaction, committed before the runner moves on, so a
crash (``kill -9``, power loss) loses at most the reading being taken and never a stored
one. ``UNIQUE(mission_id, point_id)`` makes a point's row unique: a resumed mission
skips points that have a row and can never store one twice. Unreachable and skipped
points are rows too, with their reason and no reading (a CHECK constraint forbids a
value on them), so "never a copied value" holds in the schema itself.

Tables: ``missions`` (spec, plan, state), ``planned_points`` (every point of the plan,
written once at planning), ``measurements`` (one row per point that has an outcome),
``base_poses`` (localised pose on arrival at each station, for the top view and the
evaluation), ``readings`` (sweep mode: every 0.1 s detector reading with the detector's
path over its integration window, orientation and measured joints; a follow-up scan's
readings carry the number of their follow-up in ``followup``, the survey's NULL),
``followups`` (each planned follow-up scan: the candidate's wall, along-wall position and
height, its round, point count, state and sim time), ``estimates`` (the source estimate
of a stage, ``followup`` or ``final``, encoded by its writer) and ``time_budget`` (sim seconds
per activity, summed over runs and resumes).

A sweep's readings and the rows of the points it measured are one transaction: a crash
mid-sweep loses that sweep (the resumed mission sweeps it again) and never leaves
readings whose points look unmeasured, or the reverse.

Back-compatibility: the tables are created if missing, so a store written before
``readings``/``time_budget``/``followups`` existed opens unchanged (``readings`` gets its
``followup`` column added); a stored spec without ``mode`` (a
mission planned before sweeps existed) reads back as ``mode = "stop"``, which is what ran.
"""

from __future__ import annotations

import errno
import json
import os
import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec

from amber.common.geometry import SE2
from amber.common.messages.mission import (
    MeasurementRecord,
    MissionProgress,
    MissionSpec,
    MissionState,
    PointCounts,
)
from amber.services.scan_mission.drive import DrivePass
from amber.services.scan_mission.errors import DiskFull, StoreError, UnknownMission
from amber.services.scan_mission.scan_points import ScanPoint, Wall
from amber.services.scan_mission.stations import BlockedPart, RoomPlan, Station

SCHEMA = """
CREATE TABLE IF NOT EXISTS missions (
    mission_id TEXT PRIMARY KEY,
    created_wall REAL NOT NULL,
    updated_wall REAL NOT NULL,
    spec TEXT NOT NULL,
    plan TEXT,
    state TEXT NOT NULL,
    detail TEXT NOT NULL DEFAULT '',
    error_code TEXT NOT NULL DEFAULT '',
    sim_start REAL,
    sim_end REAL,
    sim_elapsed REAL NOT NULL DEFAULT 0,
    wall_elapsed REAL NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS planned_points (
    mission_id TEXT NOT NULL REFERENCES missions(mission_id),
    point_id INTEGER NOT NULL,
    station INTEGER NOT NULL,
    wall_id INTEGER NOT NULL,
    u REAL NOT NULL, v REAL NOT NULL, col INTEGER NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
    into_x REAL NOT NULL, into_y REAL NOT NULL,
    PRIMARY KEY (mission_id, point_id)
);
CREATE TABLE IF NOT EXISTS measurements (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    mission_id TEXT NOT NULL REFERENCES missions(mission_id),
    point_id INTEGER NOT NULL,
    mission_seq INTEGER NOT NULL,
    wall_id INTEGER NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
    u REAL NOT NULL, v REAL NOT NULL,
    dose_rate_usv_h REAL, counts INTEGER, dwell_s REAL,
    stamp REAL NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('measured', 'unreachable', 'skipped')),
    reason TEXT NOT NULL DEFAULT '',
    base_x REAL, base_y REAL, base_yaw REAL,
    wall_time REAL NOT NULL,
    UNIQUE (mission_id, point_id),
    CHECK ((status = 'measured') = (dose_rate_usv_h IS NOT NULL)),
    CHECK (status = 'measured' OR (counts IS NULL AND reason != ''))
);
CREATE TABLE IF NOT EXISTS readings (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    mission_id TEXT NOT NULL REFERENCES missions(mission_id),
    station INTEGER NOT NULL,
    wall_id INTEGER NOT NULL,
    stamp REAL NOT NULL,
    dwell_s REAL NOT NULL CHECK (dwell_s > 0),
    counts INTEGER NOT NULL CHECK (counts >= 0),
    dose_rate_usv_h REAL NOT NULL,
    x0 REAL NOT NULL, y0 REAL NOT NULL, z0 REAL NOT NULL,
    x1 REAL NOT NULL, y1 REAL NOT NULL, z1 REAL NOT NULL,
    qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL, qw REAL NOT NULL,
    joints0 TEXT NOT NULL, joints1 TEXT NOT NULL,
    base_x REAL NOT NULL, base_y REAL NOT NULL, base_yaw REAL NOT NULL,
    wall_time REAL NOT NULL,
    followup INTEGER
);
CREATE INDEX IF NOT EXISTS readings_by_mission ON readings (mission_id, seq);
CREATE TABLE IF NOT EXISTS time_budget (
    mission_id TEXT NOT NULL REFERENCES missions(mission_id),
    category TEXT NOT NULL,
    sim_s REAL NOT NULL DEFAULT 0,
    PRIMARY KEY (mission_id, category)
);
CREATE TABLE IF NOT EXISTS followups (
    mission_id TEXT NOT NULL REFERENCES missions(mission_id),
    followup INTEGER NOT NULL,
    round INTEGER NOT NULL,
    shift INTEGER NOT NULL DEFAULT 0,
    wall_id INTEGER NOT NULL,
    u REAL NOT NULL, z REAL NOT NULL,
    points INTEGER NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('planned', 'done', 'failed')),
    reason TEXT NOT NULL DEFAULT '',
    sim_s REAL NOT NULL DEFAULT 0,
    PRIMARY KEY (mission_id, followup)
);
CREATE TABLE IF NOT EXISTS estimates (
    mission_id TEXT NOT NULL REFERENCES missions(mission_id),
    stage TEXT NOT NULL,
    data BLOB NOT NULL,
    wall_time REAL NOT NULL,
    PRIMARY KEY (mission_id, stage)
);
CREATE TABLE IF NOT EXISTS base_poses (
    mission_id TEXT NOT NULL REFERENCES missions(mission_id),
    station INTEGER NOT NULL,
    stamp REAL NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, yaw REAL NOT NULL,
    true_x REAL, true_y REAL, true_yaw REAL
);
"""


@dataclass(frozen=True)
class SweepReading:
    """One detector reading taken while sweeping, with where the detector was.

    Attributes:
        station, wall_id: Station index and the wall being swept.
        stamp: End of the integration window, sim s; it began ``dwell_s`` earlier.
        dwell_s, counts, dose_rate_usv_h: The reading.
        start, end: Detector centre in ``map`` at the window's start and end, m (from the
            measured joint states and the station's corrected localised pose).
        orientation: Detector orientation in ``map`` at mid-window, quaternion (x, y, z, w).
        joints_start, joints_end: Measured arm joints at the window's ends, rad.
        base: Corrected localised base pose the positions were computed with.
    """

    station: int
    wall_id: int
    stamp: float
    dwell_s: float
    counts: int
    dose_rate_usv_h: float
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    joints_start: tuple[float, ...]
    joints_end: tuple[float, ...]
    base: SE2

    @property
    def mid(self) -> tuple[float, float, float]:
        """Detector centre at mid-window, m."""
        return (
            (self.start[0] + self.end[0]) / 2,
            (self.start[1] + self.end[1]) / 2,
            (self.start[2] + self.end[2]) / 2,
        )


@dataclass(frozen=True)
class MissionRow:
    """A stored mission's header."""

    mission_id: str
    spec: MissionSpec
    state: MissionState
    detail: str
    error_code: str
    created_wall: float
    sim_elapsed: float
    wall_elapsed: float


class ResultsStore:
    """The SQLite results store (thread-safe: one connection behind a lock).

    Args:
        path: Database file; its directory is created.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        try:
            # isolation_level=None: we issue BEGIN/COMMIT ourselves, one transaction per write.
            self._db = sqlite3.connect(
                self.path, isolation_level=None, check_same_thread=False, timeout=30.0
            )
            self._db.row_factory = sqlite3.Row
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise StoreError(f"{self.path}: could not enable WAL (got {mode})")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(SCHEMA)
            columns = {r[1] for r in self._db.execute("PRAGMA table_info(readings)")}
            if "followup" not in columns:
                self._db.execute("ALTER TABLE readings ADD COLUMN followup INTEGER")
        except sqlite3.Error as exc:
            raise self._error(exc) from exc

    def _error(self, exc: sqlite3.Error) -> StoreError:
        """The store error for ``exc``: :class:`DiskFull` (naming the disk) if the file
        system is full."""
        full = getattr(exc, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL or (
            isinstance(exc.__context__, OSError) and exc.__context__.errno == errno.ENOSPC
        )
        if full:
            return DiskFull(f"results disk full: {describe_disk(self.path.parent)} ({exc})")
        return StoreError(f"{self.path}: {exc}")

    def close(self) -> None:
        """Close the connection."""
        with self._lock:
            self._db.close()

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            try:
                self._db.execute("BEGIN IMMEDIATE")
                try:
                    yield self._db
                    self._db.execute("COMMIT")
                except BaseException:
                    # SQLite may have rolled back already (a full disk does: SQLITE_FULL);
                    # the original error is the one to report.
                    if self._db.in_transaction:
                        with suppress(sqlite3.Error):
                            self._db.execute("ROLLBACK")
                    raise
            except sqlite3.Error as exc:
                raise self._error(exc) from exc

    # ------------------------------------------------------------- missions

    def create_mission(self, mission_id: str, spec: MissionSpec, plan: RoomPlan) -> None:
        """Store a new mission with its plan and every planned point (one transaction).

        Raises:
            StoreError: if the id exists.
        """
        station_of = {pid: s.index for s in plan.stations for pid in s.point_ids}
        now = time.time()
        with self._transaction() as db:
            if db.execute("SELECT 1 FROM missions WHERE mission_id = ?", (mission_id,)).fetchone():
                raise StoreError(f"mission {mission_id} already exists", code="mission_exists")
            db.execute(
                "INSERT INTO missions (mission_id, created_wall, updated_wall, spec, plan, state) VALUES (?, ?, ?, ?, ?, ?)",
                (
                    mission_id,
                    now,
                    now,
                    msgspec.json.encode(spec).decode(),
                    json.dumps(plan_to_json(plan)),
                    "planning",
                ),
            )
            db.executemany(
                "INSERT INTO planned_points VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [
                    (
                        mission_id,
                        p.point_id,
                        station_of.get(p.point_id, -1),
                        p.wall_id,
                        p.u,
                        p.v,
                        p.column,
                        *p.position,
                        *p.into_wall,
                    )
                    for p in plan.points
                ],
            )

    def set_state(
        self,
        mission_id: str,
        state: MissionState,
        detail: str = "",
        error_code: str = "",
        *,
        sim_elapsed: float | None = None,
        wall_elapsed: float | None = None,
    ) -> None:
        """Update a mission's state (and optionally its accumulated durations, s)."""
        with self._transaction() as db:
            cur = db.execute(
                "UPDATE missions SET state = ?, detail = ?, error_code = ?, updated_wall = ?,"
                " sim_elapsed = COALESCE(?, sim_elapsed), wall_elapsed = COALESCE(?, wall_elapsed) WHERE mission_id = ?",
                (state, detail, error_code, time.time(), sim_elapsed, wall_elapsed, mission_id),
            )
            if cur.rowcount == 0:
                raise UnknownMission(f"no mission {mission_id}")

    def has_mission(self, mission_id: str) -> bool:
        """True if ``mission_id`` is stored."""
        with self._lock:
            row = self._db.execute(
                "SELECT 1 FROM missions WHERE mission_id = ?", (mission_id,)
            ).fetchone()
        return row is not None

    def mission(self, mission_id: str) -> MissionRow:
        """The mission header. Raises :class:`UnknownMission`."""
        with self._lock:
            row = self._db.execute(
                "SELECT * FROM missions WHERE mission_id = ?", (mission_id,)
            ).fetchone()
        if row is None:
            raise UnknownMission(f"no mission {mission_id}")
        return MissionRow(
            mission_id=row["mission_id"],
            spec=decode_spec(row["spec"]),
            state=row["state"],
            detail=row["detail"],
            error_code=row["error_code"],
            created_wall=row["created_wall"],
            sim_elapsed=row["sim_elapsed"],
            wall_elapsed=row["wall_elapsed"],
        )

    def plan(self, mission_id: str) -> RoomPlan:
        """The stored plan (walls, points, stations). Raises :class:`UnknownMission`."""
        with self._lock:
            row = self._db.execute(
                "SELECT plan FROM missions WHERE mission_id = ?", (mission_id,)
            ).fetchone()
            points = self._db.execute(
                "SELECT * FROM planned_points WHERE mission_id = ? ORDER BY point_id", (mission_id,)
            ).fetchall()
        if row is None:
            raise UnknownMission(f"no mission {mission_id}")
        plan = plan_from_json(json.loads(row["plan"]))
        plan.points = [
            ScanPoint(
                r["wall_id"],
                r["u"],
                r["v"],
                r["col"],
                (r["x"], r["y"], r["z"]),
                (r["into_x"], r["into_y"]),
                r["point_id"],
            )
            for r in points
        ]
        return plan

    def mission_ids(self, limit: int = 50) -> list[str]:
        """Stored mission ids, newest first."""
        with self._lock:
            rows = self._db.execute(
                "SELECT mission_id FROM missions ORDER BY created_wall DESC, rowid DESC LIMIT ?",
                (limit,),
            ).fetchall()
        return [r[0] for r in rows]

    def latest_mission(self) -> str | None:
        """Id of the most recently created mission, if any."""
        ids = self.mission_ids(1)
        return ids[0] if ids else None

    # --------------------------------------------------------- measurements

    def record(
        self, record: MeasurementRecord, base: SE2 | None = None
    ) -> MeasurementRecord | None:
        """Store one point's outcome in its own committed transaction.

        Returns:
            The record with its per-mission ``seq``, or ``None`` if the point already had
            a row (nothing is written: a point is never stored twice).
        """
        with self._transaction() as db:
            return self._insert_record(db, record, base)

    @staticmethod
    def _insert_record(
        db: sqlite3.Connection, record: MeasurementRecord, base: SE2 | None
    ) -> MeasurementRecord | None:
        """Insert one point row inside the caller's transaction (None if it had one)."""
        if db.execute(
            "SELECT 1 FROM measurements WHERE mission_id = ? AND point_id = ?",
            (record.mission_id, record.point_id),
        ).fetchone():
            return None
        seq = (
            int(
                db.execute(
                    "SELECT COUNT(*) FROM measurements WHERE mission_id = ?",
                    (record.mission_id,),
                ).fetchone()[0]
            )
            + 1
        )
        db.execute(
            "INSERT INTO measurements (mission_id, point_id, mission_seq, wall_id, x, y, z, u, v, dose_rate_usv_h, counts, dwell_s,"
            " stamp, status, reason, base_x, base_y, base_yaw, wall_time) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                record.mission_id,
                record.point_id,
                seq,
                record.wall_id,
                record.x,
                record.y,
                record.z,
                record.u,
                record.v,
                record.dose_rate_usv_h,
                record.counts,
                record.dwell_s,
                record.stamp,
                record.status,
                record.reason,
                base.x if base else None,
                base.y if base else None,
                base.yaw if base else None,
                time.time(),
            ),
        )
        return msgspec.structs.replace(record, seq=seq)

    def record_sweep(
        self,
        mission_id: str,
        readings: Sequence[SweepReading],
        records: Sequence[MeasurementRecord],
        base: SE2 | None = None,
        *,
        followup: int | None = None,
    ) -> list[MeasurementRecord]:
        """Store a sweep's readings and the rows of the points it measured, one transaction.

        ``followup``: the number of the follow-up scan the readings belong to (``None``:
        the survey). Returns the point rows actually written (with their ``seq``); a point
        that already had a row is left as it was.
        """
        now = time.time()
        written: list[MeasurementRecord] = []
        with self._transaction() as db:
            db.executemany(
                "INSERT INTO readings (mission_id, station, wall_id, stamp, dwell_s, counts, dose_rate_usv_h,"
                " x0, y0, z0, x1, y1, z1, qx, qy, qz, qw, joints0, joints1, base_x, base_y, base_yaw, wall_time, followup)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [
                    (
                        mission_id,
                        r.station,
                        r.wall_id,
                        r.stamp,
                        r.dwell_s,
                        r.counts,
                        r.dose_rate_usv_h,
                        *r.start,
                        *r.end,
                        *r.orientation,
                        json.dumps([float(v) for v in r.joints_start]),
                        json.dumps([float(v) for v in r.joints_end]),
                        r.base.x,
                        r.base.y,
                        r.base.yaw,
                        now,
                        followup,
                    )
                    for r in readings
                ],
            )
            for record in records:
                stored = self._insert_record(db, record, base)
                if stored is not None:
                    written.append(stored)
        return written

    def readings(self, mission_id: str) -> list[dict[str, Any]]:
        """The sweep readings of a mission in storage order, as dicts (joints decoded)."""
        with self._lock:
            rows = self._db.execute(
                "SELECT * FROM readings WHERE mission_id = ? ORDER BY seq", (mission_id,)
            ).fetchall()
        out = []
        for r in rows:
            row = dict(r)
            row["joints0"] = json.loads(row["joints0"])
            row["joints1"] = json.loads(row["joints1"])
            out.append(row)
        return out

    # ------------------------------------------------------------ follow-ups

    def add_followups(
        self,
        mission_id: str,
        round_index: int,
        planned: Sequence[tuple[int, float, float, int, int]],
    ) -> list[dict[str, Any]]:
        """Store the mission's round ``round_index`` of follow-ups, each ``(wall_id, u, z,
        points, shift)`` (u, z in m; ``shift``: the candidate's own round, which offsets its
        grid), in one transaction, numbered after the earlier ones; returns their rows."""
        with self._transaction() as db:
            first = int(
                db.execute(
                    "SELECT COALESCE(MAX(followup), -1) + 1 FROM followups WHERE mission_id = ?",
                    (mission_id,),
                ).fetchone()[0]
            )
            db.executemany(
                "INSERT INTO followups (mission_id, followup, round, shift, wall_id, u, z, points,"
                " state) VALUES (?, ?, ?, ?, ?, ?, ?, ?, 'planned')",
                [
                    (mission_id, first + k, round_index, shift, wall_id, u, z, points)
                    for k, (wall_id, u, z, points, shift) in enumerate(planned)
                ],
            )
        return [f for f in self.followups(mission_id) if f["followup"] >= first]

    def followups(self, mission_id: str) -> list[dict[str, Any]]:
        """The mission's follow-ups in order, as dicts (``readings``: how many are stored)."""
        with self._lock:
            rows = self._db.execute(
                "SELECT f.*, (SELECT COUNT(*) FROM readings r WHERE r.mission_id = f.mission_id"
                " AND r.followup = f.followup) AS readings"
                " FROM followups f WHERE f.mission_id = ? ORDER BY f.followup",
                (mission_id,),
            ).fetchall()
        return [dict(r) for r in rows]

    def finish_followup(
        self, mission_id: str, followup: int, state: str, sim_s: float, reason: str = ""
    ) -> None:
        """Mark a follow-up ``done`` or ``failed`` (with why) and add the sim s it took."""
        with self._transaction() as db:
            db.execute(
                "UPDATE followups SET state = ?, reason = ?, sim_s = sim_s + ?"
                " WHERE mission_id = ? AND followup = ?",
                (state, reason[:4000], float(sim_s), mission_id, followup),
            )

    def save_estimate(self, mission_id: str, stage: str, data: bytes) -> None:
        """Store (replace) the encoded source estimate of ``stage`` (one transaction)."""
        with self._transaction() as db:
            db.execute(
                "INSERT OR REPLACE INTO estimates (mission_id, stage, data, wall_time)"
                " VALUES (?, ?, ?, ?)",
                (mission_id, stage, data, time.time()),
            )

    def saved_estimate(self, mission_id: str, stage: str) -> bytes | None:
        """The encoded estimate of ``stage``, if one was stored."""
        with self._lock:
            row = self._db.execute(
                "SELECT data FROM estimates WHERE mission_id = ? AND stage = ?",
                (mission_id, stage),
            ).fetchone()
        return bytes(row[0]) if row is not None else None

    def add_time(self, mission_id: str, seconds: dict[str, float]) -> None:
        """Add sim seconds per activity to the mission's time budget (one transaction)."""
        with self._transaction() as db:
            db.executemany(
                "INSERT INTO time_budget (mission_id, category, sim_s) VALUES (?, ?, ?)"
                " ON CONFLICT (mission_id, category) DO UPDATE SET sim_s = sim_s + excluded.sim_s",
                [(mission_id, k, float(v)) for k, v in seconds.items() if v],
            )

    def time_budget(self, mission_id: str) -> dict[str, float]:
        """Sim seconds per activity recorded for a mission."""
        with self._lock:
            rows = self._db.execute(
                "SELECT category, sim_s FROM time_budget WHERE mission_id = ?", (mission_id,)
            ).fetchall()
        return {str(r[0]): float(r[1]) for r in rows}

    def record_base_pose(
        self, mission_id: str, station: int, stamp: float, pose: SE2, true_pose: SE2 | None = None
    ) -> None:
        """Store the localised (and, for evaluation, the true) base pose at a station."""
        with self._transaction() as db:
            db.execute(
                "INSERT INTO base_poses VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    mission_id,
                    station,
                    stamp,
                    pose.x,
                    pose.y,
                    pose.yaw,
                    *(true_pose.as_tuple() if true_pose else (None, None, None)),
                ),
            )

    def base_poses(self, mission_id: str) -> list[dict[str, Any]]:
        """Stored base poses in order."""
        with self._lock:
            rows = self._db.execute(
                "SELECT * FROM base_poses WHERE mission_id = ? ORDER BY rowid", (mission_id,)
            ).fetchall()
        return [dict(r) for r in rows]

    def rows(self, mission_id: str) -> list[dict[str, Any]]:
        """Every stored row of a mission in storage order, as dicts (``seq`` per mission)."""
        with self._lock:
            rows = self._db.execute(
                "SELECT * FROM measurements WHERE mission_id = ? ORDER BY mission_seq",
                (mission_id,),
            ).fetchall()
        out = []
        for r in rows:
            row = dict(r)
            row["global_seq"] = row.pop("seq")
            row["seq"] = row.pop("mission_seq")
            out.append(row)
        return out

    def done_point_ids(self, mission_id: str) -> set[int]:
        """Points that already have a row."""
        with self._lock:
            rows = self._db.execute(
                "SELECT point_id FROM measurements WHERE mission_id = ?", (mission_id,)
            ).fetchall()
        return {int(r[0]) for r in rows}

    def counts(self, mission_id: str) -> PointCounts:
        """Tallies of a mission."""
        with self._lock:
            planned = int(
                self._db.execute(
                    "SELECT COUNT(*) FROM planned_points WHERE mission_id = ?", (mission_id,)
                ).fetchone()[0]
            )
            rows = self._db.execute(
                "SELECT status, COUNT(*) FROM measurements WHERE mission_id = ? GROUP BY status",
                (mission_id,),
            ).fetchall()
        by = {r[0]: int(r[1]) for r in rows}
        return PointCounts(
            planned=planned,
            measured=by.get("measured", 0),
            unreachable=by.get("unreachable", 0),
            skipped=by.get("skipped", 0),
        )

    def progress(self, mission_id: str) -> MissionProgress:
        """A :class:`MissionProgress` from the stored state."""
        row = self.mission(mission_id)
        counts = self.counts(mission_id)
        fraction = counts.done / counts.planned if counts.planned else 0.0
        return MissionProgress(
            mission_id=mission_id,
            state=row.state,
            points=counts,
            fraction=min(1.0, fraction),
            detail=row.detail[:4096],
            error_code=row.error_code,
        )


# ----------------------------------------------------------- plan serialisation


def describe_disk(directory: Path) -> str:
    """``directory`` with the file system it is on (mount point, type) and its free
    space, for an error a user can act on, e.g. ``/data/results on tmpfs mounted at
    /data: 0 B free of 8.0 MiB``."""

    def size(n: float) -> str:
        for unit in ("B", "KiB", "MiB", "GiB"):
            if n < 1024 or unit == "GiB":
                return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
            n /= 1024
        return f"{n:.1f} TiB"  # pragma: no cover - the loop returns

    path = directory.resolve()
    mount = path
    while not os.path.ismount(mount) and mount != mount.parent:
        mount = mount.parent
    fs_type = ""
    with suppress(OSError):
        for line in Path("/proc/self/mounts").read_text().splitlines():
            fields = line.split()
            if len(fields) >= 3 and fields[1] == str(mount):
                fs_type = fields[2]  # the last entry for a mount point is the visible one
    where = f"{fs_type} mounted at {mount}" if fs_type else f"the file system at {mount}"
    try:
        stat = os.statvfs(path)
        free = (
            f"{size(stat.f_bavail * stat.f_frsize)} free of {size(stat.f_blocks * stat.f_frsize)}"
        )
    except OSError:
        free = "free space unknown"
    return f"{path} on {where}: {free}"


def plan_to_json(plan: RoomPlan) -> dict[str, Any]:
    """The plan without its points (those go to ``planned_points``) as JSON-able data."""
    return {
        "walls": [[w.wall_id, list(w.start), list(w.end)] for w in plan.walls],
        "stations": [
            {
                "index": s.index,
                "wall_id": s.wall_id,
                "pose": list(s.pose.as_tuple()),
                "alternatives": [list(a.as_tuple()) for a in s.alternatives],
                "point_ids": s.point_ids,
            }
            for s in plan.stations
        ],
        "blocked": {str(k): v for k, v in plan.blocked.items()},
        "blocked_parts": [[b.wall_id, b.u_start, b.u_end, b.reason] for b in plan.blocked_parts],
        "ranges": {str(k): list(v) for k, v in plan.ranges.items()},
        "heights": list(plan.heights),
        "band": list(plan.band) if plan.band is not None else None,
        "passes": [p.to_json() for p in plan.passes],
    }


def plan_from_json(data: dict[str, Any]) -> RoomPlan:
    """Inverse of :func:`plan_to_json` (points left empty)."""
    return RoomPlan(
        walls=[
            Wall(int(w[0]), (float(w[1][0]), float(w[1][1])), (float(w[2][0]), float(w[2][1])))
            for w in data["walls"]
        ],
        points=[],
        stations=[
            Station(
                index=int(s["index"]),
                wall_id=int(s["wall_id"]),
                pose=SE2(*s["pose"]),
                alternatives=[SE2(*a) for a in s["alternatives"]],
                point_ids=[int(i) for i in s["point_ids"]],
            )
            for s in data["stations"]
        ],
        blocked={int(k): str(v) for k, v in data["blocked"].items()},
        blocked_parts=[
            BlockedPart(int(b[0]), float(b[1]), float(b[2]), str(b[3]))
            for b in data["blocked_parts"]
        ],
        ranges={int(k): (float(v[0]), float(v[1])) for k, v in data["ranges"].items()},
        heights=[float(h) for h in data.get("heights") or []],
        band=(float(data["band"][0]), float(data["band"][1])) if data.get("band") else None,
        passes=[DrivePass.from_json(p) for p in data.get("passes") or []],
    )


def decode_spec(text: str | bytes) -> MissionSpec:
    """A stored spec; one stored before sweeps existed (no ``mode``) reads as ``stop``,
    with the three rows that were then the default if it has no ``heights``."""
    raw = json.loads(text)
    if isinstance(raw, dict) and "mode" not in raw:
        raw["mode"] = "stop"
        if raw.get("heights") is None:
            raw["heights"] = [0.5, 0.9, 1.3]
    return msgspec.convert(raw, MissionSpec)


def rows_by_point(rows: Sequence[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    """Index rows by point id."""
    return {int(r["point_id"]): r for r in rows}
