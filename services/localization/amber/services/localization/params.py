"""The localisation service's parameters: ``config/localization.toml`` (Nav2 params-file
style): the node's periods at the top level, the filter in ``[amcl]`` (its sensor model,
motion model and scan refinement in sub-tables), stamp pairing in ``[core]``.
"""

from __future__ import annotations

import msgspec

from amber.common.params import require
from amber.services.localization.amcl import AmclConfig
from amber.services.localization.service import CoreOptions


class LocalizationParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Every tunable of ``amber service localization``."""

    seed: int = 0
    """Seed of the filter's random numbers (fixed: runs repeat exactly)."""
    particles_period: float = 1.0
    """Period of the particle cloud message, sim s."""
    pose_save_period: float = 0.25
    """Period of saving the last pose to ``--pose-file``, sim s."""
    odom_wait: float = 0.25
    """A scan waits this long for the odometry at its stamp before it is dropped, wall s."""
    amcl: AmclConfig = msgspec.field(default_factory=AmclConfig)
    """The particle filter."""
    core: CoreOptions = msgspec.field(default_factory=CoreOptions)
    """Stamp pairing and published particles."""

    def __post_init__(self) -> None:
        require(self.particles_period > 0, "particles_period", "must be > 0")
        require(self.pose_save_period > 0, "pose_save_period", "must be > 0")
        require(self.odom_wait >= 0, "odom_wait", "must be >= 0")
