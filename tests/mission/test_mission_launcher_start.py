"""t = 0 from the launcher (mavformation/agent/mission_launcher_start.py) on the fakes, in
simulated time: the ready line only once the agent awaits t = 0, the vehicle held in its own mode
until the launcher's StartGiven, then the --mission-start-s path (offboard START_LEAD_S before,
the first row at t = 0, whenever the agents got ready); no start: exit 4 after the wait."""

from __future__ import annotations

import math

import pytest

from mavformation.agent.fakes import FakeWorld
from mavformation.agent.mission_driver import MissionDriver, spawn_inline
from mavformation.agent.mission_protocol import (
    EXIT_NEIGHBOURS,
    EXIT_OK,
    EXIT_VEHICLE,
    START_LEAD_S,
    Phase,
    StartGiven,
)
from mavformation.launch.readiness import parse_ready
from mission.flights import STEPS, TS_S, Agent, Neighbour, make_agent, scenario

LEAD_S = START_LEAD_S + 1.0  # launch/start.py START_AFTER_READY_S


def launcher_agent(world: FakeWorld, vid: int, **kw: object) -> Agent:
    return make_agent(world, scenario(), vid, mission_start_s=None, start_from_stdin=True, **kw)


def ready_lines(a: Agent) -> list[dict[str, object]]:
    return [m for m in (parse_ready(line) for line in a.said("out")) if m is not None]


def fly_with_launcher(world: FakeWorld, agents: list[Agent]) -> tuple[list[int], dict[str, float]]:
    """The launcher's part (launch/start.py) in simulated time: once every agent has said its
    ready line, t = 0 is the first vehicle step LEAD_S ahead, handed to every agent."""
    driver = MissionDriver([a.slot for a in agents], clock=world.clock, spawn=spawn_inline,
                           wait=world.wait)  # fmt: skip
    seen: dict[str, float] = {}

    def check() -> None:
        if all(ready_lines(a) for a in agents):
            seen["ready_s"] = now = world.clock.t_s
            seen["t0_s"] = t0 = (math.floor(now / TS_S + 1e-9) + round(LEAD_S / TS_S)) * TS_S
            for a in agents:
                driver.post(a.slot, StartGiven(t0))
        elif not any(a.mission.phase is Phase.DONE for a in agents):
            world.at(world.clock.t_s + 0.05, check)

    world.at(0.0, check)
    rcs = driver.run()
    return rcs, seen


def test_t0_follows_the_last_ready_agent_and_every_first_row_is_at_t0() -> None:
    world = FakeWorld()
    # Agent 1 reaches its vehicle only at its second try, 2 s in (a slow start on a loaded
    # machine), and it is vehicle 2's rule neighbour: nobody starts before it is ready.
    slow = {"connect_failures": 1, "connect_takes_s": 2.0}
    agents = [launcher_agent(world, 1, vehicle=slow, retry_connect=True),
              launcher_agent(world, 2), launcher_agent(world, 3)]  # fmt: skip
    rcs, seen = fly_with_launcher(world, agents)
    assert rcs == [EXIT_OK] * 3
    assert seen["ready_s"] >= 2.0
    for a in agents:
        assert ready_lines(a) == [{"ready": "agent", "vehicle": a.vid}]  # once, the protocol's
        tries = ["connect"] * (2 if a.vid == 1 else 1)
        assert a.vehicle.calls == [*tries, "start_offboard", "arm", "hold"]
        done = a.done()
        assert done is not None and done["steps"] == STEPS
        status = [d for d in a.json_lines() if "t_s" in d]
        assert status[0]["t_s"] == 0.0  # the first step flown is t = 0
        clock = [d["clock"] for d in a.json_lines() if "clock" in d]
        assert clock == [{"mission_start_s": seen["t0_s"], "from": "launcher"}]
        # Offboard taken on the state START_LEAD_S before t = 0: a hover setpoint on each later
        # state (mission time clamped to 0), then the step at t = 0, the first solved.
        hover = [sp for sp in a.vehicle.setpoints if sp.t_s == 0.0]
        assert len(hover) == round(START_LEAD_S / TS_S)  # 49 hovers and the step at t = 0
        assert len(a.vehicle.setpoints) == STEPS + len(hover) - 1


def test_no_start_from_the_launcher_exits_4_after_the_wait_without_flying() -> None:
    world = FakeWorld()
    Neighbour(world, 1, (0.0, 2.0, 2.0))
    a = launcher_agent(world, 2, clock_wait_s=3.0)
    driver = MissionDriver([a.slot], clock=world.clock, spawn=spawn_inline, wait=world.wait)
    assert driver.run() == [EXIT_NEIGHBOURS]
    assert ready_lines(a) == [{"ready": "agent", "vehicle": 2}]
    (err,) = a.said("err")
    assert err.startswith("agent 2: no t = 0 from the launcher after 3 s")
    assert a.vehicle.calls == ["connect"] and not a.vehicle.armed  # held in its own mode
    assert 3.0 <= world.clock.t_s <= 3.0 + 0.5 + 1e-9


def test_not_ready_while_its_neighbours_are_missing() -> None:
    world = FakeWorld()
    a = launcher_agent(world, 2, neighbour_wait_s=2.0)
    driver = MissionDriver([a.slot], clock=world.clock, spawn=spawn_inline, wait=world.wait)
    assert driver.run() == [EXIT_NEIGHBOURS]
    assert ready_lines(a) == []  # the launcher never starts a swarm short of an agent


def test_off_its_start_refused_before_ready() -> None:
    world = FakeWorld()
    Neighbour(world, 1, (0.0, 2.0, 2.0))
    a = launcher_agent(world, 2, vehicle={"start_enu_m": (-2.6, 5.5, 2.0)})
    driver = MissionDriver([a.slot], clock=world.clock, spawn=spawn_inline, wait=world.wait)
    assert driver.run() == [EXIT_VEHICLE]
    assert ready_lines(a) == [] and "refusing to start" in a.said("err")[0]


def test_a_vehicle_lost_while_awaiting_t0_exits_3() -> None:
    world = FakeWorld()
    Neighbour(world, 1, (0.0, 2.0, 2.0))
    a = launcher_agent(world, 2, vehicle={"lost_at_s": 1.0})
    driver = MissionDriver([a.slot], clock=world.clock, spawn=spawn_inline, wait=world.wait)
    assert driver.run() == [EXIT_VEHICLE]
    assert a.said("err") == ["agent 2: vehicle lost (no heartbeat)"]
    assert world.clock.t_s == pytest.approx(1.0, abs=0.5 + 1e-9)


def test_a_start_not_awaited_is_ignored() -> None:
    """--mission-start-s fixed t = 0: a StartGiven changes nothing."""
    world = FakeWorld()
    a = make_agent(world, scenario(), 1, mission_start_s=1.5)
    driver = MissionDriver([a.slot], clock=world.clock, spawn=spawn_inline, wait=world.wait)
    world.at(0.5, lambda: driver.post(a.slot, StartGiven(9.0)))
    assert driver.run() == [EXIT_OK]
    assert a.mission.start_s == 1.5
    assert [d for d in a.json_lines() if "t_s" in d][0]["t_s"] == 0.0
