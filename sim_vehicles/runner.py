"""The event loop hosting many vehicles in one thread: one selector over all their sockets.

Real time: every vehicle advances one control step per wall tick (``step_s``); ticks missed by
more than ``MAX_LAG_STEPS`` are dropped and counted (``overruns``). Lockstep: vehicles advance
only from their own input (see docs/lockstep.md); the loop sleeps until the next deadline.
"""

from __future__ import annotations

import selectors
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from sim_vehicles.mavlink.endpoint import MavLink
from sim_vehicles.physics.fleet import MIN_BATCH, step_many
from sim_vehicles.vehicle import SimVehicle

MAX_LAG_STEPS = 5
MAX_SLEEP_S = 0.1


@dataclass
class RunStats:
    """Loop statistics for benchmarks and the exit summary."""

    ticks: int = 0
    overruns: int = 0
    cpu_s: float = 0.0
    wall_s: float = 0.0


class Runner:
    """Run ``vehicles`` until ``stop()`` or ``duration_s`` of wall time."""

    def __init__(
        self,
        vehicles: list[SimVehicle],
        lockstep: bool,
        step_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.vehicles = vehicles
        self.lockstep = lockstep
        self.step_s = step_s
        self.clock = clock
        self.stats = RunStats()
        self._stop = threading.Event()
        self._sel = selectors.DefaultSelector()
        self._fds: dict[int, tuple[int, ...]] = {}  # id(link) -> its registered descriptors
        for v in vehicles:
            for link in v.links:
                self._register(v, link)

    def _register(self, v: SimVehicle, link: MavLink) -> None:
        """Select on the descriptors ``link`` reads from now (a TCP server's change)."""
        fds = link.link.fds()
        old = self._fds.get(id(link), ())
        if fds == old:
            return
        for fd in old:
            if fd not in fds:
                self._sel.unregister(fd)
        for fd in fds:
            if fd not in old:
                self._sel.register(fd, selectors.EVENT_READ, (v, link))
        self._fds[id(link)] = fds

    def advance_all(self) -> None:
        """Every vehicle's control step. From MIN_BATCH vehicles on: every autopilot, then every
        airframe at once (fleet.step_many: the vehicles of one airframe on arrays, bitwise as
        one by one), then every vehicle's telemetry; fewer: each vehicle's advance in turn."""
        if len(self.vehicles) < MIN_BATCH:
            for v in self.vehicles:
                v.advance()
            return
        inputs = [v.step_inputs() for v in self.vehicles]
        dts = {dt for _, dt, _ in inputs}
        if len(dts) == 1:
            airframes = [v.airframe for v in self.vehicles]
            step_many(airframes, [c for c, _, _ in inputs], dts.pop(), [f for _, _, f in inputs])
        else:
            for v, (cmd, dt, f) in zip(self.vehicles, inputs, strict=True):
                v.airframe.step(cmd, dt, f)
        for v in self.vehicles:
            v.step_done()

    def stop(self) -> None:
        """Ask the loop to return (thread-safe; effective within MAX_SLEEP_S)."""
        self._stop.set()

    def wait_stop(self, timeout_s: float) -> bool:
        """Block until ``stop()`` was asked, at most ``timeout_s``; whether it was."""
        return self._stop.wait(timeout_s)

    def run(self, duration_s: float | None = None) -> RunStats:
        t0 = self.clock()
        cpu0 = time.process_time()
        end = t0 + duration_s if duration_s is not None else float("inf")
        next_tick = t0 + self.step_s
        load_t, load_cpu = t0, cpu0
        try:
            while not self._stop.is_set():
                now = self.clock()
                if now >= end:
                    break
                ticked = False
                if not self.lockstep and now >= next_tick:
                    self.advance_all()
                    self.stats.ticks += 1
                    ticked = True
                    next_tick += self.step_s
                    after = self.clock()  # a tick may outlast its step on a loaded machine
                    if after - next_tick > MAX_LAG_STEPS * self.step_s:
                        self.stats.overruns += 1
                        next_tick = after + self.step_s
                deadline = min(v.poll(now) for v in self.vehicles)
                if not self.lockstep:
                    deadline = min(deadline, next_tick)
                # Input is read between every two ticks, even when catching up (timeout 0): a
                # loop that only ticks while behind would starve the setpoints in vehicle time.
                timeout = 0.0 if ticked else max(0.0, min(deadline - self.clock(), MAX_SLEEP_S))
                for key, _ in self._sel.select(timeout):
                    vehicle, link = key.data
                    assert isinstance(link, MavLink)
                    vehicle.on_readable(link, self.clock())
                    self._register(vehicle, link)
                if now - load_t >= 1.0:
                    cpu = time.process_time()
                    permille = round(1000 * (cpu - load_cpu) / (now - load_t))
                    for v in self.vehicles:
                        v.load_permille = min(1000, permille)
                    load_t, load_cpu = now, cpu
        finally:
            self.stats.cpu_s = time.process_time() - cpu0
            self.stats.wall_s = self.clock() - t0
        return self.stats

    def close(self) -> None:
        """Close every vehicle's sockets and logs."""
        self._sel.close()
        for v in self.vehicles:
            v.close()
