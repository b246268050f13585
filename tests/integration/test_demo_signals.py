"""``amber demo`` stops everything on SIGTERM, even when the signal comes twice.

The demo is started as a user would start it; once its mission runs, it gets two
SIGTERMs in a row (an impatient user, or a service manager repeating the signal). It
must exit within the stop deadline and leave no process of its stack behind: every
child inherits a marker in its environment, and ``/proc`` is scanned for it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

from conftest import ROOT

from amber.bench.reliability import processes_with_marker

#: The supervisor's stop deadline is 10 s per service (SIGKILL after it); with slack.
EXIT_DEADLINE_S = 45.0


def test_double_sigterm_stops_the_demo_and_leaves_nothing(tmp_path: Path) -> None:
    marker = uuid.uuid4().hex
    logs = tmp_path / "logs"
    # a file, not a pipe: a pipe nobody drains would block the demo's stop
    output = (tmp_path / "demo.err").open("w")
    demo = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "amber.cli",
            "demo",
            "--world",
            "worlds/default_room.toml",
            "--out",
            str(tmp_path / "results"),
            "--log-dir",
            str(logs),
        ],
        cwd=ROOT,
        env=dict(os.environ, AMBER_BENCH_MARKER=marker),
        stdout=subprocess.DEVNULL,
        stderr=output,
    )
    try:
        # wait until the mission is running: every service is then up
        deadline = time.monotonic() + 240.0
        while "running: station" not in (tmp_path / "demo.err").read_text(errors="replace"):
            assert demo.poll() is None, f"the demo ended early with {demo.returncode}"
            assert time.monotonic() < deadline, "the demo's mission did not start"
            time.sleep(0.5)  # poll interval for the demo's progress output
        assert len(processes_with_marker(marker)) >= 7  # the demo and its six services
        demo.send_signal(signal.SIGTERM)
        demo.send_signal(signal.SIGTERM)
        demo.wait(timeout=EXIT_DEADLINE_S)  # raises if it does not stop in time
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
        output.close()
    leftovers = processes_with_marker(marker)
    assert leftovers == [], leftovers
