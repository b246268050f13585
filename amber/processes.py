"""The process list, as data (openpilot style).

Each entry says how to start one service under the supervisor and what it needs
alive first. ``amber up`` starts every entry whose node module exists, in order,
each once its ``needs`` are alive.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from amber.common.clock import format_real_time_factor
from amber.common.world import World


@dataclass(frozen=True)
class LaunchContext:
    """What a process entry may use to build its arguments."""

    world: World
    world_path: Path
    map_path: Path
    real_time_factor: float
    """The sim's ``--rtf``: a factor, or ``amber.common.clock.RTF_MAX`` (adaptive)."""
    seed: int
    extra: dict[str, str] = field(default_factory=dict)
    """Per-launch settings: ``results_dir`` (the mission's store and reports),
    ``pose_file`` (localisation's last pose, unique to this launch), ``sim_state_file``
    (the sim's clock, base pose and arm joints, so a restarted sim continues where the
    robot is; unique to this launch), ``require_operator``
    (any non-empty value: the mission moves only while an operator console is connected)."""


@dataclass(frozen=True)
class ProcessSpec:
    """One supervised service.

    Attributes:
        name: Service name (also its liveliness token ``<robot>/<name>/alive``).
        args: Builds the service's own arguments (after the common Zenoh flags).
        needs: Services that must be alive before this one starts.
        command: ``service`` (``amber service NAME`` with the common Zenoh flags) or
            ``router`` (``amber router`` with only its own flags: a Zenoh router run as a
            supervised process, so the services can outlive it and reconnect).
    """

    name: str
    args: Callable[[LaunchContext], list[str]]
    needs: tuple[str, ...] = ()
    command: str = "service"

    @property
    def module(self) -> str:
        """The node module that ``amber service NAME`` runs."""
        return f"amber.services.{self.name}.node"

    def available(self) -> bool:
        """True if this service's node exists in this installation."""
        if self.command == "router":
            return True
        try:
            return importlib.util.find_spec(self.module) is not None
        except ModuleNotFoundError:
            return False


def sim_args(ctx: LaunchContext) -> list[str]:
    """Arguments of the sim: the world, the real-time factor, the seed (and the state file;
    ``extra["pace_hold"] == "off"`` turns the pace holds off, for a side-by-side)."""
    args = [
        "--world",
        str(ctx.world_path),
        "--rtf",
        format_real_time_factor(ctx.real_time_factor),
        "--seed",
        str(ctx.seed),
    ]
    if "sim_state_file" in ctx.extra:
        args += ["--state-file", ctx.extra["sim_state_file"]]
    if ctx.extra.get("pace_hold") == "off":
        args += ["--set", "pace_hold.enabled=false"]
    return args


def _localization_args(ctx: LaunchContext) -> list[str]:
    x, y, yaw = ctx.world.start
    # The operator's known start pose, as a user would give it to AMCL; a restart within
    # the same launch resumes from the last pose in the launch's own pose file.
    args = ["--map", str(ctx.map_path), "--initial-pose", f"{x:g}", f"{y:g}", f"{yaw:g}"]
    if "pose_file" in ctx.extra:
        args += ["--pose-file", ctx.extra["pose_file"]]
    return args


MISSION_MAPPING_SCAN_PERIOD_S = 0.1
"""Beside a mission the SLAM takes one scan per this many sim s (10 of the lidar's 20 Hz):
the base moves slowly there, and localisation and the planners share the cores."""


def mapping_args(ctx: LaunchContext) -> list[str]:
    """Arguments of the mapping service: the operator's start pose, which defines ``map``
    (the world file itself is never passed: only the sim reads it)."""
    x, y, yaw = ctx.world.start
    return ["--initial-pose", f"{x:g}", f"{y:g}", f"{yaw:g}"]


def _mission_mapping_args(ctx: LaunchContext) -> list[str]:
    return [*mapping_args(ctx), "--scan-period", f"{MISSION_MAPPING_SCAN_PERIOD_S:g}"]


def _map_args(ctx: LaunchContext) -> list[str]:
    return ["--map", str(ctx.map_path)]


def launch_pose_file(log_dir: Path) -> str:
    """A last-pose file unique to one launch of the stack, under ``log_dir``."""
    import uuid

    return str(log_dir / f"localization-pose-{uuid.uuid4().hex[:12]}.json")


def launch_sim_state_file(log_dir: Path) -> str:
    """A sim state file unique to one launch of the stack, under ``log_dir``."""
    import uuid

    return str(log_dir / f"sim-state-{uuid.uuid4().hex[:12]}.json")


def _mission_args(ctx: LaunchContext) -> list[str]:
    args = ["--results-dir", ctx.extra.get("results_dir", "results")]
    if ctx.extra.get("require_operator"):
        args.append("--require-operator")
    return args


def _no_args(_ctx: LaunchContext) -> list[str]:
    return []


PROCESSES: tuple[ProcessSpec, ...] = (
    ProcessSpec("sim", sim_args),
    # SLAM alongside the mission: publishes mapping/pose and mapping/map (the live map) while
    # localisation and the base planner keep to the saved map the mission was planned on
    # (docs/ARCHITECTURE.md, "Mapping during a mission"). Nothing waits for it.
    ProcessSpec("mapping", _mission_mapping_args, needs=("sim",)),
    ProcessSpec("localization", _localization_args, needs=("sim",)),
    ProcessSpec("base_planner", _map_args, needs=("localization",)),
    ProcessSpec("arm_planner", _no_args, needs=("sim",)),
    ProcessSpec(
        "scan_mission", _mission_args, needs=("localization", "base_planner", "arm_planner")
    ),
)
"""Every service, in start order."""


def available_processes() -> list[ProcessSpec]:
    """The entries of :data:`PROCESSES` whose node exists, with needs pruned to those."""
    present = [spec for spec in PROCESSES if spec.available()]
    names = {spec.name for spec in present}
    return [
        ProcessSpec(spec.name, spec.args, tuple(n for n in spec.needs if n in names))
        for spec in present
    ]
