"""Every service stops cleanly on a SIGTERM, whichever of its threads the kernel hands it to.

A process-directed signal goes to any thread that does not block it; Zenoh's runtime
threads are most of a node's threads. The signal is aimed here at one of those (``tgkill``),
as the supervisor's ``killpg`` sometimes ends up doing: the node must still log its stop
and exit 0 well before the supervisor's SIGKILL deadline.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import Stack

SERVICE_ARGS = {
    "sim": ("--world", "worlds/default_room.toml", "--rtf", "4"),
    "localization": ("--map", "maps/default_room.yaml", "--initial-pose", "3", "2.5", "0"),
    "base_planner": ("--map", "maps/default_room.yaml"),
    "arm_planner": (),
    "scan_mission": ("--results-dir", "{log_dir}/results"),
}
#: Wall seconds a node may take to stop after SIGTERM (the supervisor SIGKILLs after 10).
STOP_WITHIN_S = 5.0


def _tgkill(pid: int, tid: int, signum: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.tgkill(pid, tid, signum) != 0:
        raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))


def _other_thread(pid: int) -> int:
    tids = sorted(int(t.name) for t in Path(f"/proc/{pid}/task").iterdir())
    others = [t for t in tids if t != pid]
    assert others, "the node has a single thread"
    return others[-1]


@pytest.mark.parametrize("service", sorted(SERVICE_ARGS))
def test_sigterm_on_a_runtime_thread_stops_the_node(stack: Stack, service: str) -> None:
    args = [a.format(log_dir=stack.log_dir) for a in SERVICE_ARGS[service]]
    proc = stack.start(service, *args)
    stack.wait_alive(service, timeout=90.0)
    _tgkill(proc.popen.pid, _other_thread(proc.popen.pid), signal.SIGTERM)
    started = time.monotonic()
    try:
        code = proc.popen.wait(STOP_WITHIN_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{service} ignored SIGTERM for {STOP_WITHIN_S} s:\n{proc.log()[-2000:]}")
    assert code == 0, proc.log()[-2000:]
    assert "signal 15: stopping" in proc.log()
    assert time.monotonic() - started < STOP_WITHIN_S
