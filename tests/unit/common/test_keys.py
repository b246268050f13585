"""Key registry: prefix validation and no wildcards on published keys."""

from __future__ import annotations

import pytest

from amber.common.errors import ConfigError
from amber.common.keys import Keys


def test_every_key_has_the_prefix_and_no_wildcard() -> None:
    keys = Keys("robot_2")
    values = [v for k, v in vars(keys).items() if isinstance(v, str) and k != "robot"]
    values += keys.command_keys()
    assert values and all(v.startswith("robot_2/") and "*" not in v for v in values)
    assert keys.sim_cmd_base_velocity == "robot_2/sim/cmd/base_velocity"
    assert keys.base_planner_navigate.goal == "robot_2/base_planner/srv/navigate/goal"
    assert keys.alive("sim") == "robot_2/sim/alive"


@pytest.mark.parametrize("bad", ["", "Amber", "a/b", "a*", "1robot", "x" * 40])
def test_bad_prefix_is_rejected(bad: str) -> None:
    with pytest.raises(ConfigError, match="prefix"):
        Keys(bad)
