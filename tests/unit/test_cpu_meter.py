"""The CPU meter: CPU seconds of real processes against a sim clock."""

from __future__ import annotations

import os
import subprocess
import sys

from amber.cpu_meter import CpuMeter, process_cpu_s

SPIN = "import sys, time\nend = time.process_time() + 0.6\nwhile time.process_time() < end: pass\nprint('done', flush=True)\nsys.stdin.read()"
"""Spins 0.6 CPU s, says so, then idles (alive) until its stdin closes."""

IDLE = "import sys; print('done', flush=True); sys.stdin.read()"


def test_a_busy_process_is_charged_its_cpu_and_an_idle_one_almost_none() -> None:
    procs = {
        name: subprocess.Popen(
            [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE
        )
        for name, code in (("busy", SPIN), ("idle", IDLE))
    }
    sim = [0.0]
    meter = CpuMeter(lambda: {n: p.pid for n, p in procs.items()}, lambda: sim[0])
    try:
        meter.start()
        first = meter.samples[0].cpu_s
        for proc in procs.values():
            assert proc.stdout is not None
            assert proc.stdout.readline().strip() == b"done"
        sim[0] = 3.0
        meter.stop()
    finally:
        for proc in procs.values():
            proc.kill()
            proc.wait(5)
    report = meter.report()
    # 0.6 CPU s spun in all, of which what was not spent at the first sample is the run's.
    assert report["cpu_s"]["busy"] >= 0.6 - first["busy"] - 0.05
    assert report["cpu_s"]["busy"] > report["cpu_s"]["idle"] + 0.3
    assert report["sim_s"] == 3.0
    assert report["cpu_s_per_sim_s"]["busy"] == report["cpu_s"]["busy"] / 3.0
    assert report["real_time_factor_achieved"] == 3.0 / report["wall_s"]
    assert [s["sim_s"] for s in report["timeline"]] == [0.0, 3.0]


def test_a_process_that_is_gone_reads_zero() -> None:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait(5)
    assert process_cpu_s(proc.pid) == 0.0
    assert process_cpu_s(os.getpid()) > 0.0
