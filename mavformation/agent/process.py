"""`mavformation agent`: one vehicle's agent (MAVLink to its vehicle, Zenoh to the others).

Its options become its mission (mavformation/agent/mission.py: connect, neighbours, takeoff, t = 0,
offboard, fly, hand back) on its adapters; it runs as an agent host with one slot.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from typing import TextIO

import zenoh

from mavformation.adapters.mavlink.link import MavlinkVehicleLink
from mavformation.adapters.zenoh.bus import ZenohNeighbourBus
from mavformation.agent.control import AgentConfig, FormationAgent
from mavformation.agent.mission import Mission
from mavformation.agent.mission_protocol import MissionClock
from mavformation.agent.options import AgentOptions, link_config, mission_config
from mavformation.core.leg_reference import agent_reference


def build_mission(
    o: AgentOptions, on_state: Callable[[], None], retry_connect: bool = False
) -> Mission:
    """The agent's mission on its MAVLink link (binds the API port: LinkError if it cannot)."""
    sc, v = o.scenario, o.vehicle_id
    vspec = next(x for x in sc.vehicles if x.vehicle_id == v)
    reference = agent_reference(sc.formation, sc.legs, v)
    agent = FormationAgent(AgentConfig(v, sc.controller, vspec.collision), reference)
    link = MavlinkVehicleLink(link_config(o), on_state=on_state)
    return Mission(mission_config(o, retry_connect), agent, link)


def open_bus(
    o: AgentOptions,
    clock: MissionClock,
    on_change: Callable[[], None],  # fmt: skip
    session: zenoh.Session | None = None,
    on_publish: Callable[[str, bytes], None] | None = None,
    subscribe_states: bool = True,
) -> ZenohNeighbourBus:
    """The agent's bus: its own session (``o.zenoh``), or ``session`` shared (without a state
    subscriber of its own when the host fans its samples out: agent/host.py)."""
    return ZenohNeighbourBus(
        o.vehicle_id, o.swarm, o.zenoh, clock, faults=o.zenoh_faults, fault_seed=o.fault_seed,
        session=session, on_change=on_change, on_publish=on_publish, keep_steps=o.lockstep,
        subscribe_states=subscribe_states,
    )  # fmt: skip


_OUTPUT_LOCK = threading.Lock()


def write_line(stream: TextIO, line: str) -> None:
    """One line in one write (a host's agents share the stream); dropped once no one reads."""
    with _OUTPUT_LOCK:
        try:
            stream.write(line + "\n")
            stream.flush()
        except BrokenPipeError:  # further lines (and the flush at exit) go to /dev/null
            os.dup2(os.open(os.devnull, os.O_WRONLY), stream.fileno())


def run_agent(opts: AgentOptions) -> int:
    """One agent: a host with one slot; its bus opens its own session, one handshake try."""
    from mavformation.agent.host import run_host
    from mavformation.agent.options import HostOptions

    return run_host(HostOptions((opts,), shared_session=False, retry_connect=False,
                                exit_with_parent=opts.exit_with_parent))  # fmt: skip


def instance_port(vehicle_index: int, base: int = 14540) -> int:
    """PX4's multi-vehicle SITL layout: instance i's API stream goes to base + i."""
    if not 0 <= vehicle_index <= 65535 - base:
        raise ValueError(f"instance {vehicle_index} gives no valid port from base {base}")
    return base + vehicle_index


__all__ = ["AgentOptions", "build_mission", "instance_port", "link_config", "mission_config",
           "open_bus", "run_agent", "write_line"]  # fmt: skip
