"""Build the MuJoCo model of a world and the AMBER robot with :class:`mujoco.MjSpec`.

World (frame ``map`` = MuJoCo world frame): a floor plane, one box per wall
(:func:`amber.common.slabs.wall_slabs`, the same boxes the radiation model
attenuates through) and the obstacles.

Robot (:mod:`amber.common.robot`): a free-floating chassis body whose frame is
``base_link`` (on the floor under the drive axle midpoint), a box chassis, a pedestal,
two driven wheels on hinge joints (each a PI velocity loop: a servo on the integrated
reference angle with velocity and acceleration feed-forward, see :data:`WHEEL_KV`), four
low-friction caster spheres, and the UR5 from example-robot-data's URDF attached at
:func:`~amber.common.robot.arm_base_transform`, with a probe cylinder and a
``detector`` site at :func:`~amber.common.robot.detector_in_tool0` from ``tool0``.

Contacts: the chassis box collides with walls and obstacles (:data:`SOLID_BIT`); the
wheel contact spheres and the casters touch only the floor (:data:`FLOOR_CONTACT_BIT`),
and lie inside the chassis footprint. **The arm's
collision meshes are excluded from physics contacts** (``contype = conaffinity = 0``)
for speed: avoiding collisions is the arm planner's job, and the sim only has to move
the arm and feel its inertia. Sensors never see the robot's own geoms: robot geoms are
in geom groups :data:`ROBOT_GROUP` / :data:`ARM_GROUP`; lidar rays only test
:data:`WORLD_GROUP`, depth rays also :data:`FLOOR_GROUP`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from amber.common.geometry import matrix_to_quat
from amber.common.robot import (
    ARM_JOINTS,
    BASE,
    MOUNTS,
    arm_base_transform,
    depth_sensor_transform,
    detector_in_tool0,
    lidar_transform,
    ur5_package_root,
    ur5_urdf_path,
)
from amber.common.slabs import wall_slabs
from amber.common.world import World

WORLD_GROUP = 0
"""Geom group of walls and obstacles: what the lidar and the depth sensor see."""
FLOOR_GROUP = 1
"""Geom group of the floor: seen by the depth sensor, skipped by the (horizontal) lidar."""
ROBOT_GROUP = 2
"""Geom group of the chassis, wheels and casters."""
ARM_GROUP = 3
"""Geom group of the arm and the detector probe (no physics contacts)."""
UNSENSED_GROUP = 4
"""Geom group of obstacles no sensor sees (``Obstacle.sensed`` false): solid, and measured
by the safety controller, but no lidar or depth ray stops at them."""

ARM_PREFIX = "ur5_"
"""Name prefix of every element of the attached UR5 spec inside the MuJoCo model."""

SOLID_BIT = 1
"""Contact bit of walls, obstacles and the chassis: they collide with each other."""
FLOOR_CONTACT_BIT = 2
"""Contact bit of the floor, the wheel contact spheres and the casters."""

WHEEL_JOINTS = ("left_wheel_joint", "right_wheel_joint")
"""Drive wheel hinge joints (positive rotation drives the base forward)."""

UR5_EFFORT_LIMIT = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])
"""UR5 joint torque limits from the URDF, N·m."""

ARM_KP = np.array([4000.0, 4000.0, 3000.0, 600.0, 600.0, 400.0])
"""Arm servo stiffness, N·m/rad (stiff like a UR joint controller, stable at 5 ms)."""

ARM_ARMATURE = np.array([0.3, 0.3, 0.2, 0.05, 0.05, 0.05])
"""Reflected rotor inertia of the harmonic-drive joints, kg·m² (UR-class gear ratios ~100)."""

WHEEL_KV = 45.0
"""Drive wheel velocity gain, N·m per rad/s.

The wheel drive is a PI velocity loop, built as a position servo on the integrated
reference angle (``WHEEL_KP``) with velocity feed-forward: torque =
``WHEEL_KP (φ_ref − φ) + WHEEL_KV (ω_ref − ω)``. The loop is explicit (Euler integrator),
so ``WHEEL_KV · timestep / inertia`` must stay below 2 even with a wheel off the ground:
45 · 0.005 / 0.15 = 1.5.
"""

WHEEL_KP = 500.0
"""Drive wheel integral gain as a stiffness on the reference angle, N·m/rad (ζ ≈ 0.7 loaded)."""

WHEEL_ARMATURE = 0.1
"""Reflected gear-motor inertia at each drive wheel, kg·m² (rotor ~2e-4 kg·m², gear ~25:1)."""

WHEEL_TORQUE_LIMIT = 80.0
"""Drive motor torque limit at the wheel, N·m."""

CHASSIS_MASS_FRACTION = 0.9
"""Share of ``BASE.mass`` in the chassis box (batteries, frame); the rest is the pedestal."""


@dataclass(frozen=True)
class ModelIndex:
    """Addresses into ``MjModel``/``MjData`` that the sim needs every step."""

    base_body: int
    base_qpos: int
    base_dof: int
    wheel_qpos: NDArray[np.int64]
    wheel_dof: NDArray[np.int64]
    wheel_actuators: NDArray[np.int64]
    arm_qpos: NDArray[np.int64]
    arm_dof: NDArray[np.int64]
    arm_actuators: NDArray[np.int64]
    arm_range: NDArray[np.float64]
    lidar_site: int
    depth_site: int
    detector_site: int
    tool0_site: int


def _quat_wxyz(rotation: NDArray[np.float64]) -> list[float]:
    x, y, z, w = matrix_to_quat(rotation)
    return [w, x, y, z]


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]


def load_ur5_spec() -> mujoco.MjSpec:
    """The example-robot-data UR5 URDF as an MjSpec, meshes resolved, root body ``arm_base``."""
    spec = mujoco.MjSpec.from_file(str(ur5_urdf_path()))
    root = ur5_package_root()
    for mesh in spec.meshes:
        # URDF meshes are package:// URIs relative to the package root.
        mesh.file = str(root / mesh.file.removeprefix("package://"))
    for body in spec.bodies:
        if body.name == "base_link":
            body.name = "arm_base"  # the robot's own base_link is the chassis
    return spec


def _add_world(spec: mujoco.MjSpec, world: World) -> None:
    wb = spec.worldbody
    wb.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0.0, 0.0, 0.05],
        group=FLOOR_GROUP,
        rgba=[0.8, 0.8, 0.75, 1.0],
        friction=[1.0, 0.005, 0.0001],
        contype=FLOOR_CONTACT_BIT,
        conaffinity=FLOOR_CONTACT_BIT,
    )
    for i, slab in enumerate(wall_slabs(world.room)):
        wb.add_geom(
            name=f"wall_{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[slab.length / 2.0, slab.thickness / 2.0, slab.height / 2.0],
            pos=[slab.center[0], slab.center[1], slab.height / 2.0],
            quat=_yaw_quat(slab.yaw),
            group=WORLD_GROUP,
            contype=SOLID_BIT,
            conaffinity=SOLID_BIT,
            rgba=[0.7, 0.7, 0.7, 1.0],
        )
    for i, obstacle in enumerate(world.obstacles):
        if obstacle.shape == "box":
            wb.add_geom(
                name=f"obstacle_{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[obstacle.size[0] / 2.0, obstacle.size[1] / 2.0, obstacle.size[2] / 2.0],
                pos=[obstacle.center[0], obstacle.center[1], obstacle.size[2] / 2.0],
                quat=_yaw_quat(obstacle.yaw),
                group=WORLD_GROUP if obstacle.sensed else UNSENSED_GROUP,
                contype=SOLID_BIT,
                conaffinity=SOLID_BIT,
                rgba=[0.6, 0.4, 0.2, 1.0],
            )
        else:
            wb.add_geom(
                name=f"obstacle_{i}",
                type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                size=[obstacle.radius, obstacle.height / 2.0, 0.0],
                pos=[obstacle.center[0], obstacle.center[1], obstacle.height / 2.0],
                group=WORLD_GROUP if obstacle.sensed else UNSENSED_GROUP,
                contype=SOLID_BIT,
                conaffinity=SOLID_BIT,
                rgba=[0.3, 0.5, 0.6, 1.0],
            )


def _add_robot(spec: mujoco.MjSpec) -> None:
    base = spec.worldbody.add_body(name="base_link", pos=[0.0, 0.0, 0.0])
    base.add_freejoint(name="base_free")
    chassis_height = BASE.chassis_top - BASE.chassis_bottom
    base.add_geom(
        name="chassis",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[BASE.length / 2.0, BASE.width / 2.0, chassis_height / 2.0],
        pos=[0.0, 0.0, BASE.chassis_bottom + chassis_height / 2.0],
        mass=BASE.mass * CHASSIS_MASS_FRACTION,
        group=ROBOT_GROUP,
        contype=SOLID_BIT,
        conaffinity=SOLID_BIT,
        rgba=[0.2, 0.2, 0.25, 1.0],
    )
    px, py, pz = MOUNTS.pedestal_size
    base.add_geom(
        name="pedestal",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[px / 2.0, py / 2.0, pz / 2.0],
        pos=[MOUNTS.pedestal_xy[0], MOUNTS.pedestal_xy[1], BASE.chassis_top + pz / 2.0],
        mass=BASE.mass * (1.0 - CHASSIS_MASS_FRACTION),
        group=ROBOT_GROUP,
        contype=SOLID_BIT,
        conaffinity=SOLID_BIT,
        rgba=[0.3, 0.3, 0.3, 1.0],
    )
    for i, (cx, cy) in enumerate(BASE.caster_positions):
        # Casters as nearly frictionless spheres: they carry load but do not resist motion.
        # priority 1 makes the caster's friction and condim win over the floor's.
        base.add_geom(
            name=f"caster_{i}",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[BASE.caster_radius, 0.0, 0.0],
            pos=[cx, cy, BASE.caster_radius],
            mass=0.5,
            friction=[0.005, 0.0, 0.0],
            condim=1,
            priority=1,
            contype=FLOOR_CONTACT_BIT,
            conaffinity=FLOOR_CONTACT_BIT,
            group=ROBOT_GROUP,
            rgba=[0.1, 0.1, 0.1, 1.0],
        )
    for name, side in zip(WHEEL_JOINTS, (1.0, -1.0)):
        wheel = base.add_body(
            name=name.removesuffix("_joint"),
            pos=[0.0, side * BASE.wheel_separation / 2.0, BASE.wheel_radius],
        )
        # Hinge about +y: positive rotation rolls the wheel forward (+x).
        wheel.add_joint(
            name=name,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0.0, 1.0, 0.0],
            armature=WHEEL_ARMATURE,
        )
        # Contact: a sphere of the wheel radius touching only the floor (one sphere–plane
        # contact, the cheapest there is); the wheel lies inside the chassis footprint, so
        # the chassis box does the colliding with walls. Inertia: the cylinder.
        wheel.add_geom(
            name=name.removesuffix("_joint") + "_contact",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[BASE.wheel_radius, 0.0, 0.0],
            density=0.0,
            friction=[1.0, 0.005, 0.0001],
            contype=FLOOR_CONTACT_BIT,
            conaffinity=FLOOR_CONTACT_BIT,
            group=ROBOT_GROUP,
            rgba=[0.05, 0.05, 0.05, 0.0],
        )
        wheel.add_geom(
            name=name.removesuffix("_joint") + "_geom",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[BASE.wheel_radius, BASE.wheel_width / 2.0, 0.0],
            quat=[math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0],  # axis along y
            mass=BASE.wheel_mass,
            contype=0,
            conaffinity=0,
            group=ROBOT_GROUP,
            rgba=[0.05, 0.05, 0.05, 1.0],
        )
        actuator = spec.add_actuator(
            name=name.removesuffix("_joint") + "_motor",
            target=name,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
        )
        actuator.set_to_position(kp=WHEEL_KP, kv=WHEEL_KV)
        actuator.forcelimited = True
        actuator.forcerange = [-WHEEL_TORQUE_LIMIT, WHEEL_TORQUE_LIMIT]
    lidar = lidar_transform()
    base.add_site(
        name="lidar", pos=lidar[:3, 3].tolist(), quat=_quat_wxyz(lidar[:3, :3]), group=ROBOT_GROUP
    )
    depth = depth_sensor_transform()
    base.add_site(
        name="depth_sensor",
        pos=depth[:3, 3].tolist(),
        quat=_quat_wxyz(depth[:3, :3]),
        group=ROBOT_GROUP,
    )

    arm = load_ur5_spec()
    for geom in arm.geoms:
        geom.contype = 0
        geom.conaffinity = 0
        geom.group = ARM_GROUP
    for joint, armature in zip(ARM_JOINTS, ARM_ARMATURE):
        arm.joint(joint).armature = float(armature)
        arm.joint(joint).damping = [0.5, 0.0, 0.0]  # gearbox viscous friction, N·m·s/rad
    tool0 = arm.body("tool0")
    tool0.add_site(name="tool0", group=ARM_GROUP)
    detector = detector_in_tool0()
    tool0.add_site(
        name="detector",
        pos=detector[:3, 3].tolist(),
        quat=_quat_wxyz(detector[:3, :3]),
        group=ARM_GROUP,
    )
    probe_length = MOUNTS.detector_offset + MOUNTS.detector_radius
    tool0.add_geom(
        name="detector_probe",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[MOUNTS.detector_radius, probe_length / 2.0, 0.0],
        pos=[0.0, 0.0, probe_length / 2.0],
        mass=0.3,
        contype=0,
        conaffinity=0,
        group=ARM_GROUP,
        rgba=[0.9, 0.8, 0.1, 1.0],
    )
    mount = arm_base_transform()
    frame = base.add_frame(pos=mount[:3, 3].tolist(), quat=_quat_wxyz(mount[:3, :3]))
    spec.attach(arm, frame=frame, prefix=ARM_PREFIX)
    for joint, kp, effort in zip(ARM_JOINTS, ARM_KP, UR5_EFFORT_LIMIT):
        actuator = spec.add_actuator(
            name=joint.removesuffix("_joint") + "_servo",
            target=ARM_PREFIX + joint,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
        )
        actuator.set_to_position(kp=float(kp), dampratio=1.0)
        actuator.forcelimited = True
        actuator.forcerange = [-float(effort), float(effort)]


def build_spec(world: World, timestep: float) -> mujoco.MjSpec:
    """The full MjSpec: world + robot at the origin (the sim places it at reset)."""
    spec = mujoco.MjSpec()
    spec.modelname = f"amber_{world.name}"
    spec.compiler.autolimits = True
    # Fuse joint-less bodies (URDF frames such as ee_link, tool0) into their parents: fewer
    # bodies to move each step; their sites keep their names and poses.
    spec.compiler.fusestatic = True
    spec.option.timestep = timestep
    # Semi-implicit Euler, not implicitfast: with implicit actuator/joint damping the wheel
    # velocity loop and the contact solver disagree and the base slides ~10 % further than
    # the wheels roll (measured); with the explicit loop wheel travel and base travel agree
    # to < 0.1 %.
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    _add_world(spec, world)
    _add_robot(spec)
    return spec


def build_model(world: World, timestep: float) -> tuple[mujoco.MjModel, ModelIndex]:
    """Compile the model and look up the addresses the sim uses."""
    model = build_spec(world, timestep).compile()

    def joint_id(name: str) -> int:
        return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name))

    def actuator_id(name: str) -> int:
        return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name))

    def site_id(name: str) -> int:
        out = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name))
        if out < 0:
            raise RuntimeError(f"site {name} missing from the compiled model")
        return out

    free = joint_id("base_free")
    wheels = [joint_id(n) for n in WHEEL_JOINTS]
    arm = [joint_id(ARM_PREFIX + n) for n in ARM_JOINTS]
    return model, ModelIndex(
        base_body=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base_link")),
        base_qpos=int(model.jnt_qposadr[free]),
        base_dof=int(model.jnt_dofadr[free]),
        wheel_qpos=np.array([model.jnt_qposadr[j] for j in wheels]),
        wheel_dof=np.array([model.jnt_dofadr[j] for j in wheels]),
        wheel_actuators=np.array(
            [actuator_id(n.removesuffix("_joint") + "_motor") for n in WHEEL_JOINTS]
        ),
        arm_qpos=np.array([model.jnt_qposadr[j] for j in arm]),
        arm_dof=np.array([model.jnt_dofadr[j] for j in arm]),
        arm_actuators=np.array(
            [actuator_id(n.removesuffix("_joint") + "_servo") for n in ARM_JOINTS]
        ),
        arm_range=np.array([model.jnt_range[j] for j in arm], dtype=np.float64),
        lidar_site=site_id("lidar"),
        depth_site=site_id("depth_sensor"),
        detector_site=site_id(ARM_PREFIX + "detector"),
        tool0_site=site_id(ARM_PREFIX + "tool0"),
    )
