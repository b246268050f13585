"""Escape manoeuvres: short sequences of constant-velocity arcs that take a diff-drive
base with a rectangular footprint out of a spot where it can neither turn in place nor
follow its path (a room corner, a gap beside furniture).

A beam search over motion primitives (forward and backward arcs, turns in place) on
the local costmap, in the spirit of a state-lattice planner (Nav2's Smac lattice), but
with a goal that is a *condition*: a pose from which the footprint can turn in place
through a full circle (centre clearance ≥ circumscribed radius + threshold + margin).
From there the normal follower takes over. Among poses meeting it, the search prefers
fewer primitives, then the one closest to the navigation goal; if none is found within
``depth`` primitives it returns the sequence that ends with the most centre clearance,
provided that improves on the start.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numpy.typing import NDArray

from amber.common.params import require
from amber.services.base_planner.costmap import Costmap
from amber.services.base_planner.footprint import Footprint


class EscapeConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Escape search: a beam search over short arcs to a pose the base can turn at."""

    speed: float = 0.15
    """Linear speed of the arcs, m/s (slow: the base is close to obstacles)."""
    yaw_rates: tuple[float, ...] = (-0.6, -0.3, -0.12, 0.0, 0.12, 0.3, 0.6)
    """Yaw rates of the arcs and of the turns in place, rad/s."""
    primitive_time: float = 2.0
    """Duration of one primitive, s."""
    depth: int = 4
    """Maximum number of primitives in a sequence."""
    beam: int = 24
    """Sequences kept per depth (the best by centre clearance)."""
    turn_margin: float = 0.05
    """Clearance beyond the circumscribed radius and the footprint threshold that counts
    as "can turn in place", m."""
    goal_weight: float = 0.05
    """Weight of the distance to the goal against clearance, m per m."""

    def __post_init__(self) -> None:
        require(self.speed > 0, "speed", "must be > 0")
        require(self.primitive_time > 0, "primitive_time", "must be > 0")
        require(self.depth >= 1, "depth", "must be >= 1")
        require(self.beam >= 1, "beam", "must be >= 1")


Primitive = tuple[float, float, float]
"""(linear m/s, angular rad/s, duration s)."""


def _primitives(config: EscapeConfig) -> list[tuple[float, float]]:
    out = [(v, w) for v in (-config.speed, config.speed) for w in config.yaw_rates]
    out += [(0.0, w) for w in config.yaw_rates if w != 0.0]
    return out


def rollout(
    start: NDArray[np.float64], linear: float, angular: float, times: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Poses (N, T, 3) of unicycles starting at ``start`` (N, 3) after ``times`` (T,) s of a
    constant command (exact arc integration)."""
    x0, y0, th0 = start[:, 0:1], start[:, 1:2], start[:, 2:3]
    t = times[None, :]
    yaw = th0 + angular * t
    if abs(angular) < 1e-9:
        x = x0 + linear * t * np.cos(th0)
        y = y0 + linear * t * np.sin(th0)
    else:
        r = linear / angular
        x = x0 + r * (np.sin(yaw) - np.sin(th0))
        y = y0 - r * (np.cos(yaw) - np.cos(th0))
    return np.stack([x, y, yaw], axis=-1)


def plan_escape(
    footprint: Footprint,
    costmap: Costmap,
    pose: tuple[float, float, float],
    goal_xy: tuple[float, float],
    config: EscapeConfig | None = None,
    min_clearance: float = 0.0,
) -> tuple[list[Primitive], bool]:
    """A primitive sequence out of a tight spot (see module docstring).

    Returns:
        The sequence ([] if none helps) and whether it ends where the base can turn.

    Args:
        footprint: The base footprint.
        costmap: Local costmap (``map`` frame) to check against; contact (clearance ≤ 0)
            ends a primitive, so a sequence may pass within the footprint margin.
        pose: Current pose (x m, y m, yaw rad) in ``map``.
        goal_xy: Navigation goal (m, ``map``), for tie-breaking.
        min_clearance: Footprint clearance the whole sequence keeps, m (0: no contact).
    """
    cfg = config or EscapeConfig()
    need = footprint.circumscribed_radius + footprint.threshold + cfg.turn_margin
    steps = max(2, round(cfg.primitive_time / 0.1))
    times = cfg.primitive_time * np.arange(1, steps + 1) / steps
    prims = _primitives(cfg)
    start_clear = float(costmap.distance_at(np.array([pose[:2]]))[0])
    frontier = np.array([pose], dtype=np.float64)
    sequences: list[list[Primitive]] = [[]]
    best: tuple[float, list[Primitive]] | None = None
    for _ in range(cfg.depth):
        ends: list[NDArray[np.float64]] = []
        new_sequences: list[list[Primitive]] = []
        for v, w in prims:
            poses = rollout(frontier, v, w, times)  # (N, T, 3)
            free = footprint.clearance(costmap, poses, 0.1) > min_clearance
            # a primitive must be contact-free over its whole duration to be chained
            whole = np.all(free, axis=1)
            for i in np.nonzero(whole)[0]:
                ends.append(poses[i, -1])
                new_sequences.append([*sequences[i], (v, w, cfg.primitive_time)])
        if not ends:
            break
        end_poses = np.asarray(ends)
        clear = costmap.distance_at(end_poses[:, :2])
        to_goal = np.hypot(end_poses[:, 0] - goal_xy[0], end_poses[:, 1] - goal_xy[1])
        done = np.nonzero(clear >= need)[0]
        if len(done):
            pick = int(done[np.argmin(to_goal[done])])
            return new_sequences[pick], True
        score = clear - cfg.goal_weight * to_goal
        order = np.argsort(-score)[: cfg.beam]
        top = int(order[0])
        if clear[top] > start_clear + 0.01 and (best is None or score[top] > best[0]):
            best = (float(score[top]), new_sequences[top])
        frontier = end_poses[order]
        sequences = [new_sequences[i] for i in order]
    return ([], False) if best is None else (best[1], False)


def reversed_sequence(sequence: list[Primitive]) -> list[Primitive]:
    """The sequence that retraces ``sequence`` backwards (exact for constant arcs)."""
    return [(-v, -w, d) for v, w, d in reversed(sequence)]


def sequence_end(
    pose: tuple[float, float, float], sequence: list[Primitive]
) -> tuple[float, float, float]:
    """Pose (x m, y m, yaw rad) after executing ``sequence`` from ``pose`` exactly."""
    state = np.array([pose], dtype=np.float64)
    for v, w, d in sequence:
        state = rollout(state, v, w, np.array([d]))[:, -1]
    return float(state[0, 0]), float(state[0, 1]), float(math.remainder(state[0, 2], 2 * math.pi))


class TrackingConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Gains of the arc-tracking controller (Kanayama et al., "A stable tracking control
    method for an autonomous mobile robot", ICRA 1990): ``v = v_r·cos e_θ + k_x·e_x``,
    ``ω = ω_r + v_r·(k_y·e_y + k_θ·sin e_θ) + k_ω·sin e_θ`` with the errors in the robot
    frame; the last term (not in the paper) keeps the heading servoed through turns in
    place, where ``v_r = 0`` silences the others."""

    k_x: float = 2.0
    """Along-track gain, 1/s."""
    k_y: float = 40.0
    """Cross-track gain, 1/m²."""
    k_theta: float = 6.0
    """Heading gain, 1/m."""
    k_omega: float = 2.0
    """Heading gain independent of speed, 1/s."""
    max_linear: float = 0.25
    """Linear command limit, m/s."""
    max_angular: float = 0.8
    """Angular command limit, rad/s."""


class ArcTracker:
    """Follows a primitive sequence in closed loop: the reference pose moves along the
    exact arcs in time; the command corrects the robot's error to it (open loop, the
    acceleration limits at each switch of direction would add up to decimetres)."""

    def __init__(
        self,
        start: tuple[float, float, float],
        sequence: list[Primitive],
        config: TrackingConfig | None = None,
    ) -> None:
        self.config = config or TrackingConfig()
        self.sequence = list(sequence)
        self.starts: list[tuple[float, float, float]] = []
        pose = start
        for prim in self.sequence:
            self.starts.append(pose)
            pose = sequence_end(pose, [prim])
        self.end = pose
        self.duration = sequence_duration(self.sequence)

    def reference(self, t: float) -> tuple[tuple[float, float, float], float, float]:
        """Reference pose and its (v, ω) at ``t`` s from the start (held at the end)."""
        for origin, (v, w, d) in zip(self.starts, self.sequence, strict=True):
            if t < d:
                return sequence_end(origin, [(v, w, t)]), v, w
            t -= d
        return self.end, 0.0, 0.0

    def command(self, t: float, pose: tuple[float, float, float]) -> tuple[float, float]:
        """(v m/s, ω rad/s) at ``t`` s for the robot at ``pose`` (``map``)."""
        c = self.config
        ref, v_r, w_r = self.reference(t)
        dx, dy = ref[0] - pose[0], ref[1] - pose[1]
        cos_y, sin_y = math.cos(pose[2]), math.sin(pose[2])
        e_x = cos_y * dx + sin_y * dy
        e_y = -sin_y * dx + cos_y * dy
        e_th = math.remainder(ref[2] - pose[2], 2 * math.pi)
        v = v_r * math.cos(e_th) + c.k_x * e_x
        w = w_r + v_r * (c.k_y * e_y + c.k_theta * math.sin(e_th)) + c.k_omega * math.sin(e_th)
        return (
            max(-c.max_linear, min(c.max_linear, v)),
            max(-c.max_angular, min(c.max_angular, w)),
        )


def sequence_duration(sequence: list[Primitive]) -> float:
    """Total duration of a primitive sequence, s."""
    return math.fsum(p[2] for p in sequence)
