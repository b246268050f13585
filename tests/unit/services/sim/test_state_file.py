"""The sim's stored state: a restarted sim continues where the robot was."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from amber.common.geometry import quaternion_to_yaw
from amber.common.robot import ARM_HOME
from amber.services.sim.core import SimConfig, Simulation
from amber.services.sim.runner import SimRunner
from amber.services.sim.state_file import SimState, load_state, save_state

from .conftest import room_world


def test_a_state_round_trips_and_a_torn_or_missing_file_reads_as_none(tmp_path: Path) -> None:
    path = tmp_path / "sim-state.json"
    assert load_state(path) is None
    state = SimState(stamp=12.5, base=[1.0, 2.0, 0.3], arm=[0.1, -1.0, 1.2, -1.5, -1.57, 0.0])
    save_state(path, state)
    assert load_state(path) == state
    path.write_text('{"stamp": 1.0, "base": [1.0, 2.0]')  # torn
    assert load_state(path) is None
    path.write_text('{"stamp": 1.0, "base": [1.0, 2.0, 0.0], "arm": [0, 0, 0, 0, 0, 0], "x": 1}')
    assert load_state(path) is None  # unknown field


def test_restore_continues_the_clock_and_puts_the_robot_where_it_was() -> None:
    sim = Simulation(room_world(), SimConfig().noiseless())
    first_epoch = sim.odometry_epoch
    arm = np.array(ARM_HOME) + np.array([0.2, -0.1, 0.1, 0.0, 0.1, 0.0])
    restarted = Simulation(room_world(), SimConfig().noiseless())
    assert restarted.odometry_epoch != first_epoch  # a new odom frame per process
    emitted: list[tuple[str, object]] = []
    runner = SimRunner(restarted, lambda name, message: emitted.append((name, message)))
    runner.restore(40.0, (2.0, 1.5, 0.4), arm.tolist())
    assert restarted.time == pytest.approx(40.0)
    x, y, yaw = restarted.base_pose()
    assert (x, y, yaw) == pytest.approx((2.0, 1.5, 0.4), abs=1e-6)
    np.testing.assert_allclose(restarted.arm_positions(), arm, atol=1e-9)
    while restarted.time < 40.5:
        runner.step()
    odom = [m for name, m in emitted if name == "odom"]
    assert odom and all(m.stamp > 40.0 for m in odom)  # type: ignore[attr-defined]
    last = odom[-1]
    assert last.epoch == restarted.odometry_epoch  # type: ignore[attr-defined]
    # odom restarts at the restored pose (odom = map there), and the robot stays put
    position = last.pose.pose.position  # type: ignore[attr-defined]
    assert (position.x, position.y) == pytest.approx((2.0, 1.5), abs=1e-3)
    assert quaternion_to_yaw(last.pose.pose.orientation) == pytest.approx(0.4, abs=1e-3)  # type: ignore[attr-defined]
    x, y, _ = restarted.base_pose()
    assert (x, y) == pytest.approx((2.0, 1.5), abs=2e-3)
