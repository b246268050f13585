"""The mission service's parameters: ``config/scan_mission.toml`` (Nav2 params-file
style): the node's timeouts and plugin choices at the top level, the mission runner's
policy in ``[runner]``, the station layout in ``[station]``, the source estimator in
``[estimator]``.
"""

from __future__ import annotations

import msgspec

from amber.common.params import require
from amber.services.scan_mission.estimate import SOURCE_ESTIMATORS, EstimatorConfig
from amber.services.scan_mission.runner import RunnerConfig
from amber.services.scan_mission.stations import StationConfig


class ScanMissionParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Every tunable of ``amber service scan_mission``."""

    move_timeout: float = 900.0
    """Wall s to wait for one base or arm move."""
    source_estimator: str = "poisson_ml"
    """Source estimator plugin (``SOURCE_ESTIMATORS``)."""
    runner: RunnerConfig = msgspec.field(default_factory=RunnerConfig)
    """The mission runner's policy."""
    station: StationConfig = msgspec.field(default_factory=StationConfig)
    """Station layout."""
    estimator: EstimatorConfig = msgspec.field(default_factory=EstimatorConfig)
    """Source estimator parameters."""

    def __post_init__(self) -> None:
        require(self.move_timeout > 0, "move_timeout", "must be > 0")
        require(
            self.source_estimator in SOURCE_ESTIMATORS.names(),
            "source_estimator",
            f"must be one of {SOURCE_ESTIMATORS.describe()}",
        )
