"""The error hierarchy shared by every AMBER package.

Each service derives its own errors from :class:`AmberError` and gives each one a
machine-readable ``code``. At the bus edge an :class:`AmberError` becomes an
:class:`~amber.common.messages.core.ErrorReply` with that code, and a remote
:class:`~amber.common.messages.core.ErrorReply` becomes a :class:`RemoteError` again, so
clients can branch on codes exactly as Nav2 clients branch on result codes.
"""

from __future__ import annotations


class AmberError(Exception):
    """Base of every error the project raises on purpose.

    Attributes:
        code: Stable machine-readable error code (snake_case), sent over the bus.
    """

    code: str = "internal_error"

    def __init__(self, message: str, *, code: str | None = None) -> None:
        super().__init__(message)
        if code is not None:
            self.code = code

    @property
    def message(self) -> str:
        """Human-readable message."""
        return str(self.args[0]) if self.args else ""


class CodecError(AmberError):
    """A payload could not be decoded or failed validation (type, NaN, range, size)."""

    code = "invalid_message"


class ConfigError(AmberError):
    """A configuration file or command-line option is invalid."""

    code = "invalid_config"


class MapError(ConfigError):
    """A map file (map_server YAML or image) is missing, malformed or inconsistent; names the file."""

    code = "invalid_map"


class WorldError(ConfigError):
    """A world file is invalid; the message names the file and the key."""

    code = "invalid_world"


class RemoteError(AmberError):
    """A service answered a query with an error reply."""

    code = "remote_error"


class ServiceUnavailable(AmberError):
    """No service answered a query before its timeout (absent, frozen or denied by ACL)."""

    code = "service_unavailable"


class TimeoutExpired(AmberError):
    """A wait in simulation time did not see its condition before the deadline."""

    code = "timeout"
