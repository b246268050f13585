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


EXIT_SCRIPT = textwrap.dedent(
    """
    import sys
    import zenoh
    from amber.common.bus import QueryServer
    from amber.common.launcher import _exit_without_finalising
    from amber.common.messages.core import ErrorReply
    from amber.common.session import SessionOptions, open_session

    with open_session(SessionOptions(listen=["tcp/127.0.0.1:0"])) as session:
        servers = [
            QueryServer(session, f"test/stop/q{i}", None, lambda _: ErrorReply(code="x", message="y"))
            for i in range(8)
        ]
    # Right after the close, without joining the workers: the race at its widest.
    if sys.argv[1] == "service-exit":
        _exit_without_finalising(0)
    """
)


def test_a_service_process_exits_cleanly_with_its_workers_racing_the_exit() -> None:
    """Query workers returning from Zenoh's ``recv`` while the interpreter finalises abort
    the process ("FATAL: exception not rethrown", exit -6): ending like this script
    without the service exit aborted in 23 of 60 runs (2 of 15 in another). A service's exit skips
    finalisation, so none may abort."""
    for _ in range(15):
        done = subprocess.run(
            [sys.executable, "-c", EXIT_SCRIPT, "service-exit"],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert done.returncode == 0, done.stderr[-1000:]


def test_run_node_joins_its_query_workers() -> None:
    """``run_node`` returns only once its query workers have ended, even one that was
    still serving a request when the node stopped."""
    script = textwrap.dedent(
        """
        import threading, time
        from amber.common.bus import QueryServer
        from amber.common.messages.core import ErrorReply
        from amber.common.node import run_node

        serving = threading.Event()

        def slow(_):
            serving.set()
            time.sleep(0.5)  # a long request in progress when the node stops
            return ErrorReply(code="x", message="y")

        def body(ctx):
            ctx.server = QueryServer(ctx.session, "test/stop/slow", None, slow)
            threading.Thread(target=lambda: ctx.session.get("test/stop/slow"), daemon=True).start()
            serving.wait(10)

        code = run_node("stop_test", ["--listen", "tcp/127.0.0.1:0"], body)
        left = [t.name for t in threading.enumerate() if t.name.startswith("query:")]
        print(code, len(left), serving.is_set(), flush=True)
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=30
    )
    assert done.stdout.split() == ["0", "0", "True"], done.stderr[-1000:]
