"""Follow-up scans: fine grids around candidate sources at two or more standoffs.

A wall's survey (``spacing`` 0.10 m at one standoff) finds sources; a surveyor who finds
a hotspot goes back closer and denser, and from more than one distance: near the wall
the reading falls off with the lateral offset over a few centimetres (position), and
the ratio of the readings at two standoffs fixes the distance to the source, hence its
depth behind the face, which the strength trades against at one standoff. This module
is the pure layout of those scans (no robot, no bus): which points, in which order, and
whether a candidate still needs one. The mission runs them after the survey: every
candidate gets ``min_rounds``, then more until its statistical 1σ position radius ≤
``position_sigma_goal`` and its relative strength σ ≤ ``strength_rel_goal``, or
``rounds`` or its time budget is spent.

Points are :class:`~amber.services.scan_mission.scan_points.ScanPoint` of the candidate's
wall, columns numbered from ``first_column``: a grid of ``spacing`` (≤ 5 cm) over
``± half_width`` along the wall and in height around the candidate, at each standoff,
zig-zag in height column after column (the same arm pattern as a survey). Round ``r``
shifts the grid by ``r · spacing / rounds`` along and up, so repeated rounds interleave
with the earlier ones instead of re-measuring the same points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import msgspec

from amber.services.scan_mission.estimate import EstimatedSource
from amber.services.scan_mission.scan_points import ScanPoint, Wall, equidistant


class FollowupConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Follow-up scans: after the survey, each candidate source gets a fine grid at two
    or more standoffs, swept row by row, and the estimate is refitted; rounds repeat
    until the goals are met or the budget is spent.

    Attributes:
        enabled: Run follow-ups after the survey (needs the mission's source estimator).
        spacing: Grid step along the wall and in height, m (≤ 0.05).
        half_width: Half extent of the grid around the candidate, m.
        standoffs: Detector-centre-to-face distances of the grid, m (≥ 2 values): near
            the face the reading falls off over a few cm (position); the ratio of near to
            far fixes the distance to the source, hence its depth against its strength.
        position_sigma_goal: Done when the candidate's statistical 1σ position radius (the
            reported one less the estimator's systematic floor) is ≤ this, m.
        strength_rel_goal: ...and its statistical relative strength 1σ is ≤ this, 1.
        budget_s: Sim time a candidate's follow-ups may take in all, s.
        point_cost_s: Sim time one follow-up point is expected to cost (the planner cuts
            a grid to the budget left with it), s; the budget itself is charged with the
            sim time each follow-up really took.
        rounds: Most follow-up rounds per candidate.
        min_rounds: Rounds every candidate gets whatever its reported σ (a survey's σ
            holds for the estimator's own model only; the follow-up's second standoff is
            what tests depth against strength).
        min_height, max_height: Detector heights the arm reaches, m (the station reach
            model's lowest row is 0.40 m).
        sweep_speed: Detector speed along a follow-up row, m/s (slower than the survey's:
            more readings per cm where the counts change fastest).
        base_setbacks: Extra distances from the wall, beyond the station distance of the
            nearest standoff, tried for the follow-up's base pose (the far standoff needs
            the flange farther from the wall, so the base stands farther back), m.
        match_radius: A later round's candidate within this of an earlier follow-up's
            (same wall) is the same candidate: its rounds and sim time add up, m.
    """

    enabled: bool = True
    spacing: float = 0.04
    half_width: float = 0.08
    standoffs: tuple[float, ...] = (0.08, 0.25)
    position_sigma_goal: float = 0.01
    strength_rel_goal: float = 0.05
    budget_s: float = 400.0
    point_cost_s: float = 1.5
    rounds: int = 2
    min_rounds: int = 1
    min_height: float = 0.4
    max_height: float = 1.6
    sweep_speed: float = 0.1
    base_setbacks: tuple[float, ...] = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25)
    match_radius: float = 0.1

    def __post_init__(self) -> None:
        if not 0.0 < self.spacing <= 0.05:
            raise ValueError("spacing must be in (0, 0.05] m")
        if len(self.standoffs) < 2 or min(self.standoffs) <= 0.0:
            raise ValueError("standoffs must be at least two distances > 0")
        if self.half_width < self.spacing:
            raise ValueError("half_width must be at least the spacing")
        if not 0.0 <= self.min_height < self.max_height:
            raise ValueError("min_height must be below max_height")
        if self.sweep_speed <= 0.0 or self.point_cost_s <= 0.0 or self.budget_s < 0.0:
            raise ValueError("sweep_speed and point_cost_s must be > 0, budget_s >= 0")
        if not 0 <= self.min_rounds <= self.rounds:
            raise ValueError("min_rounds must be in [0, rounds]")
        if not self.base_setbacks:
            raise ValueError("base_setbacks needs at least one distance")


@dataclass(frozen=True)
class Followup:
    """One planned follow-up: the candidate it refines and its points.

    Attributes:
        wall_id, u, z: The candidate's wall and its along-wall position and height, m.
        round: Index of this round for the candidate (0 first).
        points: Scan points in visiting order.
    """

    wall_id: int
    u: float
    z: float
    round: int
    points: list[ScanPoint]

    def cost_s(self, config: FollowupConfig) -> float:
        """Sim time this follow-up takes at ``config.point_cost_s`` per point, s."""
        return len(self.points) * config.point_cost_s


def needs_followup(source: EstimatedSource, config: FollowupConfig) -> bool:
    """Whether ``source``'s statistical uncertainty is still above the goals.

    The statistical part (the Fisher information of the counts) is the one a follow-up's
    readings shrink; the estimator's systematic floor (its model against the physics,
    :class:`~amber.services.scan_mission.estimate.EstimatorConfig`) is not, so it is left
    out: a floor above a goal would otherwise send every candidate to its last round.
    """
    return (
        source.statistical_position_uncertainty > config.position_sigma_goal
        or source.statistical_strength_rel_sigma > config.strength_rel_goal
    )


def followup_points(
    wall: Wall,
    u: float,
    z: float,
    config: FollowupConfig,
    *,
    round_index: int = 0,
    u_range: tuple[float, float] | None = None,
    first_column: int = 0,
) -> list[ScanPoint]:
    """The follow-up grid around ``(u, z)`` on ``wall`` (module docstring).

    Args:
        wall: The candidate's wall.
        u, z: Candidate along-wall position and height, m.
        config: Grid parameters.
        round_index: Round of this candidate (shifts the grid to interleave).
        u_range: Scannable along-wall range of the wall (corner trims), m; default the face.
        first_column: Column number of the first column.
    """
    lo, hi = u_range if u_range is not None else (0.0, wall.length)
    shift = (round_index % max(config.rounds, 1)) * config.spacing / max(config.rounds, 1)
    us = [
        c
        for c in equidistant(u - config.half_width, u + config.half_width, config.spacing)
        if lo - 1e-9 <= c + shift <= hi + 1e-9
    ]
    zs = [
        c + shift
        for c in equidistant(z - config.half_width, z + config.half_width, config.spacing)
        if config.min_height - 1e-9 <= c + shift <= config.max_height + 1e-9
    ]
    if not us or not zs:
        return []
    into = -wall.normal
    points: list[ScanPoint] = []
    column = first_column
    for standoff in config.standoffs:
        for i, along in enumerate(us):
            along = along + shift
            xy = wall.point(along) + standoff * wall.normal
            heights = zs if i % 2 == 0 else list(reversed(zs))
            for v in heights:
                points.append(
                    ScanPoint(
                        wall_id=wall.wall_id,
                        u=float(along),
                        v=float(v),
                        column=column,
                        position=(float(xy[0]), float(xy[1]), float(v)),
                        into_wall=(float(into[0]), float(into[1])),
                    )
                )
            column += 1
    return points


def plan_followups(
    sources: Sequence[EstimatedSource],
    walls: Sequence[Wall],
    config: FollowupConfig,
    *,
    spent_s: Sequence[float] | None = None,
    rounds_done: Sequence[int] | None = None,
    ranges: dict[int, tuple[float, float]] | None = None,
) -> list[Followup]:
    """Follow-ups for the candidates that still need one and have budget left.

    Args:
        sources: Current candidates (an estimate's sources).
        walls: The map's walls.
        config: Parameters.
        spent_s: Sim time already spent on each candidate, s (default 0).
        rounds_done: Rounds already run for each candidate (default 0).
        ranges: Scannable along-wall range per wall id, m.

    A follow-up whose points would overrun the budget is cut to the points that fit
    (whole columns of its nearest standoff first, so a cut one still has both
    standoffs only if both fit); none is planned for less than one column.
    """
    by_id = {w.wall_id: w for w in walls}
    out = []
    for k, source in enumerate(sources):
        done = rounds_done[k] if rounds_done is not None else 0
        spent = spent_s[k] if spent_s is not None else 0.0
        wall = by_id.get(source.wall_id)
        if wall is None or done >= config.rounds:
            continue
        if done >= config.min_rounds and not needs_followup(source, config):
            continue
        points = followup_points(
            wall,
            source.u,
            source.z,
            config,
            round_index=done,
            u_range=ranges.get(source.wall_id) if ranges else None,
        )
        affordable = math.floor((config.budget_s - spent) / config.point_cost_s + 1e-9)
        if affordable < len(points):
            points = cut_columns(points, affordable)
        if points:
            out.append(Followup(source.wall_id, source.u, source.z, done, points))
    return out


def cut_columns(points: list[ScanPoint], count: int) -> list[ScanPoint]:
    """The first whole columns of ``points`` that fit in ``count`` points."""
    kept: list[ScanPoint] = []
    columns: dict[int, list[ScanPoint]] = {}
    for p in points:
        columns.setdefault(p.column, []).append(p)
    for column in columns.values():
        if len(kept) + len(column) > count:
            break
        kept.extend(column)
    return kept
