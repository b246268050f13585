"""A SIGTERM delivered to a non-main thread still stops a node (:func:`wait_for_stop`).

The process-directed SIGTERM of ``kill``/the supervisor lands on whichever thread the
kernel picks; ``signal.pthread_kill`` aims it at a helper thread deterministically.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import signal, sys, threading
    from amber.common.node import wait_for_stop

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    ready = threading.Event()

    def helper():
        ready.set()
        threading.Event().wait(30)

    worker = threading.Thread(target=helper, daemon=True)
    worker.start()
    ready.wait()
    threading.Timer(0.3, signal.pthread_kill, (worker.ident, signal.SIGTERM)).start()
    if sys.argv[1] == "untimed":
        stop.wait()
    else:
        wait_for_stop(stop)
    print("stopped", flush=True)
    """
)


def _run(mode: str, timeout: float) -> subprocess.CompletedProcess[str] | None:
    try:
        return subprocess.run(
            [sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return None


def test_wait_for_stop_sees_a_sigterm_taken_by_another_thread() -> None:
    done = _run("timed", timeout=10.0)
    assert done is not None and done.returncode == 0, done
    assert "stopped" in done.stdout


def test_untimed_wait_misses_it() -> None:
    """The control: the bug the helper fixes (an untimed wait never runs the handler)."""
    assert _run("untimed", timeout=3.0) is None
