"""The SIL swarm's t = 0: agreed once every agent is ready, handed to sim-vehicles and the agents.

Real time with sim-vehicles (not lockstep, not real autopilots), the launcher gives the mission
start instead of fixing it at boot:

1. sim-vehicles runs with ``--start-from-stdin``: the vehicles hold their start state (hovering in
   HOLD at the start; disturbances off) with no mission start.
2. Each agent runs with ``--start-from-stdin`` and prints its ready line
   (mavformation/launch/readiness.py) only once it awaits t = 0: vehicle reached, bus open, rule
   neighbours present, at its start position (a ground start: climbed there).
3. Once every agent (every vehicle of every host) has said so, the launcher writes
   ``{"start": {"lead_s": L}}`` on sim-vehicles' stdin. sim-vehicles takes t = 0 at the first
   control step L s ahead on its own clock and answers ``{"mission_start_s": T}``
   (sim_vehicles/cli_start.py).
4. The launcher writes that line on every agent's stdin. Each agent takes offboard
   START_LEAD_S before T, as with ``--mission-start-s T``, and records its first row at T.

So the start no longer depends on how long the agents took to boot, connect and find their
neighbours on a loaded machine: L only has to cover the hand-over of T (pipe writes) and the
offboard lead. An agent that ends before every agent is ready, the vehicles ending, Ctrl-C or no
readiness within the wait: no start is given, the launcher stops the swarm.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol, TypeVar

from mavformation.agent.mission_protocol import START_LEAD_S

# The lead from the start request to t = 0: the agent's offboard lead plus one second for T's
# hand-over (sim-vehicles -> launcher -> agents: two pipe writes and a wake-up each, milliseconds;
# a loaded machine delays each by scheduler slices, well under a second).
START_AFTER_READY_S = START_LEAD_S + 1.0
# How long every agent may take to be ready (connect 20 s + rule neighbours 30 s, with slack);
# an agent waits as long for the start once it is ready (its --clock-wait-s).
START_WAIT_S = 60.0
MISSION_START_KEY = "mission_start_s"


def start_request(lead_s: float) -> str:
    """The launcher's line to sim-vehicles' stdin."""
    if not (math.isfinite(lead_s) and lead_s >= 0.0):
        raise ValueError(f"start lead_s: must be finite and >= 0 s, got {lead_s!r}")
    return json.dumps({"start": {"lead_s": lead_s}})


def mission_start_line(t0_s: float) -> str:
    """sim-vehicles' answer, and the launcher's line to every agent's stdin."""
    return json.dumps({MISSION_START_KEY: t0_s})


def parse_mission_start(line: str) -> float | None:
    """T of a ``{"mission_start_s": T}`` line (finite, >= 0), or None for any other line."""
    s = line.strip()
    if not s.startswith("{"):
        return None
    try:
        msg: Any = json.loads(s)
    except json.JSONDecodeError:
        return None
    if not isinstance(msg, dict) or set(msg) != {MISSION_START_KEY}:
        return None
    t = msg[MISSION_START_KEY]
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
        return None
    return float(t)


class Starter(Protocol):
    """What ``give_start`` reads of the supervisor's children (launch/supervisor.py's Child)."""

    @property
    def name(self) -> str: ...
    @property
    def eof(self) -> bool: ...
    @property
    def is_ready(self) -> bool: ...
    @property
    def mission_start_s(self) -> float | None: ...


ANSWER_WAIT_S = 10.0  # sim-vehicles answers a start request at once (its reader thread)


S = TypeVar("S", bound=Starter)


def give_start(
    agents: Sequence[S],
    vehicles: S,
    send: Callable[[S, str], None],
    wait_for: Callable[[Callable[[], bool], float], bool],
    lead_s: float,
    timeout_s: float,
    interrupted: Callable[[], bool],
    clock: Callable[[], float] = time.monotonic,
    on_wait: Callable[[], None] = lambda: None,
) -> float | str:
    """Wait until every agent is ready, then start the vehicles and hand T to the agents.

    ``agents`` and ``vehicles`` are the supervisor's children (their records read under
    ``wait_for``'s lock), ``send(child, line)`` writes one line on a child's stdin. Returns T
    (the vehicles' clock), or why no start was given."""
    deadline = clock() + timeout_s

    def ready_or_over() -> bool:
        return (
            interrupted()
            or vehicles.eof
            or any(a.eof for a in agents)
            or all(a.is_ready for a in agents)
        )

    while not wait_for(ready_or_over, min(0.1, max(0.0, deadline - clock()))):
        on_wait()
        if clock() >= deadline:
            slow = ", ".join(a.name for a in agents if not a.is_ready)
            return f"{slow} not ready for t = 0 after {timeout_s:g} s (see their logs)"
    if interrupted():
        return "interrupted before t = 0"
    if vehicles.eof:
        return f"{vehicles.name} exited before t = 0 (see its log)"
    ended = [a.name for a in agents if a.eof]
    if ended:
        return f"{', '.join(ended)} ended before every agent was ready: no t = 0 given"
    send(vehicles, start_request(lead_s))
    answered = clock() + ANSWER_WAIT_S

    def started() -> bool:
        return vehicles.mission_start_s is not None or vehicles.eof or interrupted()

    while not wait_for(started, 0.1):
        if clock() >= answered:
            return f"{vehicles.name} did not answer the start request (see its log)"
    t0 = vehicles.mission_start_s
    if t0 is None:
        return "interrupted before t = 0" if interrupted() else f"{vehicles.name} exited"
    line = mission_start_line(t0)
    for a in agents:
        send(a, line)
    return float(t0)


__all__ = ["START_AFTER_READY_S", "START_WAIT_S", "give_start", "mission_start_line",
           "parse_mission_start", "start_request"]  # fmt: skip
