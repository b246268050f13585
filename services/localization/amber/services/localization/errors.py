"""Errors of the localization service (all :class:`~amber.common.errors.AmberError`)."""

from __future__ import annotations

from amber.common.errors import AmberError, MapError

__all__ = ["InvalidPoseError", "LocalizationError", "MapError", "NotLocalizedError"]


class LocalizationError(AmberError):
    """Base of every localization error."""

    code = "localization_error"


class InvalidPoseError(LocalizationError):
    """A requested pose or covariance is unusable (off the map, not positive definite, ...)."""

    code = "invalid_pose"


class NotLocalizedError(LocalizationError):
    """The filter has no pose yet (no initial pose, no scan processed)."""

    code = "not_localized"
