"""Shared, expensive fixtures of the arm planner tests (model and meshes load once)."""

from __future__ import annotations

import pytest

from amber.services.arm_planner.core import ArmPlanner


@pytest.fixture(scope="module")
def planner() -> ArmPlanner:
    """A planner with an empty environment (robot and floor only)."""
    return ArmPlanner(seed=3)
