"""The ``amber`` console script, as installed with ``amber-common``.

``amber service NAME [flags]`` runs one installed service in the foreground; it needs only
``amber-common`` and that service's distribution, so a host can install just what it runs
(``pip install ./common ./services/localization``). Every other sub-command (``demo``,
``up``, ``mission``, ``bench``, ...) belongs to the tools layer (``amber-wall-scan``,
the repository root) and is handed to :func:`amber.cli.main` when it is installed.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import logging
import os
import pkgutil
import sys
from collections.abc import Sequence


def installed_services() -> list[str]:
    """Names of the services whose ``node`` module is importable here, sorted."""
    try:
        # Looked up by name: common sits below the services and never imports one.
        services_namespace = importlib.import_module("amber.services")
    except ModuleNotFoundError:
        return []
    names = []
    for info in pkgutil.iter_modules(services_namespace.__path__):
        if info.ispkg and importlib.util.find_spec(f"amber.services.{info.name}.node"):
            names.append(info.name)
    return sorted(names)


def run_service(argv: Sequence[str]) -> int:
    """``amber service NAME [flags]``: run one service's node in the foreground."""
    if not argv or argv[0] in ("-h", "--help"):
        names = ", ".join(installed_services()) or "(none installed)"
        print(f"usage: amber service NAME [options]\ninstalled services: {names}")
        return 0 if argv else 2
    name, rest = argv[0], list(argv[1:])
    try:
        module = importlib.import_module(f"amber.services.{name}.node")
    except ModuleNotFoundError as exc:
        if exc.name and f"amber.services.{name}".startswith(exc.name):
            installed = ", ".join(installed_services()) or "none"
            print(
                f"amber: service {name!r} is not installed here (installed: {installed})",
                file=sys.stderr,
            )
            return 2
        raise
    code = int(module.main(rest))
    _exit_without_finalising(code)
    return code  # not reached


def _exit_without_finalising(code: int) -> None:
    """End a service process once its node has stopped, without interpreter finalisation.

    The node has closed its Zenoh session and joined its own workers by now, and every
    store commits as it goes (nothing waits for exit to be written). What finalisation
    would still do is end daemon threads, and Zenoh's runtime threads may call into Python
    (PyO3) as the session winds down: a thread that takes the GIL while Python finalises
    is ended by ``pthread_exit`` inside PyO3's frames, where the forced unwind is caught
    and the process aborts ("FATAL: exception not rethrown", exit -6), in 2 of 40 clean
    stops of a bare node. Flush the logs and the standard streams, then leave.
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        # A closed stream or a broken pipe: nothing left to flush.
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(code)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``amber`` console script."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "service":
        return run_service(args[1:])
    if importlib.util.find_spec("amber.cli") is None:
        print(
            "usage: amber service NAME [options]\n"
            "Only `amber service` is available: this host has amber-common and services, but not "
            "the tools (amber-wall-scan: demo, up, mission, bench, ...).",
            file=sys.stderr,
        )
        return 0 if args and args[0] in ("-h", "--help") else 2
    cli = importlib.import_module("amber.cli")
    return int(cli.main(args))


if __name__ == "__main__":
    sys.exit(main())
