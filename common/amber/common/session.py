"""Zenoh session factory.

Sessions are built from :class:`SessionOptions`: an optional JSON5 config file, then
command-line overrides (``--mode``, ``--connect``, ``--listen``, ``--user``/``--password``).
Always use :func:`open_session` as a context manager so the session is closed — an
unclosed session can hang the process at exit.

Defaults suit one machine: peer mode, multicast scouting off, connecting to
``tcp/127.0.0.1:7447`` where ``amber up`` (or ``amber router``) listens, and a short
liveliness lease (3 s) so a frozen process is noticed quickly.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from amber.common.errors import ConfigError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the local router (``amber up`` / ``amber router``) listens by default."""

ENV_CONNECT = "AMBER_CONNECT"
ENV_CONFIG = "AMBER_ZENOH_CONFIG"
ENV_ROBOT = "AMBER_ROBOT"

LEASE_MS = 3000
"""Transport lease: a frozen peer's liveliness tokens vanish after about this long."""


@dataclass
class SessionOptions:
    """How to open a Zenoh session.

    Attributes:
        config: Path of a Zenoh JSON5 config file, applied first.
        mode: ``peer``, ``client`` or ``router``; None keeps the file's (default ``peer``).
        connect: Endpoints to connect to, e.g. ``tcp/10.0.0.2:7447``.
        listen: Endpoints to listen on.
        user: User name for user/password authentication.
        password: Password for user/password authentication.
        robot: Key prefix of the robot (see :class:`~amber.common.keys.Keys`).
    """

    config: Path | None = None
    mode: str | None = None
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    user: str | None = None
    password: str | None = None
    robot: str = "amber"

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SessionOptions:
        """Build options from the common CLI flags added by :func:`add_session_args`."""
        config = args.config or os.environ.get(ENV_CONFIG)
        connect = list(args.connect or [])
        if not connect and os.environ.get(ENV_CONNECT):
            connect = [e for e in os.environ[ENV_CONNECT].split(",") if e]
        return cls(
            config=Path(config) if config else None,
            mode=args.mode,
            connect=connect,
            listen=list(args.listen or []),
            user=args.user,
            password=args.password or os.environ.get("AMBER_PASSWORD"),
            robot=args.robot or os.environ.get(ENV_ROBOT, "amber"),
        )

    def to_args(self) -> list[str]:
        """The CLI flags that reproduce these options (for child processes)."""
        out: list[str] = ["--robot", self.robot]
        if self.config:
            out += ["--config", str(self.config)]
        if self.mode:
            out += ["--mode", self.mode]
        for endpoint in self.connect:
            out += ["--connect", endpoint]
        for endpoint in self.listen:
            out += ["--listen", endpoint]
        if self.user:
            out += ["--user", self.user]
        return out


SESSION_MODES = ("peer", "client", "router")


def _shared_mode_action(dest: str, values: Sequence[str]) -> type[argparse.Action]:
    """An action for ``--mode`` that stores a value of ``values`` in ``dest`` and a session
    mode in ``mode`` (the value sets are disjoint, so the value says which is meant)."""
    other = frozenset(values)

    class SharedMode(argparse.Action):
        def __call__(
            self,
            parser: argparse.ArgumentParser,
            namespace: argparse.Namespace,
            value: object,
            option_string: str | None = None,
        ) -> None:
            setattr(namespace, dest if value in other else self.dest, value)

    return SharedMode


def add_session_args(
    parser: argparse.ArgumentParser,
    *,
    mode_shared: tuple[str, Sequence[str]] | None = None,
) -> None:
    """Add the common flags ``--config --connect --listen --mode --user --password --robot``.

    ``mode_shared=(dest, values)``: the command's own setting ``dest`` is also spelled
    ``--mode`` (e.g. ``amber mission start --mode stop``): ``--mode`` then takes ``values``
    too and stores those in ``dest``, the session modes in ``mode`` as always.
    """
    group = parser.add_argument_group("zenoh")
    group.add_argument("--config", help="Zenoh JSON5 config file")
    group.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="endpoint to connect to (repeatable)"
    )
    group.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on (repeatable)"
    )
    if mode_shared is None:
        group.add_argument("--mode", choices=SESSION_MODES, help="Zenoh session mode")
    else:
        dest, values = mode_shared
        group.add_argument(
            "--mode",
            choices=(*values, *SESSION_MODES),
            action=_shared_mode_action(dest, values),
            help=f"{', '.join(values)} (the command's {dest}) or the Zenoh session mode "
            f"({', '.join(SESSION_MODES)})",
        )
    group.add_argument("--user", help="user name for authentication")
    group.add_argument("--password", help="password (or set AMBER_PASSWORD)")
    group.add_argument("--robot", help="robot key prefix (default amber)")


def build_config(options: SessionOptions) -> zenoh.Config:
    """Translate options into a :class:`zenoh.Config`.

    Raises:
        ConfigError: if the config file is missing or invalid.
    """
    if options.config is not None:
        if not options.config.is_file():
            raise ConfigError(f"Zenoh config file not found: {options.config}")
        try:
            config = zenoh.Config.from_file(str(options.config))
        except Exception as exc:
            raise ConfigError(f"{options.config}: invalid Zenoh config: {exc}") from exc
        from_file = True
    else:
        config = zenoh.Config()
        from_file = False
    try:
        if options.mode:
            config.insert_json5("mode", json.dumps(options.mode))
        if not from_file:
            config.insert_json5("scouting/multicast/enabled", "false")
            config.insert_json5("transport/link/tx/lease", str(LEASE_MS))
            if not options.connect and options.mode != "router":
                config.insert_json5("connect/endpoints", json.dumps([DEFAULT_ENDPOINT]))
        if options.connect:
            config.insert_json5("connect/endpoints", json.dumps(options.connect))
        if options.listen:
            config.insert_json5("listen/endpoints", json.dumps(options.listen))
        if options.user:
            if options.password is None:
                raise ConfigError("--user given without a password (--password or AMBER_PASSWORD)")
            config.insert_json5(
                "transport/auth/usrpwd",
                json.dumps({"user": options.user, "password": options.password}),
            )
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(f"invalid Zenoh option: {exc}") from exc
    return config


@contextmanager
def open_session(options: SessionOptions) -> Iterator[zenoh.Session]:
    """Open a Zenoh session and close it on exit, whatever happens."""
    config = build_config(options)
    try:
        session = zenoh.open(config)
    except Exception as exc:
        raise ConfigError(f"cannot open Zenoh session: {exc}") from exc
    try:
        yield session
    finally:
        session.close()
