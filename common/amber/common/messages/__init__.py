"""Typed wire messages (msgspec Structs encoded as MessagePack maps).

``core`` holds the sensor, geometry and health messages; each service's request and
reply types live in a module named after it (``localization``, ``base_planner``,
``arm_planner``, ``mission``) so the schema of every key is in ``common``.
"""

from amber.common.messages._base import SCHEMA_VERSION, Message, Stamped
from amber.common.messages.core import *  # noqa: F403
from amber.common.messages.core import __all__ as _core_all

__all__ = ["SCHEMA_VERSION", "Message", "Stamped", *_core_all]
