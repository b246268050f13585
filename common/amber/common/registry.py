"""Plugin slots: one registry per slot, by name (Nav2's ``planner_plugins`` /
``controller_plugins``, without the dynamic loading).

A slot is a Protocol in the service that owns it; implementations register a factory
under a name, the params file selects one by that name, and the node's flag offers the
registry's names as ``choices``::

    GLOBAL_PLANNERS: Registry[GridPlanner] = Registry("global planner")
    GLOBAL_PLANNERS.register("astar", lambda config: AStarPlanner(config.cost_weight))
    parser.add_argument("--global-planner", choices=GLOBAL_PLANNERS.names())
    planner = GLOBAL_PLANNERS.create(params.global_planner, config)

A registry entry may carry a note for users (an optional dependency, say): it shows in
``describe`` and in the error of a name that is not registered.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Generic, TypeVar

from amber.common.errors import ConfigError

T = TypeVar("T")


class Registry(Generic[T]):
    """Named factories of one slot's implementations."""

    def __init__(self, slot: str) -> None:
        self.slot = slot
        self._factories: dict[str, Callable[..., T]] = {}
        self._notes: dict[str, str] = {}

    def register(self, name: str, factory: Callable[..., T], note: str = "") -> None:
        """Add ``factory`` under ``name``.

        Raises:
            ValueError: ``name`` is taken (two plugins would silently shadow each other).
        """
        if name in self._factories:
            raise ValueError(f"{self.slot} {name!r} is already registered")
        self._factories[name] = factory
        if note:
            self._notes[name] = note

    def names(self) -> tuple[str, ...]:
        """Registered names, in registration order (the first is the default)."""
        return tuple(self._factories)

    def describe(self) -> str:
        """``name (note), name, ...`` for help texts."""
        return ", ".join(f"{n} ({self._notes[n]})" if n in self._notes else n for n in self.names())

    def check(self, name: str) -> None:
        """Raise unless ``name`` is registered.

        Raises:
            ConfigError: naming the slot and the known names.
        """
        if name not in self._factories:
            raise ConfigError(f"unknown {self.slot} {name!r}; known: {self.describe()}")

    def create(self, name: str, *args: Any, **kwargs: Any) -> T:
        """A new instance of ``name``'s implementation.

        Raises:
            ConfigError: unknown name (or the factory's own error).
        """
        self.check(name)
        return self._factories[name](*args, **kwargs)
