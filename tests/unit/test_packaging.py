"""Each distribution declares what it imports, and a service host pulls only its own stack."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DISTRIBUTIONS = {"common": ROOT / "common"} | {
    p.parent.name: p.parent for p in sorted((ROOT / "services").glob("*/pyproject.toml"))
}

IMPORT_TO_DISTRIBUTION = {
    "PIL": "pillow",
    "yaml": "pyyaml",
    "zenoh": "eclipse-zenoh",
    "pinocchio": "pin",
    "example_robot_data": "example-robot-data",
    "octomap": "octomap-python",
}
"""Import names whose distribution is named differently (the rest are the same)."""

HEAVY = {"mujoco", "ompl", "pin", "coal"}


def _requirement_name(requirement: str) -> str:
    name = requirement
    for separator in "<>=![; ":
        name = name.split(separator, 1)[0]
    return name.strip().lower()


def _declared(folder: Path) -> set[str]:
    project = tomllib.loads((folder / "pyproject.toml").read_text())["project"]
    names = {_requirement_name(r) for r in project.get("dependencies", [])}
    for extra in project.get("optional-dependencies", {}).values():
        names |= {_requirement_name(r) for r in extra}
    return names


def _third_party_imports(folder: Path) -> set[str]:
    stdlib = set(sys.stdlib_module_names)
    found: set[str] = set()
    for path in folder.rglob("*.py"):
        if ".venv" in path.parts or "build" in path.parts:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                roots = [alias.name.split(".")[0] for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                roots = [node.module.split(".")[0]]
            else:
                continue
            found |= {r for r in roots if r not in stdlib and r != "amber"}
    return found


@pytest.mark.parametrize("name", sorted(DISTRIBUTIONS))
def test_every_third_party_import_is_declared(name: str) -> None:
    folder = DISTRIBUTIONS[name]
    declared = _declared(folder)
    imported = {IMPORT_TO_DISTRIBUTION.get(m, m).lower() for m in _third_party_imports(folder)}
    assert imported <= declared, f"{name} imports {sorted(imported - declared)} undeclared"


def test_services_depend_on_common_only_within_the_workspace() -> None:
    for name, folder in DISTRIBUTIONS.items():
        workspace = {d for d in _declared(folder) if d.startswith("amber-")}
        assert workspace <= ({"amber-common"} if name != "common" else set()), name


def test_localization_and_sim_hosts_do_not_pull_the_planning_stack() -> None:
    assert not _declared(DISTRIBUTIONS["localization"]) & HEAVY
    assert not _declared(DISTRIBUTIONS["sim"]) & {"ompl", "pin", "coal"}
    assert not _declared(DISTRIBUTIONS["common"]) & HEAVY


BLOCKER = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {blocked!r}:
            raise ImportError("blocked on this host: " + name)
sys.meta_path.insert(0, Block())
import {module}
print("ok")
"""


@pytest.mark.parametrize(
    ("module", "blocked"),
    [
        ("amber.services.localization.node", {"mujoco", "ompl", "pinocchio", "coal"}),
        ("amber.services.base_planner.node", {"mujoco", "ompl", "pinocchio", "coal"}),
        ("amber.services.sim.node", {"ompl", "pinocchio", "coal"}),
        ("amber.common.launcher", {"mujoco", "ompl", "pinocchio", "coal", "scipy"}),
    ],
)
def test_a_service_imports_without_the_others_stacks(module: str, blocked: set[str]) -> None:
    code = BLOCKER.format(blocked=sorted(blocked), module=module)
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr[-2000:]
