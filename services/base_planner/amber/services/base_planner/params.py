"""The base planner's parameters: ``config/base_planner.toml`` (Nav2 params-file style).

The node's own tunables at the top level, the navigator's in ``[navigator]`` and its
sub-tables. ``amber params base_planner`` prints the defaults as a file.
"""

from __future__ import annotations

import msgspec

from amber.common.params import require
from amber.services.base_planner.follow import FollowConfig
from amber.services.base_planner.navigator import NavigatorConfig


class BasePlannerParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Every tunable of ``amber service base_planner``."""

    rate: float = 20.0
    """Control rate, Hz of sim time."""
    feedback_period: float = 0.5
    """Period of the navigate action's feedback, sim s."""
    navigator: NavigatorConfig = msgspec.field(default_factory=NavigatorConfig)
    """The navigate-to-pose core."""
    follow: FollowConfig = msgspec.field(default_factory=FollowConfig)
    """Path following at a given speed (the ``follow`` action)."""

    def __post_init__(self) -> None:
        require(self.rate > 0, "rate", "must be > 0")
        require(self.feedback_period > 0, "feedback_period", "must be > 0")
