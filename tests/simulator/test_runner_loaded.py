"""The real-time loop keeps reading input when its ticks outlast their step (a loaded machine).

Regression: the loop used to tick back to back while behind and read its sockets only when it
was on time. With ten vehicles and their agents on two cores a tick can take longer than 20 ms;
the vehicles then read no setpoint for seconds of wall time while their clocks ran on, and every
one failed safe ("offboard setpoints lost") at the mission start (found by the 10-vehicle soak).
"""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

from mavlink_common.links import UdpLink
from sim_vehicles.mavlink.endpoint import Counters, MavLink
from sim_vehicles.runner import Runner

STEP_S = 0.02
TICK_WALL_S = 0.045  # each tick outlasts its step (20 ms) by more than a step


class SlowVehicle:
    """A stand-in SimVehicle whose ticks are slow; it counts the input it reads."""

    def __init__(self, link: MavLink) -> None:
        self.links = [link]
        self.ticks = 0
        self.reads: list[float] = []

    def advance(self) -> None:
        self.ticks += 1
        time.sleep(TICK_WALL_S)

    def poll(self, wall_now_s: float) -> float:
        return wall_now_s + 1.0

    def on_readable(self, link: MavLink, wall_now_s: float) -> None:
        self.reads.append(time.monotonic())  # one read of everything queued
        link.link.read()

    def close(self) -> None:
        for link in self.links:
            link.close()


def test_input_is_read_between_ticks_when_ticks_run_late() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    link = MavLink("api", 1, 1, ("127.0.0.1", 0), probe.getsockname(), Counters())
    v: Any = SlowVehicle(link)
    runner = Runner([v], lockstep=False, step_s=STEP_S)
    assert isinstance(link.link, UdpLink)
    target = link.link.local
    try:
        stop = threading.Event()

        def send() -> None:  # a setpoint stream at 50 Hz
            while not stop.wait(STEP_S):
                probe.sendto(b"x", target)

        th = threading.Thread(target=send, daemon=True)
        th.start()
        stats = runner.run(1.5)
        stop.set()
        th.join(timeout=2)
    finally:
        runner.close()
        probe.close()
    gaps = [b - a for a, b in zip(v.reads, v.reads[1:], strict=False)]
    print(f"ticks {v.ticks}, overruns {stats.overruns}, reads {len(v.reads)}, "
          f"largest gap between reads {max(gaps, default=float('nan')):.3f} s")  # fmt: skip
    assert v.ticks >= 20  # it kept ticking (slower than real time: late ticks are dropped)
    assert len(v.reads) >= 20  # and it read the stream all along
    assert max(gaps) <= 4 * TICK_WALL_S  # never a long silence: a read between every two ticks
