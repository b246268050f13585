"""The key registry: every Zenoh key expression of the system, in one place.

Keys are ``<robot>/<service>/<name>``; commands are addressed to the consumer
(``<robot>/sim/cmd/...``) so an ACL can say who may command what. Nothing publishes
on a wildcard. Build a :class:`Keys` for a robot prefix and use its attributes::

    keys = Keys("amber")
    session.declare_publisher(keys.sim_scan)
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from amber.common.errors import ConfigError

SERVICES = ("sim", "mapping", "localization", "base_planner", "arm_planner", "scan_mission")
"""Every service name, in start order."""

_PREFIX_RE = re.compile(r"^[a-z][a-z0-9_]{0,31}$")


def action_keys(base: str) -> dict[str, str]:
    """Sub-keys of an action rooted at ``base``.

    ``goal`` (query: accept/reject at once with a goal id), ``cancel`` (query),
    ``result`` (query by goal id; works after a reconnect), ``feedback`` (pub).
    """
    return {
        "goal": f"{base}/goal",
        "cancel": f"{base}/cancel",
        "result": f"{base}/result",
        "feedback": f"{base}/feedback",
    }


@dataclass(frozen=True)
class ActionKeys:
    """The four keys of one action."""

    goal: str
    cancel: str
    result: str
    feedback: str

    @classmethod
    def under(cls, base: str) -> ActionKeys:
        """Action keys rooted at ``base``."""
        return cls(**action_keys(base))


class Keys:
    """All key expressions for one robot prefix (default ``amber``)."""

    def __init__(self, robot: str = "amber") -> None:
        if not _PREFIX_RE.match(robot):
            raise ConfigError(
                f"robot prefix {robot!r} must be snake_case: a lowercase letter, then "
                "lowercase letters, digits or '_', at most 32 characters"
            )
        self.robot = robot
        r = robot
        # sim
        self.sim_clock = f"{r}/sim/clock"
        self.sim_scan = f"{r}/sim/scan"
        self.sim_odom = f"{r}/sim/odom"
        self.sim_joint_states = f"{r}/sim/joint_states"
        self.sim_radiation = f"{r}/sim/radiation"
        self.sim_points = f"{r}/sim/points"
        self.sim_points_mast = f"{r}/sim/points_mast"
        self.sim_ground_truth = f"{r}/sim/ground_truth"
        # The sim's safety controller (protective stop, true-geometry clearance):
        # evaluation and the mission's stop recovery only, never a planner input.
        self.sim_safety = f"{r}/sim/safety"
        self.sim_cmd_base_velocity = f"{r}/sim/cmd/base_velocity"
        self.sim_cmd_arm_trajectory = f"{r}/sim/cmd/arm_trajectory"
        # A planner or the estimator at work while the robot waits: pace at real time.
        self.sim_cmd_pace = f"{r}/sim/cmd/pace"
        self.sim_srv_control = f"{r}/sim/srv/control"
        # The UR dashboard's "unlock protective stop": its own key so an ACL can give it
        # to the mission without the rest of sim control.
        self.sim_srv_unlock_protective_stop = f"{r}/sim/srv/unlock_protective_stop"
        # localization
        self.localization_pose = f"{r}/localization/pose"
        self.localization_particles = f"{r}/localization/particles"
        # map→odom (REP-105), the correction localisation applies to the sim's odometry
        self.localization_map_to_odom = f"{r}/localization/map_to_odom"
        self.localization_srv_set_pose = f"{r}/localization/srv/set_pose"
        self.localization_srv_map = f"{r}/localization/srv/map"
        # mapping
        self.mapping_pose = f"{r}/mapping/pose"
        self.mapping_map = f"{r}/mapping/map"
        self.mapping_srv_map = f"{r}/mapping/srv/map"
        self.mapping_srv_save = f"{r}/mapping/srv/save"
        self.mapping_srv_state = f"{r}/mapping/srv/state"
        # base planner
        self.base_planner_srv_plan = f"{r}/base_planner/srv/plan"
        self.base_planner_navigate = ActionKeys.under(f"{r}/base_planner/srv/navigate")
        self.base_planner_follow = ActionKeys.under(f"{r}/base_planner/srv/follow")
        self.base_planner_path = f"{r}/base_planner/path"
        # arm planner
        self.arm_planner_srv_ik = f"{r}/arm_planner/srv/ik"
        self.arm_planner_srv_plan = f"{r}/arm_planner/srv/plan"
        self.arm_planner_move = ActionKeys.under(f"{r}/arm_planner/srv/move")
        self.arm_planner_servo = ActionKeys.under(f"{r}/arm_planner/srv/servo")
        # scan mission
        self.scan_mission_srv_start = f"{r}/scan_mission/srv/start"
        self.scan_mission_srv_status = f"{r}/scan_mission/srv/status"
        self.scan_mission_srv_cancel = f"{r}/scan_mission/srv/cancel"
        self.scan_mission_srv_resume = f"{r}/scan_mission/srv/resume"
        self.scan_mission_srv_list = f"{r}/scan_mission/srv/list"
        self.scan_mission_state = f"{r}/scan_mission/state"
        self.scan_mission_measurements = f"{r}/scan_mission/measurements"

    def sim_points_of(self, frame: str) -> str:
        """Cloud key of the depth camera whose frame is ``frame`` (``depth_sensor`` publishes on
        ``sim/points``, ``depth_<name>`` on ``sim/points_<name>``)."""
        if frame == "depth_sensor":
            return self.sim_points
        return f"{self.robot}/sim/points_{frame.removeprefix('depth_')}"

    def alive(self, service: str) -> str:
        """Liveliness token key of ``service``."""
        self._check_service(service)
        return f"{self.robot}/{service}/alive"

    def status(self, service: str) -> str:
        """1 Hz status key of ``service``."""
        self._check_service(service)
        return f"{self.robot}/{service}/status"

    @property
    def all_alive(self) -> str:
        """Wildcard selector for every liveliness token of this robot (subscribe only)."""
        return f"{self.robot}/*/alive"

    def operator_console(self, console_id: str) -> str:
        """Liveliness token key of one operator console (``amber mission ... --wait``)."""
        if not console_id or any(c in console_id for c in "/*$?#"):
            raise ValueError(f"invalid console id {console_id!r}")
        return f"{self.robot}/operator/{console_id}/console"

    @property
    def operator_consoles(self) -> str:
        """Wildcard selector for every operator console token (liveliness subscribe)."""
        return f"{self.robot}/operator/*/console"

    @property
    def all_status(self) -> str:
        """Wildcard selector for every status key of this robot (subscribe only)."""
        return f"{self.robot}/*/status"

    def command_keys(self) -> list[str]:
        """Every key on which a service accepts commands or queries (for fuzzing and ACLs)."""
        keys = [
            self.sim_cmd_base_velocity,
            self.sim_cmd_arm_trajectory,
            self.sim_cmd_pace,
            self.sim_srv_control,
            self.sim_srv_unlock_protective_stop,
            self.localization_srv_set_pose,
            self.localization_srv_map,
            self.mapping_srv_map,
            self.mapping_srv_save,
            self.mapping_srv_state,
            self.base_planner_srv_plan,
            self.arm_planner_srv_ik,
            self.arm_planner_srv_plan,
            self.scan_mission_srv_start,
            self.scan_mission_srv_status,
            self.scan_mission_srv_cancel,
            self.scan_mission_srv_resume,
            self.scan_mission_srv_list,
        ]
        for action in (
            self.base_planner_navigate,
            self.base_planner_follow,
            self.arm_planner_move,
            self.arm_planner_servo,
        ):
            keys += [action.goal, action.cancel, action.result]
        return keys

    @staticmethod
    def _check_service(service: str) -> None:
        if service not in SERVICES and not _PREFIX_RE.match(service):
            raise ConfigError(f"unknown service name {service!r}")
