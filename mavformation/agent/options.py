"""What an agent is started with (``AgentOptions``: the command line's options) and what they
become: its mission's configuration and its MAVLink link's."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from mavformation.adapters.mavlink.config import MavlinkLinkConfig
from mavformation.adapters.zenoh.config import ZenohSessionConfig
from mavformation.agent.mission_protocol import MissionConfig, hover_setpoint
from mavformation.launch.faults import FaultSpec
from mavformation.scenario.schema import Scenario


@dataclass(frozen=True)
class AgentOptions:
    scenario: Scenario
    vehicle_id: int
    api_port: int  # our UDP port: the vehicle's API stream arrives here (PX4: 14540 + instance)
    zenoh: ZenohSessionConfig
    swarm: str = "default"
    lockstep: bool = False
    mission_start_s: float | None = None  # vehicle time of t = 0; None: agreed over Zenoh
    start_from_stdin: bool = False  # t = 0 from the launcher, on stdin (launch/start.py)
    max_start_offset_m: float = 1.0  # refused farther than this from its start at t = 0
    clock_wait_s: float = 30.0  # longest wait for an agreed t = 0
    world_wait_s: float = 30.0  # world = "from_vehicle": longest wait for the derived world
    keep_heading: bool = True  # real time: the vehicle's heading unless the scenario sets one
    ignore_disturbances: bool = False  # fly a real autopilot without the scenario's disturbances
    out_dir: Path | None = None
    end_action: Literal["hold", "land"] = "hold"
    step_timeout_s: float = 2.0  # lockstep: longest wait for a neighbour's state of a step
    neighbour_wait_s: float = 30.0  # longest wait for the rule neighbours to appear
    connect_timeout_s: float = 20.0
    status_period_s: float = 1.0  # JSON status lines on stdout
    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    hover_thrust_norm: float | None = None  # override for autopilots without a hover parameter
    hover_learning: Literal["measure", "fly"] = "measure"  # ArduPilot (adapters/mavlink/hover.py)
    exit_with_parent: bool = False  # stop (hand back, flush) if the launching process dies
    zenoh_faults: FaultSpec | None = None  # injected on the bus's receive path (tests, drills)
    fault_seed: int | None = None
    signing_key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing (32 bytes)
    connect_url: str | None = None  # the link as a URL (docs/connections.md) instead of api_port
    view_url: str | None = None  # stream this agent's steps to a rerun viewer (docs/view.md)
    view_recording_id: str = "mavformation"  # the swarm's agents share one recording


def neighbour_hint(z: ZenohSessionConfig, swarm: str) -> str:
    """Why an agent on these Zenoh settings may find nobody, and what to pass instead."""
    if z.config_file is not None:
        return (f"check the endpoints of {z.config_file} and that every agent runs with "
                f"--swarm {swarm}")  # fmt: skip
    if z.mode == "peer" and not z.listen and not z.connect:
        return (
            "this agent is a Zenoh peer with no endpoint, and multicast scouting is off "
            "(docs/zenoh.md), so it can reach no one: give one agent --zenoh-listen "
            "tcp/127.0.0.1:7447 and the others --zenoh-connect tcp/127.0.0.1:7447 (or run a "
            "router and pass --zenoh-mode client --zenoh-connect tcp/HOST:7447)"
        )
    return (
        f"this agent listens on {list(z.listen)} and connects to {list(z.connect)} in swarm "
        f"{swarm!r}: the neighbours' agents must run with --swarm {swarm} and reach it (a peer "
        "that only listens is found only by those that connect to it)"
    )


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
        mission_start_s=o.mission_start_s,
        start_from_launcher=o.start_from_stdin,
        group_ids=tuple(sorted(x.vehicle_id for x in sc.vehicles)),
        world_from_vehicle=sc.world.from_vehicle,
        world_wait_s=o.world_wait_s,
        world_lla=None
        if sc.world.from_vehicle is not None
        else (sc.world.lat_deg, sc.world.lon_deg, sc.world.alt_m),
        clock_wait_s=o.clock_wait_s,
        max_start_offset_m=o.max_start_offset_m,
        neighbour_hint=neighbour_hint(o.zenoh, o.swarm),
        disturbances=tuple(
            f"{d.kind} {list(d.force_enu_n)} N from t = {d.start_s:g} s (vehicle {d.vehicle_id})"
            for d in sc.disturbances
            if d.vehicle_id == o.vehicle_id
        ),
        ignore_disturbances=o.ignore_disturbances,
        keep_heading=o.keep_heading and not o.lockstep and c.heading_enu_rad == 0.0,
        mass_kg=c.mass_kg,
        g_m_s2=c.g_m_s2,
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
        world_ref=None if sc.world.from_vehicle is not None else sc.world,
        world_from_vehicle=sc.world.from_vehicle is not None,
        listen_port=o.api_port,
        url=o.connect_url,
        vehicle_sysid=o.vehicle_id,
        autopilot=o.autopilot,
        hover_thrust_norm=o.hover_thrust_norm,
        learn_hover=o.hover_learning,
        signing_key=o.signing_key,
        # Commands are retried: under 10 % loss each way a try fails ~19 % of the time.
        command_retries=5,
    )


@dataclass(frozen=True)
class HostOptions:
    agents: tuple[AgentOptions, ...]
    shared_session: bool = True  # one Zenoh session for all (agents[0].zenoh), else one each
    drive: Literal["loop", "threads"] = "loop"
    exit_with_parent: bool = False
    retry_connect: bool = True  # a host's handshakes, all at once, can time out on a loaded machine
