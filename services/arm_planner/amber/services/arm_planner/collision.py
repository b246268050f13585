"""Collision model of the mounted UR5: arm links, detector, chassis, pedestal, floor and the
environment seen by the depth sensor.

Everything is one :class:`pinocchio.GeometryModel` of coal shapes, so Pinocchio evaluates a
configuration in one C++ call (``computeCollisions``) and other Pinocchio-based tools (the
pyroboplan baseline of the benchmark) can use the very same model.

Shapes, in ``base_link`` (m):

* Arm links: the convex hulls of example-robot-data's STL collision meshes. A hull
  contains its mesh, so it never misses a contact the mesh would have; checking a
  configuration is ~18× faster than with the mesh BVHs (``docs/BENCHMARKS.md``). The UR5
  links are nearly convex (cylindrical joint housings and tubes): on 1000 random
  configurations the hulls reported 39 contacts the meshes did not, and missed none.
* Detector: a cylinder (``MOUNTS.detector_radius``) from ``tool0`` to
  ``detector_radius`` beyond the ``detector`` frame (the probe the sim builds).
* Chassis and pedestal: boxes from :data:`amber.common.robot.BASE` and ``MOUNTS``.
* Floor: a half-space ``z ≤ 0``.
* Environment: an octree (coal / OctoMap) of voxels to avoid: either the occupancy
  octree's occupied and never-observed cells around the arm
  (:mod:`.occupancy_world`, what the node uses), or the points of one cloud after removing
  points on the robot itself and on the floor (:meth:`CollisionModel.set_environment`,
  the snapshot the benchmark and some tests use; there unseen space counts as free).

Pairs checked: every arm link and the detector against chassis, pedestal, floor and the
environment, plus arm self-collision except :data:`ADJACENT_EXCLUSIONS` (links that share a
joint, whose hulls touch at the joint in every configuration, as in the UR5 SRDF).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from amber.common.robot import BASE, MOUNTS, ur5_package_root, ur5_urdf_path
from amber.services.arm_planner.errors import CollisionModelError
from amber.services.arm_planner.model import ArmModel, FloatArray

ARM_LINKS = (
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
    "detector",
)
"""Moving collision bodies, base to tip."""

STATIC_BODIES = ("ur5_base", "chassis", "pedestal", "floor")
"""Bodies fixed to ``base_link``."""

ADJACENT_EXCLUSIONS: frozenset[frozenset[str]] = frozenset(
    frozenset(pair)
    for pair in (
        # Links joined by a joint (and their neighbours whose housings overlap at the joint),
        # following the UR5 SRDF shipped with example-robot-data.
        ("ur5_base", "shoulder_link"),
        ("ur5_base", "upper_arm_link"),
        ("shoulder_link", "upper_arm_link"),
        ("upper_arm_link", "forearm_link"),
        ("forearm_link", "wrist_1_link"),
        ("forearm_link", "wrist_2_link"),
        ("forearm_link", "wrist_3_link"),
        ("wrist_1_link", "wrist_2_link"),
        ("wrist_1_link", "wrist_3_link"),
        ("wrist_2_link", "wrist_3_link"),
        # The detector is bolted to the tool flange (wrist_3) and its base sits inside
        # wrist_2's housing radius.
        ("wrist_3_link", "detector"),
        ("wrist_2_link", "detector"),
        # The arm flange stands on the pedestal; the pedestal stands on the chassis.
        ("ur5_base", "pedestal"),
        ("ur5_base", "chassis"),
        ("ur5_base", "floor"),
        ("pedestal", "chassis"),
        ("pedestal", "floor"),
        ("chassis", "floor"),
        # The shoulder turns on the arm flange right above the pedestal top.
        ("shoulder_link", "pedestal"),
    )
)
"""Pairs never checked, by body name."""

ENVIRONMENT = "environment"


@dataclass(frozen=True)
class Capsule:
    """A capsule bounding one link in its parent joint frame: segment ``a``–``b`` and radius, m."""

    joint: int
    a: FloatArray
    b: FloatArray
    radius: float


@dataclass(frozen=True)
class EnvironmentStats:
    """What happened to the last depth cloud: point counts and the octree resolution."""

    points_in: int
    points_on_robot: int
    points_on_floor: int
    points_out_of_range: int
    points_kept: int
    resolution: float


def _capsule_of(joint: int, vertices: FloatArray) -> Capsule:
    """Bounding capsule of ``vertices`` (in the joint frame) along their principal axis."""
    centre = vertices.mean(axis=0)
    _, _, vt = np.linalg.svd(vertices - centre, full_matrices=False)
    axis = vt[0]
    t = (vertices - centre) @ axis
    a, b = centre + t.min() * axis, centre + t.max() * axis
    radius = float(_segment_distance(vertices, a, b).max())
    return Capsule(joint, a, b, radius)


def _segment_distance(points: FloatArray, a: FloatArray, b: FloatArray) -> NDArray[np.float64]:
    """Distance of each point (N, 3) from segment a–b, m."""
    ab = b - a
    denom = float(ab @ ab)
    t = np.zeros(len(points)) if denom == 0.0 else np.clip((points - a) @ ab / denom, 0.0, 1.0)
    return np.asarray(np.linalg.norm(points - (a + t[:, None] * ab), axis=1), dtype=np.float64)


def depth_sensor_transform() -> FloatArray:
    """4×4 pose of ``depth_sensor`` in ``base_link``: at ``MOUNTS.depth_xyz``, x forward, pitched
    down by ``MOUNTS.depth_pitch`` rad.

    Uses ``amber.common.robot.depth_sensor_transform`` when the robot module provides it (so the
    sim and the planner agree by construction); otherwise computes the same transform from
    ``MOUNTS``.
    """
    from amber.common import robot

    provided = getattr(robot, "depth_sensor_transform", None)
    if callable(provided):
        return np.asarray(provided(), dtype=np.float64)
    pitch = MOUNTS.depth_pitch
    c, s = math.cos(pitch), math.sin(pitch)
    out = np.eye(4)
    # Positive pitch about +y turns +x towards −z: the sensor looks down.
    out[:3, :3] = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    out[:3, 3] = MOUNTS.depth_xyz
    return out


@functools.lru_cache(maxsize=512)
def _bisection_order(steps: int) -> tuple[int, ...]:
    """1..steps ordered end first, then by repeated halving of the remaining intervals."""
    order = [steps]
    seen = {0, steps}
    intervals = [(0, steps)]
    while intervals:
        next_intervals = []
        for lo, hi in intervals:
            mid = (lo + hi) // 2
            if mid not in seen:
                seen.add(mid)
                order.append(mid)
            if mid - lo > 1:
                next_intervals.append((lo, mid))
            if hi - mid > 1:
                next_intervals.append((mid, hi))
        intervals = next_intervals
    return tuple(order)


class CollisionModel:
    """Collision checking of arm configurations against the robot and its surroundings.

    Not thread-safe: it owns Pinocchio/coal data; use one instance per thread (or a lock).

    Args:
        arm: The mounted arm model.
        environment_padding: Security margin against the environment and floor, m.
        self_padding: Security margin between robot bodies, m.
    """

    def __init__(
        self, arm: ArmModel, *, environment_padding: float = 0.02, self_padding: float = 0.005
    ) -> None:
        self.arm = arm
        self.environment_padding = environment_padding
        self.self_padding = self_padding
        self.data = arm.create_data()
        self.geometry = self._build_geometry()
        self.capsules = self._link_capsules()
        self.environment_stats = EnvironmentStats(0, 0, 0, 0, 0, 0.0)
        self._environment_points = np.zeros((0, 3))
        self._rebuild_pairs()

    # -- construction -----------------------------------------------------------------

    def _build_geometry(self) -> pin.GeometryModel:
        try:
            urdf_geometry = pin.buildGeomFromUrdf(
                self.arm.model,
                str(ur5_urdf_path()),
                pin.COLLISION,
                package_dirs=[str(ur5_package_root())],
            )
        except Exception as exc:
            raise CollisionModelError(f"cannot load UR5 collision meshes: {exc}") from exc
        geometry = pin.GeometryModel()
        renames = {"base_link_0": "ur5_base"}
        for obj in urdf_geometry.geometryObjects:
            if obj.name == "ee_link_0":
                continue  # a 1 cm marker box inside wrist_3, not a body
            mesh = obj.geometry
            if not isinstance(mesh, coal.BVHModelBase):
                raise CollisionModelError(f"{obj.name}: expected a mesh")
            mesh.buildConvexHull(True, "Qt")
            name = renames.get(obj.name, obj.name.removesuffix("_0"))
            geometry.addGeometryObject(
                pin.GeometryObject(
                    name, obj.parentJoint, obj.parentFrame, obj.placement, mesh.convex
                )
            )
        tool0 = self.arm.model.frames[self.arm.tool0_frame_id]
        # The probe as the sim builds it: from the flange to the detector centre plus its
        # radius (the front half of the sensitive volume is solid too).
        length = MOUNTS.detector_offset + MOUNTS.detector_radius
        detector_placement = tool0.placement * pin.SE3(
            np.eye(3), np.array([0.0, 0.0, length / 2.0])
        )
        geometry.addGeometryObject(
            pin.GeometryObject(
                "detector",
                tool0.parentJoint,
                self.arm.detector_frame_id,
                detector_placement,
                coal.Cylinder(MOUNTS.detector_radius, length),
            )
        )
        chassis_height = BASE.chassis_top - BASE.chassis_bottom
        geometry.addGeometryObject(
            pin.GeometryObject(
                "chassis",
                0,
                0,
                pin.SE3(
                    np.eye(3), np.array([0.0, 0.0, BASE.chassis_bottom + chassis_height / 2.0])
                ),
                coal.Box(BASE.length, BASE.width, chassis_height),
            )
        )
        px, py, pz = MOUNTS.pedestal_size
        geometry.addGeometryObject(
            pin.GeometryObject(
                "pedestal",
                0,
                0,
                pin.SE3(
                    np.eye(3),
                    np.array(
                        [
                            MOUNTS.pedestal_xy[0],
                            MOUNTS.pedestal_xy[1],
                            MOUNTS.arm_base_xyz[2] - pz / 2.0,
                        ]
                    ),
                ),
                coal.Box(px, py, pz),
            )
        )
        geometry.addGeometryObject(
            pin.GeometryObject(
                "floor", 0, 0, pin.SE3.Identity(), coal.Halfspace(np.array([0.0, 0.0, 1.0]), 0.0)
            )
        )
        return geometry

    def _link_capsules(self) -> list[Capsule]:
        """Bounding capsules of the moving bodies (for removing the robot from depth clouds)."""
        return [_capsule_of(joint, points) for joint, points in self._link_points()]

    def _link_points(self) -> list[tuple[int, FloatArray]]:
        """Per moving body: its parent joint and its shape's points in that joint's frame."""
        out = []
        for name in ARM_LINKS:
            obj = self.geometry.geometryObjects[self.geometry.getGeometryId(name)]
            shape = obj.geometry
            if isinstance(shape, coal.ConvexBase):
                local = np.asarray(shape.points(), dtype=np.float64)
            else:  # the detector cylinder: its axis and radius
                half = (MOUNTS.detector_offset + MOUNTS.detector_radius) / 2.0
                local = np.array(
                    [
                        [r * math.cos(a), r * math.sin(a), z]
                        for z in (-half, half)
                        for a in np.linspace(0, 2 * math.pi, 8)
                        for r in (MOUNTS.detector_radius,)
                    ]
                )
            placement = obj.placement
            out.append((obj.parentJoint, local @ placement.rotation.T + placement.translation))
        return out

    def _rebuild_pairs(self) -> None:
        self.geometry.removeAllCollisionPairs()
        names = [obj.name for obj in self.geometry.geometryObjects]
        for i, a in enumerate(names):
            for j in range(i + 1, len(names)):
                b = names[j]
                if frozenset((a, b)) in ADJACENT_EXCLUSIONS:
                    continue
                if a not in ARM_LINKS and b not in ARM_LINKS:
                    continue  # two fixed bodies never move relative to each other
                self.geometry.addCollisionPair(pin.CollisionPair(i, j))
        self.geometry_data = self.geometry.createData()
        fixed = {ENVIRONMENT, "floor"}
        for k, pair in enumerate(self.geometry.collisionPairs):
            a = self.geometry.geometryObjects[pair.first].name
            b = self.geometry.geometryObjects[pair.second].name
            margin = self.environment_padding if ({a, b} & fixed) else self.self_padding
            self.geometry_data.collisionRequests[k].security_margin = margin

    def wrist_depth_behind_flange(self) -> float:
        """How far the wrist bodies reach behind the tool flange along the tool axis, m.

        With the detector axis horizontal, the wrist_2 housing (centred ``d6`` behind the
        flange, plus its radius) is the rearmost part of the wrist: a detector target lower
        than the chassis top is reachable only if its flange stands at least this far (plus
        ``self_padding``) in front of the chassis front face. Computed from the collision
        hulls in the ``tool0`` frame, so it holds for every wrist roll.
        """
        # Any configuration will do: the only joint between these bodies and the flange
        # (wrist_3) turns about the tool axis, which leaves depths along that axis unchanged.
        pin.framesForwardKinematics(self.arm.model, self.data, self.arm.home)
        to_tool0 = self.data.oMf[self.arm.tool0_frame_id].inverse()
        deepest = 0.0
        for name in ("wrist_2_link", "wrist_3_link"):
            obj = self.geometry.geometryObjects[self.geometry.getGeometryId(name)]
            local = np.asarray(obj.geometry.points(), dtype=np.float64)
            body = to_tool0 * self.data.oMi[obj.parentJoint] * obj.placement
            in_tool0 = local @ body.rotation.T + body.translation
            # tool0's z is the tool axis with the flange at z = 0: depth is −min z.
            deepest = max(deepest, -float(in_tool0[:, 2].min()))
        return deepest

    # -- environment ------------------------------------------------------------------

    def set_environment(
        self,
        points_base: FloatArray,
        q_at_capture: FloatArray,
        *,
        resolution: float = 0.04,
        robot_margin: float = 0.05,
        floor_margin: float = 0.03,
        max_range: float = 2.0,
    ) -> EnvironmentStats:
        """Replace the environment with an octree of ``points_base`` ((N, 3), ``base_link``, m).

        Points are dropped if they lie within ``robot_margin`` of the arm (at ``q_at_capture``,
        the joint state when the cloud was captured), the chassis or the pedestal, below
        ``floor_margin`` (the floor is its own half-space), or further than ``max_range`` from
        the arm base (out of reach). The octree has leaf size ``resolution``.
        """
        points = np.asarray(points_base, dtype=np.float64).reshape(-1, 3)
        n_in = len(points)
        points = points[np.all(np.isfinite(points), axis=1)]
        on_floor = points[:, 2] < floor_margin
        arm_base = np.asarray(MOUNTS.arm_base_xyz)
        out_of_range = np.linalg.norm(points - arm_base, axis=1) > max_range
        on_robot = self.on_robot(points, q_at_capture, robot_margin)
        keep = ~(on_floor | out_of_range | on_robot)
        kept = points[keep]
        self._set_octree(kept, resolution)
        self.environment_stats = EnvironmentStats(
            points_in=n_in,
            points_on_robot=int(np.count_nonzero(on_robot & ~on_floor)),
            points_on_floor=int(np.count_nonzero(on_floor)),
            points_out_of_range=int(np.count_nonzero(out_of_range & ~on_floor & ~on_robot)),
            points_kept=len(kept),
            resolution=resolution,
        )
        return self.environment_stats

    def set_environment_cells(
        self, centres: FloatArray, base_from_frame: FloatArray, resolution: float
    ) -> None:
        """Replace the environment with voxels of size ``resolution`` centred at ``centres``
        ((N, 3) in a frame F, cell-aligned there, e.g. the occupancy octree's ``map``) with
        F at ``base_from_frame`` (4×4) in ``base_link``. The cells keep F's grid, so they
        are exactly the occupancy octree's voxels."""
        centres = np.ascontiguousarray(centres, dtype=np.float64).reshape(-1, 3)
        placement = pin.SE3(
            np.asarray(base_from_frame[:3, :3], dtype=np.float64),
            np.asarray(base_from_frame[:3, 3], dtype=np.float64),
        )
        self._set_octree(centres, resolution, placement)
        in_base = centres @ placement.rotation.T + placement.translation
        self._environment_points = in_base
        self.environment_stats = EnvironmentStats(
            points_in=len(centres),
            points_on_robot=0,
            points_on_floor=0,
            points_out_of_range=0,
            points_kept=len(centres),
            resolution=resolution,
        )

    def clear_environment(self) -> None:
        """Remove the environment (only the robot and the floor remain)."""
        self._set_octree(np.zeros((0, 3)), 0.0)

    @property
    def environment_points(self) -> FloatArray:
        """The points the current octree was built from, (N, 3) in ``base_link``."""
        return self._environment_points

    def _set_octree(
        self, points: FloatArray, resolution: float, placement: pin.SE3 | None = None
    ) -> None:
        if self.geometry.existGeometryName(ENVIRONMENT):
            self.geometry.removeGeometryObject(ENVIRONMENT)
        self._environment_points = points
        if len(points):
            octree = coal.makeOctree(np.ascontiguousarray(points), resolution)
            self.geometry.addGeometryObject(
                pin.GeometryObject(
                    ENVIRONMENT,
                    0,
                    0,
                    placement if placement is not None else pin.SE3.Identity(),
                    octree,
                )
            )
        self._rebuild_pairs()

    def on_robot(self, points: FloatArray, q: FloatArray, margin: float) -> NDArray[np.bool_]:
        """Mask of ``points`` (N, 3, ``base_link``) within ``margin`` of the robot at ``q``."""
        pin.forwardKinematics(self.arm.model, self.data, np.asarray(q, dtype=np.float64))
        mask = self.on_fixed_bodies(points, margin)
        for capsule in self.capsules:
            joint = self.data.oMi[capsule.joint]
            a = joint.rotation @ capsule.a + joint.translation
            b = joint.rotation @ capsule.b + joint.translation
            mask |= _segment_distance(points, a, b) < capsule.radius + margin
        return mask

    def on_fixed_bodies(self, points: FloatArray, margin: float) -> NDArray[np.bool_]:
        """Mask of ``points`` (N, 3, ``base_link``) within ``margin`` of the bodies fixed to
        the base (chassis, pedestal, arm base): space the robot itself fills whatever the
        arm does."""
        mask = np.zeros(len(points), dtype=bool)
        for name in ("chassis", "pedestal", "ur5_base"):
            obj = self.geometry.geometryObjects[self.geometry.getGeometryId(name)]
            centre = obj.placement.translation
            if isinstance(obj.geometry, coal.Box):
                half = np.asarray(obj.geometry.halfSide)
            else:
                local = np.asarray(obj.geometry.points(), dtype=np.float64)
                half = np.abs(local).max(axis=0)
            mask |= np.all(np.abs(points - centre) < half + margin, axis=1)
        return mask

    # -- queries ----------------------------------------------------------------------

    def in_collision(self, q: FloatArray) -> bool:
        """True if configuration ``q`` (rad) touches anything (within the paddings)."""
        return bool(
            pin.computeCollisions(
                self.arm.model,
                self.data,
                self.geometry,
                self.geometry_data,
                np.asarray(q, dtype=np.float64),
                True,
            )
        )

    def is_valid(self, q: FloatArray) -> bool:
        """Inside the joint limits and collision-free."""
        return self.arm.within_limits(q) and not self.in_collision(q)

    def contacts(self, q: FloatArray) -> list[tuple[str, str]]:
        """Every pair of bodies in contact at ``q``, by name (for diagnostics)."""
        pin.computeCollisions(
            self.arm.model,
            self.data,
            self.geometry,
            self.geometry_data,
            np.asarray(q, dtype=np.float64),
            False,
        )
        out = []
        for k, result in enumerate(self.geometry_data.collisionResults):
            if result.isCollision():
                pair = self.geometry.collisionPairs[k]
                out.append(
                    (
                        self.geometry.geometryObjects[pair.first].name,
                        self.geometry.geometryObjects[pair.second].name,
                    )
                )
        return out

    def first_invalid(
        self, path: Sequence[FloatArray] | FloatArray, resolution: float = 0.01
    ) -> int | None:
        """Check a piecewise-linear joint path densely.

        Each segment is sampled so that no joint moves more than ``resolution`` rad between
        checked states. Returns the index of the segment containing the first invalid state
        (−1 if the first waypoint itself is invalid), or None if the whole path is valid.
        """
        waypoints = np.asarray(path, dtype=np.float64)
        if not self.is_valid(waypoints[0]):
            return -1
        for i in range(len(waypoints) - 1):
            a, b = waypoints[i], waypoints[i + 1]
            steps = max(1, math.ceil(float(np.max(np.abs(b - a))) / resolution))
            for k in range(1, steps + 1):
                if not self.is_valid(a + (b - a) * (k / steps)):
                    return i
        return None

    def motion_valid(self, a: FloatArray, b: FloatArray, resolution: float = 0.01) -> bool:
        """True if the straight joint-space motion a→b is valid (``b`` included, ``a`` assumed).

        States are checked in bisection order (end, middle, quarters, ...): the same states as
        a sweep, but a blocked motion is usually rejected after a few checks.
        """
        steps = max(1, math.ceil(float(np.max(np.abs(b - a))) / resolution))
        return all(self.is_valid(a + (b - a) * (k / steps)) for k in _bisection_order(steps))
