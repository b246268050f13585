"""Requests and replies of the mapping service.

* ``<robot>/mapping/pose``: ``PoseWithCovariance`` in ``map`` (one per processed scan).
* ``<robot>/mapping/map``: ``OccupancyGrid`` (publication, about 1 Hz of sim time).
* ``<robot>/mapping/srv/map``: no payload → ``OccupancyGrid`` (the latest map).
* ``<robot>/mapping/srv/save``: :class:`SaveMapRequest` → :class:`SaveMapReply` (map_server
  YAML + image, rebuilt from the optimised poses first).
* ``<robot>/mapping/srv/state``: no payload → :class:`MappingState`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from msgspec import Meta

from amber.common.messages._base import Message, Name, NonNegative, Stamp, Text

Count = Annotated[int, Meta(ge=0)]

ExplorationState = Literal["off", "waiting", "exploring", "done", "failed"]


class SaveMapRequest(Message, kw_only=True):
    """Write the map to ``path`` (a ``.yaml``; the image goes beside it).

    Attributes:
        path: Output YAML path on the mapping service's host.
        image_format: ``pgm`` or ``png``.
    """

    path: Text
    image_format: Literal["pgm", "png"] = "pgm"


class SaveMapReply(Message, kw_only=True):
    """Where the map went and what it holds (cells and m²)."""

    yaml_path: Text
    image_path: Text
    width: Count
    height: Count
    resolution: NonNegative
    free_cells: Count
    occupied_cells: Count
    keyframes: Count
    loop_closures: Count


class MappingState(Message, kw_only=True):
    """Progress of the SLAM and of the exploration.

    Attributes:
        stamp: Sim time of the latest processed scan, s.
        scans, keyframes, loop_closures, failed_matches: SLAM counters.
        update_ms_median: Median wall time of one scan update, ms.
        exploration: ``off`` (not asked to explore), ``waiting`` (for the base planner),
            ``exploring``, ``done`` (no reachable frontier left) or ``failed``.
        goals_reached, goals_failed: Exploration goals so far.
        explored_area_m2: Known-free area of the map, m².
        exploration_sim_s: Sim seconds from the first goal to the end of exploration.
        detail: Human-readable note (why exploration stopped).
    """

    stamp: Stamp = 0.0
    scans: Count = 0
    keyframes: Count = 0
    loop_closures: Count = 0
    failed_matches: Count = 0
    update_ms_median: NonNegative = 0.0
    exploration: ExplorationState = "off"
    goals_reached: Count = 0
    goals_failed: Count = 0
    explored_area_m2: NonNegative = 0.0
    exploration_sim_s: NonNegative = 0.0
    detail: Text = ""
    frontier: Name = ""


__all__ = ["ExplorationState", "MappingState", "SaveMapReply", "SaveMapRequest"]
