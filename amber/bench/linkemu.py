"""A two-port Ethernet link emulator on TAP devices: delay, jitter and loss per frame.

Used by the network phase of ``amber bench reliability`` where the kernel has no
``sch_netem`` (``tc qdisc add … netem`` fails with "Specified qdisc kind is unknown"):
one TAP device per side (the bench moves one of them into the operator's network
namespace), and this process, in the root namespace, forwards every Ethernet frame
from one TAP to the other. Per frame and direction, with netem's semantics for
``delay D J loss P`` (see ``tc-netem(8)``):

* lost with probability ``loss`` (independent draws, netem's default "random" loss):
  the frame is never delivered, so TCP really retransmits;
* otherwise delivered after ``delay ± jitter``, uniform in ``[delay - jitter,
  delay + jitter]`` (netem's jitter without a distribution table is uniform). Like
  netem with jitter, frames may be reordered.

The draws come from a seeded generator per direction, so a run's schedule is
reproducible. The achieved delay is the schedule plus this process's own latency
(select wake-up, a busy machine): the bench measures the round trip across the link
rather than trusting the schedule.

Run: ``python -m amber.bench.linkemu --tap A --tap B [--delay-ms 50 --jitter-ms 10
--loss 0.02 --seed 7 --stats-file F]``. It creates both TAPs (they vanish when it
exits), prints ``ready`` on stdout once they exist, and on SIGTERM writes its counters
(frames forwarded, dropped, write errors per direction) to ``--stats-file`` as JSON.
"""

from __future__ import annotations

import argparse
import fcntl
import heapq
import json
import math
import os
import random
import select
import signal
import socket
import struct
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

#: ``linux/if_tun.h``: the ioctl that attaches a /dev/net/tun fd to an interface.
TUNSETIFF = 0x400454CA
#: ``linux/if_tun.h``: a TAP (Ethernet frames) without the 4-byte packet-info header.
IFF_TAP = 0x0002
IFF_NO_PI = 0x1000
#: Largest frame read at once, bytes (a TAP frame is at most MTU + 14; 64 KiB covers GSO off).
MAX_FRAME = 65536
#: select() timeout when nothing is queued, s (only bounds how soon SIGTERM is noticed).
IDLE_WAIT_S = 0.5


@dataclass(frozen=True)
class LinkConfig:
    """The emulated link, applied to each direction alike.

    Attributes:
        delay_s: Mean one-way delay, s.
        jitter_s: Half-width of the uniform spread around ``delay_s``, s.
        loss: Probability that a frame is dropped (0–1).
        seed: Seed of the per-direction generators.
    """

    delay_s: float = 0.050
    jitter_s: float = 0.010
    loss: float = 0.02
    seed: int = 7


@dataclass
class DirectionStats:
    """Counters of one direction."""

    frames_in: int = 0
    dropped: int = 0
    delivered: int = 0
    write_errors: int = 0
    scheduled_delay_s_sum: float = 0.0


@dataclass
class LinkStats:
    """Counters of both directions (``a_to_b``: frames read on the first TAP)."""

    a_to_b: DirectionStats = field(default_factory=DirectionStats)
    b_to_a: DirectionStats = field(default_factory=DirectionStats)


class Schedule:
    """The seeded drop/delay decisions of one direction (pure: no devices)."""

    def __init__(self, config: LinkConfig, direction: int) -> None:
        self.config = config
        self._rng = random.Random(config.seed * 2 + direction)

    def delay(self) -> float | None:
        """The next frame's one-way delay, s, or None if it is lost."""
        lost = self._rng.random() < self.config.loss
        jitter = self._rng.uniform(-self.config.jitter_s, self.config.jitter_s)
        return None if lost else max(0.0, self.config.delay_s + jitter)


def open_tap(name: str) -> int:
    """Create (or attach to) TAP ``name`` in this namespace; a non-blocking fd."""
    fd = os.open("/dev/net/tun", os.O_RDWR)
    try:
        fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TAP | IFF_NO_PI))
    except OSError:
        os.close(fd)
        raise
    os.set_blocking(fd, False)
    return fd


def relay(fds: tuple[int, int], config: LinkConfig, stop_fd: int, stats: LinkStats) -> None:
    """Forward frames between the two TAP fds until ``stop_fd`` becomes readable."""
    schedules = (Schedule(config, 0), Schedule(config, 1))
    per_direction = (stats.a_to_b, stats.b_to_a)
    queue: list[tuple[float, int, int, bytes]] = []  # (due, seq, output fd, frame)
    seq = 0
    while True:
        now = time.monotonic()
        timeout = max(0.0, queue[0][0] - now) if queue else IDLE_WAIT_S
        readable, _, _ = select.select([fds[0], fds[1], stop_fd], [], [], timeout)
        if stop_fd in readable:
            return
        now = time.monotonic()
        for side in (0, 1):
            if fds[side] not in readable:
                continue
            counters = per_direction[side]
            while True:
                try:
                    frame = os.read(fds[side], MAX_FRAME)
                except BlockingIOError:
                    break
                except OSError:  # the interface went away or down
                    break
                counters.frames_in += 1
                delay = schedules[side].delay()
                if delay is None:
                    counters.dropped += 1
                    continue
                counters.scheduled_delay_s_sum += delay
                heapq.heappush(queue, (now + delay, seq, side, frame))
                seq += 1
        now = time.monotonic()
        while queue and queue[0][0] <= now:
            _, _, side, frame = heapq.heappop(queue)
            counters = per_direction[side]
            try:
                os.write(fds[1 - side], frame)
                counters.delivered += 1
            except OSError:  # the far end is down (a link cut): the frame is lost
                counters.write_errors += 1


def connect_times(host: str, port: int, count: int, timeout_s: float = 5.0) -> list[float]:
    """``count`` TCP connects to ``host:port``: each one's time, s (SYN to SYN-ACK: one
    round trip of the link; a lost SYN shows as a retransmission, a failure as inf)."""
    times = []
    for _ in range(count):
        began = time.monotonic()
        try:
            with socket.create_connection((host, port), timeout=timeout_s):
                times.append(time.monotonic() - began)
        except OSError:
            times.append(math.inf)
    return times


def main(argv: Sequence[str] | None = None) -> int:
    """Create the TAPs, say ``ready``, relay until SIGTERM, write the counters (or, with
    ``--probe HOST:PORT``, print the connect times across a link as JSON)."""
    parser = argparse.ArgumentParser(prog="python -m amber.bench.linkemu", description=__doc__)
    parser.add_argument("--tap", action="append", default=[], help="TAP name (twice)")
    parser.add_argument("--probe", help="HOST:PORT: time TCP connects instead of relaying")
    parser.add_argument("--count", type=int, default=20, help="connects of --probe")
    parser.add_argument("--delay-ms", type=float, default=50.0, help="mean one-way delay, ms")
    parser.add_argument("--jitter-ms", type=float, default=10.0, help="± uniform jitter, ms")
    parser.add_argument("--loss", type=float, default=0.02, help="frame loss probability")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--stats-file", type=Path, help="counters as JSON on exit")
    args = parser.parse_args(list(argv) if argv is not None else None)
    if args.probe:
        host, port = args.probe.rsplit(":", 1)
        print(
            json.dumps(
                [
                    t if math.isfinite(t) else None
                    for t in connect_times(host, int(port), args.count)
                ]
            )
        )
        return 0
    if len(args.tap) != 2:
        parser.error("give exactly two --tap names")
    if not 0.0 <= args.loss <= 1.0 or args.delay_ms < 0 or args.jitter_ms < 0:
        parser.error("delay and jitter must be >= 0 and loss within 0..1")
    config = LinkConfig(args.delay_ms / 1000.0, args.jitter_ms / 1000.0, args.loss, args.seed)
    stop_r, stop_w = os.pipe()
    signal.signal(signal.SIGTERM, lambda *_: os.write(stop_w, b"x"))
    signal.signal(signal.SIGINT, lambda *_: os.write(stop_w, b"x"))
    fds = (open_tap(args.tap[0]), open_tap(args.tap[1]))
    print("ready", flush=True)
    stats = LinkStats()
    relay(fds, config, stop_r, stats)
    if args.stats_file is not None:
        args.stats_file.write_text(json.dumps({"config": asdict(config), **asdict(stats)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
