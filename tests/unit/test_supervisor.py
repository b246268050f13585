"""Supervisor: dependency order, restart with backoff, crash-loop report, clean stop."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from amber.common.world import Obstacle, Room, World  # noqa: F401
from amber.processes import LaunchContext, ProcessSpec
from amber.supervisor import Supervisor, SupervisorOptions


class ScriptSupervisor(Supervisor):
    """Runs small Python scripts instead of services."""

    def __init__(self, scripts: dict[str, str], **kwargs: object) -> None:
        self.scripts = scripts
        super().__init__(**kwargs)  # type: ignore[arg-type]

    def command(self, spec: ProcessSpec) -> list[str]:
        return [sys.executable, "-c", self.scripts[spec.name]]


def context() -> LaunchContext:
    world = World(name="w", room=Room(outline=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0))))
    return LaunchContext(
        world=world,
        world_path=Path("w.toml"),
        map_path=Path("w.yaml"),
        real_time_factor=1.0,
        seed=0,
    )


def wait_until(predicate: object, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return
        time.sleep(0.05)
    raise AssertionError("condition not met")


def test_dependants_wait_crashes_restart_and_stop_is_clean(tmp_path: Path) -> None:
    alive: set[str] = set()
    specs = [
        ProcessSpec("a", lambda _: []),
        ProcessSpec("b", lambda _: [], needs=("a",)),
        ProcessSpec("crashy", lambda _: []),
    ]
    scripts = {
        "a": "import time; time.sleep(600)",
        "b": "import time; time.sleep(600)",
        "crashy": "raise SystemExit(3)",
    }
    options = SupervisorOptions(
        log_dir=tmp_path, backoff_initial_s=0.05, backoff_max_s=0.2, crash_loop_restarts=3
    )
    sup = ScriptSupervisor(
        scripts, specs=specs, context=context(), options=options, is_alive=lambda n: n in alive
    )
    sup.poll()
    assert sup.processes["a"].popen is not None
    assert sup.processes["b"].popen is None, "b must wait for a to be alive"
    alive.add("a")
    sup.poll()
    assert sup.processes["b"].popen is not None

    def crash_looped() -> bool:
        sup.poll()
        return sup.processes["crashy"].crash_loop

    wait_until(crash_looped)
    assert sup.processes["crashy"].last_exit == 3 and sup.processes["crashy"].restarts >= 3
    pids = [p.popen.pid for p in sup.processes.values() if p.popen is not None]
    started = time.monotonic()
    sup.stop()
    assert time.monotonic() - started < options.stop_deadline_s
    assert all(p.popen is None for p in sup.processes.values())
    for pid in pids:
        assert (
            not Path(f"/proc/{pid}").exists()
            or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()
        )
    assert (tmp_path / "crashy.log").read_text().count("==== start") >= 3
