"""`mavformation agent`: one vehicle's agent (MAVLink to its vehicle, Zenoh to the others).

Its options become its mission (mavformation/mission.py: connect, neighbours, takeoff, t = 0,
offboard, fly, hand back) on its adapters; it runs as an agent host with one slot.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, TextIO

import zenoh

from mavformation.adapters.mavlink_config import MavlinkLinkConfig
from mavformation.adapters.mavlink_link import MavlinkVehicleLink
from mavformation.adapters.zenoh_bus import ZenohNeighbourBus, ZenohSessionConfig
from mavformation.agent import AgentConfig, FormationAgent
from mavformation.config_schema import Scenario
from mavformation.core.formation import VirtualStructure
from mavformation.faults import FaultSpec
from mavformation.mission import Mission
from mavformation.mission_protocol import MissionClock, MissionConfig, hover_setpoint


@dataclass(frozen=True)
class AgentOptions:
    scenario: Scenario
    vehicle_id: int
    api_port: int  # our UDP port: the vehicle's API stream arrives here (PX4: 14540 + instance)
    zenoh: ZenohSessionConfig
    swarm: str = "default"
    lockstep: bool = False
    mission_start_s: float = 0.0  # vehicle time of the mission's t = 0 (lockstep: 0)
    out_dir: Path | None = None
    end_action: Literal["hold", "land"] = "hold"
    step_timeout_s: float = 2.0  # lockstep: longest wait for a neighbour's state of a step
    neighbour_wait_s: float = 30.0  # longest wait for the rule neighbours to appear
    connect_timeout_s: float = 20.0
    status_period_s: float = 1.0  # JSON status lines on stdout
    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    hover_thrust_norm: float | None = None  # override for autopilots without a hover parameter
    exit_with_parent: bool = False  # stop (hand back, flush) if the launching process dies
    zenoh_faults: FaultSpec | None = None  # injected on the bus's receive path (tests, drills)
    fault_seed: int | None = None
    signing_key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing (32 bytes)
    connect_url: str | None = None  # the link as a URL (docs/connections.md) instead of api_port
    view_url: str | None = None  # stream this agent's steps to a rerun viewer (docs/view.md)
    view_recording_id: str = "mavformation"  # the swarm's agents share one recording


def mission_config(o: AgentOptions, retry_connect: bool = False) -> MissionConfig:
    sc, c = o.scenario, o.scenario.controller
    v = next(v for v in sc.vehicles if v.vehicle_id == o.vehicle_id)
    return MissionConfig(
        vehicle_id=o.vehicle_id,
        rule_ids=tuple(sorted({r.neighbour_id for r in v.collision if r.enabled})),
        start_enu_m=v.start_enu_m,
        duration_s=sc.duration_s,
        ts_s=c.ts_s,
        hover=hover_setpoint(c.mass_kg, c.g_m_s2, c.heading_enu_rad),
        lockstep=o.lockstep,
        ground_start=sc.start == "ground",
        takeoff_alt_amsl_m=sc.world.alt_m + float(v.start_enu_m[2]),
        mission_start_s=o.mission_start_s,
        end_action=o.end_action,
        step_timeout_s=o.step_timeout_s,
        neighbour_wait_s=o.neighbour_wait_s,
        connect_timeout_s=o.connect_timeout_s,
        retry_connect=retry_connect,
        status_period_s=o.status_period_s,
    )


def link_config(o: AgentOptions) -> MavlinkLinkConfig:
    sc = o.scenario
    return MavlinkLinkConfig(
        mass_kg=sc.controller.mass_kg,
        g_m_s2=sc.controller.g_m_s2,
        world_ref=sc.world,
        listen_port=o.api_port,
        url=o.connect_url,
        vehicle_sysid=o.vehicle_id,
        autopilot=o.autopilot,
        hover_thrust_norm=o.hover_thrust_norm,
        signing_key=o.signing_key,
        # Commands are retried: under 10 % loss each way a try fails ~19 % of the time.
        command_retries=5,
    )


def build_mission(
    o: AgentOptions, on_state: Callable[[], None], retry_connect: bool = False
) -> Mission:
    """The agent's mission on its MAVLink link (binds the API port: LinkError if it cannot)."""
    sc, v = o.scenario, o.vehicle_id
    vspec = next(x for x in sc.vehicles if x.vehicle_id == v)
    agent = FormationAgent(
        AgentConfig(v, sc.controller, vspec.collision), VirtualStructure(sc.formation)
    )
    link = MavlinkVehicleLink(link_config(o), on_state=on_state)
    return Mission(mission_config(o, retry_connect), agent, link)


def open_bus(
    o: AgentOptions,
    clock: MissionClock,
    on_change: Callable[[], None],  # fmt: skip
    session: zenoh.Session | None = None,
    on_publish: Callable[[str, bytes], None] | None = None,
) -> ZenohNeighbourBus:
    """The agent's bus: its own session (``o.zenoh``), or ``session`` shared."""
    return ZenohNeighbourBus(
        o.vehicle_id, o.swarm, o.zenoh, clock, faults=o.zenoh_faults, fault_seed=o.fault_seed,
        session=session, on_change=on_change, on_publish=on_publish,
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
    from mavformation.agent_host import HostOptions, run_host

    return run_host(HostOptions((opts,), shared_session=False, retry_connect=False,
                                exit_with_parent=opts.exit_with_parent))  # fmt: skip


def instance_port(vehicle_index: int, base: int = 14540) -> int:
    """PX4's multi-vehicle SITL layout: instance i's API stream goes to base + i."""
    if not 0 <= vehicle_index <= 65535 - base:
        raise ValueError(f"instance {vehicle_index} gives no valid port from base {base}")
    return base + vehicle_index


__all__ = ["AgentOptions", "build_mission", "instance_port", "link_config", "mission_config",
           "open_bus", "run_agent", "write_line"]  # fmt: skip
