"""Errors of the localization service (all :class:`~amber.common.errors.AmberError`)."""

from __future__ import annotations

from amber.common.errors import AmberError


class LocalizationError(AmberError):
    """Base of every localization error."""

    code = "localization_error"


class MapError(LocalizationError):
    """A map file (YAML or image) is missing, malformed or inconsistent; names the file."""

    code = "invalid_map"


class InvalidPoseError(LocalizationError):
    """A requested pose or covariance is unusable (off the map, not positive definite, ...)."""

    code = "invalid_pose"


class NotLocalizedError(LocalizationError):
    """The filter has no pose yet (no initial pose, no scan processed)."""

    code = "not_localized"
