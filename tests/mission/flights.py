"""Missions on the fakes (mavformation/agent/fakes.py) through the agents' own driver, in simulated
time: the helpers of tests/mission."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mavformation.adapters.zenoh.config import ZenohSessionConfig
from mavformation.agent.control import AgentConfig, FormationAgent
from mavformation.agent.fakes import FakeVehicle, FakeWorld
from mavformation.agent.mission import Mission
from mavformation.agent.mission_driver import MissionDriver, Slot, spawn_inline
from mavformation.agent.mission_protocol import Phase
from mavformation.agent.options import AgentOptions, mission_config
from mavformation.agent.ports import MissionBus, NeighbourBusError, NeighbourState
from mavformation.core.formation import VirtualStructure
from mavformation.scenario.load import loads_scenario
from mavformation.scenario.schema import Scenario

DURATION_S = 0.4
TS_S = 0.02
STEPS = round(DURATION_S / TS_S) + 1  # t = 0 .. duration_s inclusive

# Fig 9(b)'s formation and rule (vehicle 2 keeps D = [0, 1.45, 0] from vehicle 1), no force.
SCENARIO = """
name = "mission_unit"
duration_s = 0.4
settle_time_s = 0.0
[formation.trajectory]
origin_enu_m = [0.0, 2.0, 2.0]
speed_m_s = 0.5
[[formation.slots]]
vehicle_id = 1
offset_m = [0.0, 0.0, 0.0]
[[formation.slots]]
vehicle_id = 2
offset_m = [-2.6, 1.5, 0.0]
[[formation.slots]]
vehicle_id = 3
offset_m = [-2.6, -1.5, 0.0]
[[vehicles]]
vehicle_id = 1
start_enu_m = [0.0, 2.0, 2.0]
[[vehicles]]
vehicle_id = 2
start_enu_m = [-2.6, 3.5, 2.0]
[[vehicles.collision]]
neighbour_id = 1
d_m = [0.0, 1.45, 0.0]
[[vehicles]]
vehicle_id = 3
start_enu_m = [-2.6, 0.5, 2.0]
"""


def scenario(*sets: str) -> Scenario:
    return loads_scenario(SCENARIO, "mission_unit.toml", sets)


@dataclass
class Agent:
    vid: int
    vehicle: FakeVehicle
    mission: Mission
    slot: Slot
    lines: list[tuple[str, str]] = field(default_factory=list)
    rc: int | None = None

    def said(self, stream: str) -> list[str]:
        return [line for s, line in self.lines if s == stream]

    def json_lines(self) -> list[dict[str, Any]]:
        return [json.loads(line) for line in self.said("out")]

    def done(self) -> dict[str, Any] | None:
        return next((d for d in self.json_lines() if d.get("done")), None)


def make_agent(
    world: FakeWorld,
    sc: Scenario,
    vid: int,
    vehicle: dict[str, Any] | None = None,
    bus_error: str | None = None,
    retry_connect: bool = False,
    **opts: Any,
) -> Agent:
    vspec = next(v for v in sc.vehicles if v.vehicle_id == vid)
    c = sc.controller
    # The flights of the other paths fix t = 0 on the vehicle clock (the expert override);
    # tests/mission/test_mission_clock.py passes mission_start_s=None: the agreed clock.
    opts.setdefault("mission_start_s", 0.0)
    lockstep = bool(opts.get("lockstep", False))
    start = vspec.start_enu_m
    kw: dict[str, Any] = {"mass_kg": c.mass_kg, "g_m_s2": c.g_m_s2, "ts_s": c.ts_s}
    kw["lockstep"] = lockstep
    if sc.start == "ground":
        start = (start[0], start[1], 0.0)
    vehicle = dict(vehicle or {})
    start = vehicle.pop("start_enu_m", start)
    v = world.vehicle(start, **{**kw, **vehicle})
    o = AgentOptions(
        scenario=sc, vehicle_id=vid, api_port=14540, zenoh=ZenohSessionConfig(), **opts
    )
    agent = FormationAgent(AgentConfig(vid, c, vspec.collision), VirtualStructure(sc.formation))
    mission = Mission(mission_config(o, retry_connect), agent, v, wall_clock=world.clock)

    def open_bus() -> MissionBus:
        if bus_error is not None:
            raise NeighbourBusError(bus_error)
        return world.network.bus(vid)

    a = Agent(vid, v, mission, None)  # type: ignore[arg-type]
    a.slot = Slot(mission, open_bus, lambda stream, line: a.lines.append((stream, line)))
    return a


def fly(world: FakeWorld, *agents: Agent, stop_at_s: float | None = None) -> list[int]:
    driver = MissionDriver(
        [a.slot for a in agents], clock=world.clock, spawn=spawn_inline, wait=world.wait
    )
    if stop_at_s is not None:
        world.at(stop_at_s, driver.request_stop)
    rcs = driver.run()
    for a, rc in zip(agents, rcs, strict=True):
        a.rc = rc
        assert a.vehicle.closed, f"agent {a.vid}: link not closed"
        assert a.mission.phase is Phase.DONE
    return rcs


class Neighbour:
    """A scripted neighbour on the fake network: present from ``join_s``, publishing its hover
    state of step k at ``k * period_s`` (seq k) until ``last_seq``."""

    def __init__(
        self,
        world: FakeWorld,
        vid: int,
        pos: tuple[float, float, float],
        join_s: float = 0.0,
        period_s: float = TS_S,
        last_seq: int = 10**6,
        t_offset_s: float = 0.0,
    ) -> None:
        self.world, self.vid, self.pos = world, vid, np.array(pos)
        self.period_s, self.last_seq, self.t_offset_s = period_s, last_seq, t_offset_s
        world.at(join_s, lambda: world.network.join(vid))
        world.at(join_s, lambda: self._publish(0))

    def _publish(self, k: int) -> None:
        t_s = k * TS_S + self.t_offset_s
        self.world.network.put(NeighbourState(self.vid, t_s, self.pos, np.zeros(3), k))
        if k < self.last_seq:
            self.world.at(self.world.clock.t_s + self.period_s, lambda: self._publish(k + 1))
