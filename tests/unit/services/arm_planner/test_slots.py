"""The arm planner's plugin slots: registries feed the CLI, the toppra extra says so."""

from __future__ import annotations

import argparse
import importlib.util

import numpy as np
import pytest

from amber.common.errors import ConfigError
from amber.services.arm_planner.core import (
    PATH_PLANNERS,
    TIME_PARAMETERIZATIONS,
    TOPPRA_EXTRA,
    ArmPlannerConfig,
)
from amber.services.arm_planner.errors import MissingExtra
from amber.services.arm_planner.node import add_args

LIMITS = (np.full(6, 3.0), np.full(6, 5.0))


def test_registries_feed_the_cli_choices() -> None:
    parser = argparse.ArgumentParser()
    add_args(parser)
    action = next(a for a in parser._actions if a.dest == "time_parameterization")
    assert tuple(action.choices or ()) == TIME_PARAMETERIZATIONS.names()
    assert set(PATH_PLANNERS.names()) == {"auto", "cartesian", "rrt_connect"}


def test_toppra_without_its_extra_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "toppra" else real(name, *a)
    )
    with pytest.raises(MissingExtra) as error:
        TIME_PARAMETERIZATIONS.create("toppra", *LIMITS, dt=0.02)
    assert TOPPRA_EXTRA in error.value.message and error.value.code == "missing_extra"
    assert "optional extra" in TIME_PARAMETERIZATIONS.describe()


def test_each_time_parameterisation_times_a_path() -> None:
    path = np.array([np.zeros(6), np.full(6, 0.3)])
    for name in TIME_PARAMETERIZATIONS.names():
        if name == "toppra" and importlib.util.find_spec("toppra") is None:
            continue
        timed = TIME_PARAMETERIZATIONS.create(name, *LIMITS, dt=0.02).parameterize(path)
        assert timed.positions[-1] == pytest.approx(path[-1])


def test_unknown_time_parameterisation_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="time_parameterization"):
        ArmPlannerConfig(time_parameterization="magic")
