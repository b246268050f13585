"""The thin shell every service node runs in.

:func:`run_node` parses the common flags, sets up logging, opens the Zenoh session
(always closed), declares health, installs SIGINT/SIGTERM handlers that set
``ctx.stop`` and runs the service body. A node's body is wiring only: the service
logic lives in its library core.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import zenoh

from amber.common.bus import QueryServer
from amber.common.errors import AmberError
from amber.common.health import Health
from amber.common.keys import Keys
from amber.common.session import SessionOptions, add_session_args, open_session

log = logging.getLogger("amber")


@dataclass
class NodeContext:
    """What a node body gets: bus session, keys, health, parsed args and a stop event."""

    service: str
    session: zenoh.Session
    keys: Keys
    health: Health
    args: argparse.Namespace
    options: SessionOptions
    stop: threading.Event
    log: logging.Logger


STOP_POLL_S = 0.5
"""Wall seconds between checks of a stop event the main thread waits on (see
:func:`wait_for_stop`)."""

SERVER_JOIN_TIMEOUT_S = 5.0
"""Wall seconds a stopping node waits in all for its query workers to end once its
session is closed (they end within milliseconds; the bound keeps a stop bounded)."""


def wait_for_stop(stop: threading.Event, poll_s: float = STOP_POLL_S) -> None:
    """Block the main thread until ``stop`` is set, in slices of ``poll_s`` wall seconds.

    Why not ``stop.wait()``: a process-directed SIGTERM may be delivered to any thread,
    and Zenoh's runtime threads are many. Python's C-level handler then only flags the
    signal; the Python handler (which sets ``stop``) runs in the main thread the next
    time it executes bytecode. A main thread blocked in an untimed ``Event.wait()`` never
    does, so the process ignored SIGTERM until SIGKILL (seen once in 20 stack stops).
    A timed wait returns to the interpreter every ``poll_s`` and runs the handler.
    """
    while not stop.wait(poll_s):
        pass


def setup_logging(service: str, level: str = "INFO") -> None:
    """Log to stderr with sim-independent wall timestamps and the service name."""
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s {service} %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
        force=True,
    )


def run_node(
    service: str,
    argv: Sequence[str] | None,
    body: Callable[[NodeContext], None],
    *,
    add_args: Callable[[argparse.ArgumentParser], None] | None = None,
    description: str = "",
) -> int:
    """Run a service node; returns the process exit code (0 clean, 2 bad config, 1 crash)."""
    parser = argparse.ArgumentParser(prog=f"amber service {service}", description=description)
    add_session_args(parser)
    parser.add_argument("--log-level", default="INFO")
    if add_args is not None:
        add_args(parser)
    args = parser.parse_args(list(argv) if argv is not None else None)
    setup_logging(service, args.log_level)
    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        options = SessionOptions.from_args(args)
        keys = Keys(options.robot)
        with open_session(options) as session, Health(session, keys, service) as health:
            ctx = NodeContext(
                service,
                session,
                keys,
                health,
                args,
                options,
                stop,
                logging.getLogger(f"amber.{service}"),
            )
            body(ctx)
    except AmberError as exc:
        log.error("%s: %s", exc.code, exc.message)
        return 2
    except Exception:
        log.exception("%s crashed", service)
        return 1
    finally:
        # The session is closed here: its query workers end, and must end before the
        # interpreter finalises (see QueryServer).
        still_running = QueryServer.join_all(SERVER_JOIN_TIMEOUT_S)
        if still_running:
            log.warning("query workers still running at exit: %s", ", ".join(still_running))
    log.info("%s stopped", service)
    return 0
