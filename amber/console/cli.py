"""``amber console [--port 8080]``: the operator web console, served by uvicorn.

The console's own Zenoh session only watches (on the secure stack give it the
``viewer`` user: ``--config deploy/secure/clients/viewer.json5`` or ``--user viewer``).
Commands then need an operator login on the page; the console sends them as that user.
On a stack without authentication (``amber up``), anyone who reaches the page may
command, as anyone on that Zenoh network may with ``amber mission``; bind to loopback
(the default) or pass ``--login`` to insist on credentials checked by a secure router.
Credentials travel as HTTP Basic authorisation: off loopback, serve HTTPS
(``--ssl-certfile``/``--ssl-keyfile``).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
from typing import Any

from amber.common.errors import ConfigError
from amber.common.params import add_params_args, params_from_args
from amber.common.session import SessionOptions, add_session_args, build_config, open_session

log = logging.getLogger("amber.console")


def session_has_user(options: SessionOptions) -> bool:
    """True if the session authenticates with a user (flag or client config file)."""
    if options.user:
        return True
    try:
        config = build_config(options)
        value: Any = json.loads(config.get_json("transport/auth/usrpwd/user"))
    except (ConfigError, ValueError, KeyError):
        return False
    return bool(value)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``amber console``."""
    import uvicorn

    from amber.common.node import setup_logging
    from amber.console.app import create_app
    from amber.console.hub import ConsoleConfig, ConsoleHub

    parser = argparse.ArgumentParser(
        prog="amber console", description="Operator web console for the scan mission."
    )
    defaults = ConsoleConfig()
    parser.add_argument("--port", type=int, help=f"HTTP port (default {defaults.port})")
    parser.add_argument("--host", help=f"address to bind (default {defaults.host})")
    parser.add_argument(
        "--login",
        action="store_true",
        help="require operator credentials for commands (default when the console's own "
        "session authenticates, i.e. on the secure stack)",
    )
    parser.add_argument("--ssl-certfile", help="serve HTTPS with this PEM certificate")
    parser.add_argument("--ssl-keyfile", help="private key of --ssl-certfile")
    add_params_args(parser, "console")
    add_session_args(parser)
    args = parser.parse_args(argv)
    config = params_from_args(
        args, "console", ConsoleConfig, {"port": args.port, "host": args.host}
    )
    setup_logging("console")
    options = SessionOptions.from_args(args)
    require_login = args.login or session_has_user(options)
    with open_session(options) as session:
        hub = ConsoleHub(session, options, require_login=require_login, config=config)
        try:
            app = create_app(hub)
            server = uvicorn.Server(
                uvicorn.Config(
                    app,
                    host=config.host,
                    port=config.port,
                    log_level="warning",
                    ssl_certfile=args.ssl_certfile,
                    ssl_keyfile=args.ssl_keyfile,
                )
            )

            def on_signal(_signum: int, _frame: Any) -> None:
                server.should_exit = True

            # Our handlers under uvicorn's: it restores them and re-raises the signal it
            # caught after its graceful shutdown, which then ends here instead of killing
            # the process before the hub and the Zenoh session are closed.
            signal.signal(signal.SIGINT, on_signal)
            signal.signal(signal.SIGTERM, on_signal)
            scheme = "https" if args.ssl_certfile else "http"
            print(
                f"amber console: {scheme}://{config.host}:{config.port}/ "
                f"({'operator login required' if require_login else 'no login'})",
                flush=True,
            )
            server.run()
        finally:
            hub.close()
    return 0
