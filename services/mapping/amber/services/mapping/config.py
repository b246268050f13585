"""Tunables of the mapping service, typed and documented (lengths m, angles rad, times
sim s). The node reads them from ``config/mapping.toml`` (``--params``, ``--set``; see
:mod:`amber.common.params`); every field has a default."""

from __future__ import annotations

import math

import msgspec


class MatcherConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Scan matcher: correlative search (Olson 2009) then point-to-line refinement.

    Attributes:
        search_resolution_m: Cell size of the correlative lookup grid, m.
        search_sigma_m: Std dev of the Gaussian around reference points in the lookup
            grid, m (the correlative score's tolerance to range noise).
        angular_step_rad: Angle step of the correlative search, rad.
        coarse_factor: Cells of the fine lookup grid per coarse cell (multi-resolution
            search: the coarse grid holds the maximum of the fine cells it covers, an
            upper bound of the fine score, so pruning is safe).
        max_points: Scan points used for matching (evenly subsampled), count.
        icp_iterations: Maximum Gauss-Newton iterations of the refinement.
        icp_max_distance_m: Correspondences farther than this are dropped, m.
        icp_huber_m: Huber threshold of the point-to-line residual, m.
        icp_converged_m: Stop when the update is below this (translation m, rotation rad).
        normal_neighbours: Reference points used to fit each local line (normal).
        min_inlier_share: A match with fewer inliers than this share of the points fails.
        max_rms_m: A match whose inlier point-to-line RMS exceeds this fails, m.
    """

    search_resolution_m: float = 0.03
    search_sigma_m: float = 0.04
    angular_step_rad: float = math.radians(0.5)
    coarse_factor: int = 4
    max_points: int = 360
    icp_iterations: int = 25
    icp_max_distance_m: float = 0.15
    icp_huber_m: float = 0.03
    icp_converged_m: float = 1.0e-5
    normal_neighbours: int = 7
    min_inlier_share: float = 0.5
    max_rms_m: float = 0.035


class FrontEndConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Scan-to-local-map tracking and keyframe selection.

    Attributes:
        keyframe_distance_m: A scan becomes a keyframe (graph node) after this travel, m.
        keyframe_angle_rad: ... or after this rotation, rad.
        local_map_keyframes: The local submap the front end matches against holds the
            points of this many latest keyframes.
        linear_window_m: Half-width of the correlative search around the odometry prior
            at a keyframe, m.
        angular_window_rad: Half-width of its angular search, rad.
        voxel_m: Reference clouds are thinned to one point per voxel of this size, m.
        odom_sigma_xy_m: Odometry prior std dev per metre travelled, m/m (used when a
            match fails and for the prior weighting).
        odom_sigma_yaw_rad: Odometry yaw std dev per radian turned plus per metre, rad.
        min_match_sigma_m: Floor on the translation std dev of a match factor, m (the
            point-to-line Hessian alone is over-confident: residuals are not independent).
        min_match_sigma_rad: Floor on its rotation std dev, rad.
        cover_distance_m: A scan due to become a keyframe whose pose (after matching)
            lies within this distance of an existing keyframe, and within
            ``cover_angle_rad`` of its heading, adds no node: that place and view are
            mapped already. The tracker re-anchors on that keyframe (its local submap
            becomes the keyframes around it), so the pose graph and the keyframe scans
            grow with the area seen, not with the path driven (missions repeated in one
            room, a robot driving back and forth). Entering mapped space from a fresh
            chain still adds one node and tries to close the loop there. 0 disables it
            (every keyframe-due scan is a node), m.
        cover_angle_rad: Heading tolerance of ``cover_distance_m``, rad.
    """

    keyframe_distance_m: float = 0.20
    keyframe_angle_rad: float = 0.20
    local_map_keyframes: int = 12
    linear_window_m: float = 0.12
    angular_window_rad: float = math.radians(4.0)
    voxel_m: float = 0.02
    odom_sigma_xy_m: float = 0.05
    odom_sigma_yaw_rad: float = 0.05
    min_match_sigma_m: float = 0.004
    min_match_sigma_rad: float = math.radians(0.15)
    cover_distance_m: float = 0.30
    cover_angle_rad: float = 0.30


class LoopConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Loop closure by matching a keyframe against an older submap.

    Attributes:
        search_radius_m: Older keyframes within this distance of the new one (current
            estimate) are candidates, m.
        min_separation_keyframes: A candidate is at least this many keyframes older.
        submap_keyframes: The older submap holds this many keyframes either side of the
            candidate.
        linear_window_m: Half-width of the loop search window, m.
        angular_window_rad: Half-width of its angular search, rad.
        min_score: Mean lookup score (0-1) a loop match needs before refinement.
        max_candidates: Candidates tried per keyframe (nearest first).
        huber_k: Huber threshold (in std devs) of the loop factors' robust kernel.
        every_keyframes: Loop search runs on every n-th keyframe.
        min_inlier_share: Share of the scan points a loop match must explain (stricter
            than the front end's: a loop has no odometry prior to fall back on).
        edge_share: A match found beyond this share of the search window is rejected:
            the true optimum probably lies outside it.
        max_correction_m: A loop may move the new keyframe relative to the older one by
            at most this, plus ``max_correction_per_m`` per metre travelled between
            them, m (drift cannot be larger; an aliased place can).
        max_correction_per_m: See ``max_correction_m``, m/m.
    """

    search_radius_m: float = 2.5
    min_separation_keyframes: int = 25
    submap_keyframes: int = 8
    linear_window_m: float = 0.30
    angular_window_rad: float = math.radians(8.0)
    min_score: float = 0.55
    max_candidates: int = 2
    huber_k: float = 1.345
    every_keyframes: int = 2
    min_inlier_share: float = 0.8
    edge_share: float = 0.8
    max_correction_m: float = 0.05
    max_correction_per_m: float = 0.01


class GridConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Occupancy grid (log-odds, Thrun et al. 2005 §9.2).

    Attributes:
        resolution_m: Cell size, m.
        extent_m: The grid covers this distance around the start pose in every
            direction, m (it is cropped to the observed area when published).
        l_occ, l_free: Log-odds added for a beam end / a pass-through.
        l_clamp: Log-odds bound.
        occupied_logodds, free_logodds: Classification thresholds of the published map.
        crop_margin_m: Border kept around the observed area when cropping, m.
        max_range_m: Returns beyond this range are not integrated, m.
        weak_hit_ratio: An occupied cell with fewer hits than this share of the most
            hit cell among its 8 neighbours is dropped (the noise tail behind a wall
            face; 0 keeps every cell).
    """

    resolution_m: float = 0.05
    extent_m: float = 20.0
    l_occ: float = 0.85
    l_free: float = -0.4
    l_clamp: float = 6.0
    occupied_logodds: float = 0.62
    free_logodds: float = -0.62
    crop_margin_m: float = 0.5
    max_range_m: float = 12.0
    weak_hit_ratio: float = 0.2


class ExploreConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Frontier exploration (Yamauchi 1997, nearest reachable frontier first).

    Attributes:
        min_frontier_m: Frontiers shorter than this are ignored, m.
        goal_clearance_m: A goal keeps this distance from occupied cells, m (the base
            must be able to turn in place there).
        unknown_clearance_m: ... and this distance from unknown cells, m.
        passage_clearance_m: The path to a goal keeps this distance from occupied
            cells, m (the base's inscribed radius, 0.325 m, plus a margin: a 1.2 m door
            is passable).
        gain_range_m: Expected new area is counted out to this range from a goal, m
            (well inside the lidar's 30 m and the grid's integration range).
        gain_rays: Rays of the fan that counts it (over 360°: the base turns).
        unknown_depth_m: A ray counts unknown cells up to this far past the frontier
            it crosses, m (the optimistic guess of how far it will see).
        min_gain_m2: Exploration ends when no reachable goal expects this much new
            area, m².
        distance_decay_per_m: λ of the utility gain · exp(−λ · path length), 1/m.
        candidate_spacing_m: Candidate goals are the safe cells on a lattice this
            coarse, m.
        max_looks: An unknown cell that this many reached goals expected to see and
            did not resolve no longer counts (one: a ray the optimistic model let
            through and the real view did not is blocked out of the lidar's plane, or
            by something now mapped, which the next fan stops at anyway).
        blacklist_radius_m: Goals within this distance of a failed goal are skipped, m.
        fruitful_share, max_fruitless_goals: Exploration also ends after this many
            reached goals in a row each made less than this share of the cells it
            expected to see known.
        max_goal_failures: After this many failed goals in a row exploration stops.
        goal_timeout_s: Navigate timeout per goal, sim s.
        xy_tolerance_m, yaw_tolerance_rad: Goal tolerances handed to the navigator.
        settle_s: After a goal, wait this long (sim s) so the map reflects the new view.
        planner_wait_s: Wall seconds to wait for the base planner to come up.
    """

    min_frontier_m: float = 0.30
    goal_clearance_m: float = 0.62
    unknown_clearance_m: float = 0.30
    passage_clearance_m: float = 0.42
    gain_range_m: float = 4.0
    gain_rays: int = 72
    unknown_depth_m: float = 1.0
    min_gain_m2: float = 0.1
    distance_decay_per_m: float = 0.3
    candidate_spacing_m: float = 0.25
    max_looks: int = 1
    fruitful_share: float = 0.2
    max_fruitless_goals: int = 3
    blacklist_radius_m: float = 0.4
    max_goal_failures: int = 6
    goal_timeout_s: float = 90.0
    xy_tolerance_m: float = 0.15
    yaw_tolerance_rad: float = 0.3
    settle_s: float = 1.0
    planner_wait_s: float = 120.0


class MappingConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Everything the mapping service can be tuned with (``config/mapping.toml``).

    Attributes:
        matcher: Scan matcher.
        front: Front end (tracking, keyframes).
        loop: Loop closure.
        grid: Occupancy grid.
        explore: Frontier exploration.
        publish_period_s: Map publication period, sim s.
        scan_period_s: Process at most one scan per this many sim s (0: every scan the
            worker gets to). Beside a mission, where localisation and the planners
            share the cores, ``amber up`` runs the service with ``--scan-period``.
    """

    matcher: MatcherConfig = msgspec.field(default_factory=MatcherConfig)
    front: FrontEndConfig = msgspec.field(default_factory=FrontEndConfig)
    loop: LoopConfig = msgspec.field(default_factory=LoopConfig)
    grid: GridConfig = msgspec.field(default_factory=GridConfig)
    explore: ExploreConfig = msgspec.field(default_factory=ExploreConfig)
    publish_period_s: float = 1.0
    scan_period_s: float = 0.0
