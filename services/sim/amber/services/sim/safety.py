"""The sim's safety controller: true-geometry clearance of the robot and a UR-style
protective stop.

The arm's geoms have no physics contacts (``model.py``: avoiding collisions is the arm
planner's job), so without this monitor an arm driven into a wall would pass through it
unnoticed. :class:`SafetyMonitor` measures, with ``mj_geomDistance`` (MuJoCo's convex
GJK/EPA distance, signed: negative when penetrating), the distance between

* every arm collision geom (the UR5 URDF collision meshes, which MuJoCo collides as their
  convex hulls, and the detector probe) and every world geom (walls, obstacles, floor);
* the chassis and pedestal boxes and the walls and obstacles (the chassis already has
  physics contacts; here they are only counted).

A pair at or below ``contact_distance_m`` is a contact. An arm contact triggers a
**protective stop**, as a UR controller's collision detection does: the running trajectory
is dropped, the arm holds where it is, and every new trajectory is rejected
(``protective_stop``) until ``unlock`` (the UR dashboard's "unlock protective stop").
After an unlock, pairs still in contact may only get shallower (the arm backs out); one
that penetrates ``rearm_depth_m`` deeper than at the unlock stops the arm again.

This is the TRUE world, known only to the sim: the figures are for evaluation and the stop
is the controller's; no planner ever reads them.

Cost: a mesh–box distance is ~3.5 µs; checks are scheduled from the clearance and a bound
on how fast the robot moves (:meth:`SafetyMonitor.next_period`), so a robot at rest far from
everything is checked rarely, one moving close to a wall every physics step.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import msgspec
import mujoco
import numpy as np
from numpy.typing import NDArray

from amber.services.sim.model import (
    ARM_GROUP,
    FLOOR_GROUP,
    ROBOT_GROUP,
    UNSENSED_GROUP,
    WORLD_GROUP,
)

log = logging.getLogger("amber.sim.safety")

ARM_LEVER_M = 1.1
"""Largest distance of any arm point from any arm joint axis, m (UR5 reach 0.85 m plus the
detector and the hull radius): a joint turning at ω moves no arm point faster than ω·this."""

BASE_LEVER_M = 1.7
"""Largest distance of any robot point (arm outstretched included) from ``base_link``, m."""


class SafetyConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Safety-controller tunables (m, m/s, sim s).

    Attributes:
        contact_distance_m: A pair this close (or penetrating) is in contact, m.
        query_range_m: Distances are measured up to this; farther counts as this, m.
        speed_margin: Factor on the speed bound when scheduling the next check.
        max_period_s: Longest time between checks while anything moves, sim s.
        idle_period_s: Time between checks while nothing moves, sim s.
        rearm_depth_m: After an unlock, a pair in contact that gets this much deeper stops
            the arm again, m.
        stop_enabled: Whether an arm contact triggers the protective stop (off: only count).
        near_miss_m: A new smallest arm clearance under this (and 1 mm under the previous
            one logged) is logged with its time and bodies, m: the planners keep 2 cm from
            what the cameras saw, so less is a near miss worth placing.
    """

    contact_distance_m: float = 0.0
    query_range_m: float = 0.5
    speed_margin: float = 2.0
    max_period_s: float = 0.05
    idle_period_s: float = 0.5
    rearm_depth_m: float = 0.005
    stop_enabled: bool = True
    near_miss_m: float = 0.02


@dataclass
class _Group:
    """Pairs of one robot part against the world, with their contact states."""

    name: str
    first: NDArray[np.int32]
    second: NDArray[np.int32]
    in_contact: NDArray[np.bool_]
    distances: NDArray[np.float64]
    next_check: float = 0.0


@dataclass
class SafetyState:
    """What the monitor has seen since the last reset."""

    protective_stop: bool = False
    fault: str = ""
    protective_stops: int = 0
    arm_contacts: int = 0
    chassis_contacts: int = 0
    arm_clearance_m: float = math.inf
    min_arm_clearance_m: float = math.inf
    window_min_arm_clearance_m: float = math.inf
    closest: str = ""
    checks: int = 0
    tolerated: dict[tuple[int, int], float] = field(default_factory=dict)


def _geoms(model: mujoco.MjModel, groups: tuple[int, ...]) -> list[int]:
    return [i for i in range(model.ngeom) if int(model.geom_group[i]) in groups]


class SafetyMonitor:
    """Clearance and contacts of the robot against the true world (module docstring)."""

    def __init__(self, model: mujoco.MjModel, config: SafetyConfig | None = None) -> None:
        self.model = model
        self.config = config or SafetyConfig()
        world = _geoms(model, (WORLD_GROUP, UNSENSED_GROUP))
        floor = _geoms(model, (FLOOR_GROUP,))
        arm = _geoms(model, (ARM_GROUP,))
        chassis = [
            i
            for i in _geoms(model, (ROBOT_GROUP,))
            if mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) in ("chassis", "pedestal")
        ]
        self.groups = {
            "arm": self._group("arm", arm, world + floor),
            "chassis": self._group("chassis", chassis, world),
        }
        self._fromto = np.zeros(6)
        self.state = SafetyState()

    @staticmethod
    def _group(name: str, parts: list[int], world: list[int]) -> _Group:
        first = np.array([a for a in parts for _ in world], dtype=np.int32)
        second = np.array([w for _ in parts for w in world], dtype=np.int32)
        n = len(first)
        return _Group(name, first, second, np.zeros(n, bool), np.full(n, math.inf))

    def geom_name(self, geom: int) -> str:
        """A readable name of a geom (its mesh's name for the unnamed URDF meshes)."""
        m = self.model
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, geom)
        if name:
            return str(name)
        if m.geom_type[geom] == mujoco.mjtGeom.mjGEOM_MESH:
            return str(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_MESH, m.geom_dataid[geom]))
        return str(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[geom]))

    def reset(self) -> None:
        """Forget everything (sim reset)."""
        self.state = SafetyState()
        for group in self.groups.values():
            group.in_contact[:] = False
            group.distances[:] = math.inf
            group.next_check = 0.0

    def unlock(self) -> None:
        """Clear a latched protective stop; pairs in contact now may only get shallower."""
        state = self.state
        state.protective_stop = False
        arm = self.groups["arm"]
        state.tolerated = {
            (int(arm.first[k]), int(arm.second[k])): float(arm.distances[k])
            for k in np.flatnonzero(arm.in_contact)
        }

    def take_window(self) -> float:
        """The smallest arm clearance since the previous call, m (then start a new window)."""
        out = self.state.window_min_arm_clearance_m
        self.state.window_min_arm_clearance_m = self.state.arm_clearance_m
        return out

    def next_period(self, group: _Group, speed_bound: float) -> float:
        """Sim s until the group can next come into contact, at most ``max_period_s``."""
        cfg = self.config
        if speed_bound < 1e-3:
            return cfg.idle_period_s
        clearance = float(group.distances.min()) if len(group.distances) else math.inf
        gap = max(0.0, min(clearance, cfg.query_range_m) - cfg.contact_distance_m)
        return min(cfg.max_period_s, gap / (cfg.speed_margin * speed_bound))

    def check(
        self, data: mujoco.MjData, now: float, arm_speed: float, base_speed: float
    ) -> str | None:
        """Check the groups that are due (frames in ``data`` must be current).

        ``arm_speed`` / ``base_speed``: bounds on how fast any point of the arm / the chassis
        moves now, m/s. Returns the fault text if an arm contact fires a protective stop.
        """
        fault = None
        for group in self.groups.values():
            if now + 1e-12 < group.next_check:
                continue
            fault = self._check_group(group, data, now) or fault
            speed = arm_speed if group.name == "arm" else base_speed
            group.next_check = now + self.next_period(group, speed)
        return fault

    def _check_group(self, group: _Group, data: mujoco.MjData, now: float) -> str | None:
        cfg = self.config
        state = self.state
        state.checks += 1
        m = self.model
        distmax = cfg.query_range_m
        fromto = self._fromto
        distances = group.distances
        for k in range(len(group.first)):
            distances[k] = mujoco.mj_geomDistance(
                m, data, int(group.first[k]), int(group.second[k]), distmax, fromto
            )
        contact = distances <= cfg.contact_distance_m
        new = contact & ~group.in_contact
        for j in (int(i) for i in np.flatnonzero(new)):
            log.warning(
                "%s contact at t=%.3f s: %s / %s, %.1f mm (stop latched: %s)",
                group.name,
                now,
                self.geom_name(int(group.first[j])),
                self.geom_name(int(group.second[j])),
                distances[j] * 1000,
                state.protective_stop,
            )
        group.in_contact[:] = contact
        fault = None
        if group.name == "chassis":
            state.chassis_contacts += int(np.count_nonzero(new))
            return None
        state.arm_contacts += int(np.count_nonzero(new))
        best = int(np.argmin(distances)) if len(distances) else -1
        if best >= 0:
            clearance = float(distances[best])
            arm_part = self.geom_name(int(group.first[best]))
            world_part = self.geom_name(int(group.second[best]))
            state.arm_clearance_m = clearance
            if clearance < min(0.0, state.min_arm_clearance_m - 0.005):
                log.warning(
                    "deepest arm contact so far at t=%.3f s: %s / %s, %.1f mm (stop latched: %s)",
                    now,
                    arm_part,
                    world_part,
                    clearance * 1000,
                    state.protective_stop,
                )
            elif 0.0 <= clearance < min(cfg.near_miss_m, state.min_arm_clearance_m - 0.001):
                log.info(
                    "closest arm approach so far at t=%.3f s: %s / %s, %.1f mm",
                    now,
                    arm_part,
                    world_part,
                    clearance * 1000,
                )
            state.min_arm_clearance_m = min(state.min_arm_clearance_m, clearance)
            state.window_min_arm_clearance_m = min(state.window_min_arm_clearance_m, clearance)
            state.closest = f"{arm_part}/{world_part}"
        if not contact.any():
            state.tolerated = {}
            return None
        firing: list[int] = []
        for k in (int(i) for i in np.flatnonzero(contact)):
            pair = (int(group.first[k]), int(group.second[k]))
            allowed = state.tolerated.get(pair)
            if allowed is not None and distances[k] > allowed - cfg.rearm_depth_m:
                state.tolerated[pair] = max(allowed, float(distances[k]))  # backing out
                continue
            state.tolerated.pop(pair, None)
            firing.append(k)
        # Pairs that left contact are no longer tolerated.
        touching = {(int(group.first[k]), int(group.second[k])) for k in np.flatnonzero(contact)}
        state.tolerated = {p: d for p, d in state.tolerated.items() if p in touching}
        if firing and cfg.stop_enabled and not state.protective_stop:
            k = min(firing, key=lambda i: distances[i])
            fault = (
                f"protective stop at t={now:.3f} s: {self.geom_name(int(group.first[k]))} "
                f"touched {self.geom_name(int(group.second[k]))} "
                f"(distance {distances[k] * 1000:.1f} mm)"
            )
            state.protective_stop = True
            state.protective_stops += 1
            state.fault = fault
        return fault
