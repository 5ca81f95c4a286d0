"""Every path of the mission state machine (mavformation/mission.py), on the fakes of
mavformation/fakes.py, through the same driver the agent processes use, in simulated time."""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mavformation.adapters.zenoh_bus import ZenohSessionConfig
from mavformation.agent import AgentConfig, FormationAgent
from mavformation.agent_process import AgentOptions, mission_config
from mavformation.config import loads_scenario
from mavformation.config_schema import Scenario
from mavformation.core.formation import VirtualStructure
from mavformation.core.mpc import SolveStatus
from mavformation.fakes import FakeVehicle, FakeWorld
from mavformation.mission import Mission
from mavformation.mission_driver import MissionDriver, Slot, spawn_inline
from mavformation.mission_protocol import (
    EXIT_HOST,
    EXIT_LEFT_OFFBOARD,
    EXIT_NEIGHBOURS,
    EXIT_OK,
    EXIT_VEHICLE,
    Phase,
)
from mavformation.ports import MissionBus, NeighbourBusError, NeighbourState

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


def _scenario(*sets: str) -> Scenario:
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


def _agent(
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
    lockstep = bool(opts.get("lockstep", False))
    start = vspec.start_enu_m
    kw: dict[str, Any] = {"mass_kg": c.mass_kg, "g_m_s2": c.g_m_s2, "ts_s": c.ts_s}
    kw["lockstep"] = lockstep
    if sc.start == "ground":
        start = (start[0], start[1], 0.0)
        kw["ground_alt_amsl_m"] = sc.world.alt_m
    v = world.vehicle(start, **{**kw, **(vehicle or {})})
    o = AgentOptions(
        scenario=sc, vehicle_id=vid, api_port=14540, zenoh=ZenohSessionConfig(), **opts
    )
    agent = FormationAgent(AgentConfig(vid, c, vspec.collision), VirtualStructure(sc.formation))
    mission = Mission(mission_config(o, retry_connect), agent, v)

    def open_bus() -> MissionBus:
        if bus_error is not None:
            raise NeighbourBusError(bus_error)
        return world.network.bus(vid)

    a = Agent(vid, v, mission, None)  # type: ignore[arg-type]
    a.slot = Slot(mission, open_bus, lambda stream, line: a.lines.append((stream, line)))
    return a


def _fly(world: FakeWorld, *agents: Agent, stop_at_s: float | None = None) -> list[int]:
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


# --- the whole mission ---------------------------------------------------------------------------


def test_three_agents_real_time_fly_the_mission_and_hand_back() -> None:
    world, sc = FakeWorld(), _scenario()
    agents = [_agent(world, sc, vid, mission_start_s=1.5) for vid in (1, 2, 3)]
    assert _fly(world, *agents) == [EXIT_OK] * 3
    for a in agents:
        assert a.vehicle.calls == ["connect", "start_offboard", "arm", "hold"]
        done = a.done()
        assert done is not None and done["steps"] == STEPS and done["own_missed"] == 0
        # Offboard 1 s before t = 0 (START_LEAD_S): hover setpoints answering those states
        hover = [sp for sp in a.vehicle.setpoints if sp.t_s == 0.0 and sp.thrust_n > 0]
        assert len(a.vehicle.setpoints) == STEPS + len(hover) - 1
        assert a.said("err") == []
        status = [d for d in a.json_lines() if "t_s" in d]
        assert status[0]["t_s"] == 0.0 and status[0]["mode"] == "offboard"
        heard = sum(len(world.network.states[b.vid]) for b in agents if b is not a)
        assert a.json_lines()[-1] == {"vehicle": a.vid, "bus": {"accepted": heard}}


def test_perfect_tracking_vehicle_stays_on_its_reference_from_a_perfect_start() -> None:
    """The MPC's model is the fake's dynamics: vehicle 1 starts on its reference at t = 0
    (fig 9b) and tracks the 0.5 m/s ramp; its error is the ramp's start-up transient only."""
    world, sc = FakeWorld(), _scenario("duration_s=2.0")
    a = _agent(world, sc, 1, lockstep=True)
    assert _fly(world, a) == [EXIT_OK]
    x_m = a.vehicle.pos_enu_m[0]
    assert x_m == pytest.approx(0.5 * 2.0, abs=0.25)  # r_x = lambda t, with the start-up lag
    assert abs(a.vehicle.pos_enu_m[1] - 2.0) < 1e-6 and abs(a.vehicle.pos_enu_m[2] - 2.0) < 0.05


def test_lockstep_agents_solve_each_step_with_their_neighbours_state_of_that_step() -> None:
    world, sc = FakeWorld(), _scenario()
    agents = [_agent(world, sc, vid, lockstep=True) for vid in (1, 2, 3)]
    assert _fly(world, *agents) == [EXIT_OK] * 3
    for a in agents:
        done = a.done()
        assert done is not None and done["steps"] == STEPS and done["misses"] == 0
        assert [sp.answers_seq for sp in a.vehicle.setpoints] == list(range(STEPS))
    assert world.clock.t_s == 0.0  # lockstep: no wall time passed, nobody waited


def test_lockstep_waits_for_a_slow_neighbour_and_republishes_meanwhile() -> None:
    world, sc = FakeWorld(), _scenario()
    Neighbour(world, 1, (0.0, 2.0, 2.0), period_s=0.25)  # a step every 0.25 s of wall time
    a = _agent(world, sc, 2, lockstep=True)
    assert _fly(world, a) == [EXIT_OK]
    done = a.done()
    assert done is not None and done["steps"] == STEPS and done["misses"] == 0
    assert world.clock.t_s == pytest.approx(0.25 * (STEPS - 1))
    bus = a.mission.bus
    assert bus is not None
    published = world.network.states[2]
    # Every step published once, then again every REPUBLISH_S (0.1 s) while parked (0.25 s).
    assert len(published) == 3 * (STEPS - 1) + 1
    assert [s.seq for s in published[:3]] == [0, 1, 1]


def test_lockstep_solves_without_a_neighbour_that_stops_after_the_step_timeout() -> None:
    world, sc = FakeWorld(), _scenario()
    Neighbour(world, 1, (0.0, 2.0, 2.0), last_seq=5, period_s=0.0)
    a = _agent(world, sc, 2, lockstep=True, step_timeout_s=0.05)
    assert _fly(world, a) == [EXIT_OK]
    done = a.done()
    assert done is not None and done["steps"] == STEPS and done["misses"] == STEPS - 6
    assert world.clock.t_s == pytest.approx(0.05 * (STEPS - 6))


def test_late_neighbour_the_mission_starts_once_it_is_present() -> None:
    world, sc = FakeWorld(), _scenario()
    Neighbour(world, 1, (0.0, 2.0, 2.0), join_s=2.5)
    a = _agent(world, sc, 2)
    assert _fly(world, a) == [EXIT_OK]
    assert a.vehicle.calls == ["connect", "start_offboard", "arm", "hold"]
    status = [d for d in a.json_lines() if "t_s" in d]
    assert status[0]["t_s"] >= 2.5  # the mission clock is the vehicle's: it went on meanwhile


def test_neighbours_never_heard_exit_4_after_the_wait() -> None:
    world, sc = FakeWorld(), _scenario()
    a = _agent(world, sc, 2, neighbour_wait_s=3.0)
    assert _fly(world, a) == [EXIT_NEIGHBOURS]
    assert a.said("err") == ["agent 2: neighbours [1] not present after 3.0 s"]
    assert world.clock.t_s == pytest.approx(3.0)
    assert a.vehicle.calls == ["connect", "hold"]  # handed back although never flown (as today)
    assert a.done() is None and not a.vehicle.armed


def test_lost_vehicle_exits_3_without_hand_back() -> None:
    world, sc = FakeWorld(), _scenario("duration_s=5.0")
    a = _agent(world, sc, 1, vehicle={"lost_at_s": 1.0})
    assert _fly(world, a) == [EXIT_VEHICLE]
    assert a.said("err") == ["agent 1: vehicle lost (no heartbeat)"]
    assert a.vehicle.calls == ["connect", "start_offboard", "arm"]
    assert 1.0 <= world.clock.t_s <= 1.0 + 0.5 + 1e-9  # noticed within one ALIVE_CHECK_S
    assert a.done() is None


def test_pilot_takeover_exits_5_and_leaves_the_vehicle_alone() -> None:
    world, sc = FakeWorld(), _scenario("duration_s=5.0")
    a = _agent(world, sc, 1, vehicle={"pilot_at_s": 0.3})
    assert _fly(world, a) == [EXIT_LEFT_OFFBOARD]
    assert a.said("err") == [
        "agent 1: the vehicle left offboard at t = 0.30 s (mode position); not re-engaging, "
        "stopping"
    ]
    assert a.vehicle.calls == ["connect", "start_offboard", "arm"]  # no hand-back, no re-engage
    assert a.vehicle.mode == "position"
    done = a.done()
    # t = 0.02 .. 0.28 s (the state of t = 0 was read while waiting for the mission start)
    assert done is not None and done["steps"] == 14
    assert len(a.vehicle.setpoints) == 14  # nothing sent after the takeover


def test_stop_while_flying_hands_back_and_exits_0() -> None:
    world, sc = FakeWorld(), _scenario("duration_s=5.0")
    agents = [_agent(world, sc, vid, end_action="land") for vid in (1, 2)]
    assert _fly(world, *agents, stop_at_s=0.5) == [EXIT_OK, EXIT_OK]
    for a in agents:
        assert a.vehicle.calls == ["connect", "start_offboard", "arm", "land"]
        done = a.done()
        assert done is not None and 0 < done["steps"] < 5.0 / TS_S


def test_stop_while_waiting_for_neighbours_exits_0_without_arming() -> None:
    world, sc = FakeWorld(), _scenario()
    a = _agent(world, sc, 2)
    assert _fly(world, a, stop_at_s=1.0) == [EXIT_OK]
    assert a.vehicle.calls == ["connect", "hold"] and not a.vehicle.armed
    assert world.clock.t_s == pytest.approx(1.0)


def test_stop_during_connect_goes_no_further() -> None:
    world, sc = FakeWorld(), _scenario()
    a = _agent(world, sc, 1, retry_connect=True, vehicle={"connect_failures": 1})
    driver = MissionDriver([a.slot], clock=world.clock, spawn=spawn_inline, wait=world.wait)
    driver.request_stop()  # before the first poll: the connect is asked for, then stopped
    assert driver.run() == [EXIT_OK]
    assert a.vehicle.calls == ["connect"]


def test_ground_start_takes_off_to_the_start_then_flies() -> None:
    world, sc = FakeWorld(), _scenario('start="ground"')
    a = _agent(world, sc, 1, mission_start_s=1.5)
    assert _fly(world, a) == [EXIT_OK]
    assert a.vehicle.calls == ["connect", "takeoff", "start_offboard", "arm", "hold"]
    first = next(d for d in a.json_lines() if "t_s" in d)
    assert first["pos_enu_m"][2] == pytest.approx(2.0)  # climbed to start_enu_m's z


def test_takeoff_refused_exits_3_and_hands_back() -> None:
    world, sc = FakeWorld(), _scenario('start="ground"')
    a = _agent(world, sc, 1, vehicle={"takeoff_error": "MAV_RESULT_DENIED"})
    assert _fly(world, a) == [EXIT_VEHICLE]
    assert a.said("err") == ["agent 1: takeoff refused: MAV_RESULT_DENIED"]
    assert a.vehicle.calls == ["connect", "takeoff", "hold"]


def test_offboard_refused_exits_3() -> None:
    world, sc = FakeWorld(), _scenario()
    a = _agent(world, sc, 1, lockstep=True, vehicle={"engage_error": "OFFBOARD: DENIED"})
    assert _fly(world, a) == [EXIT_VEHICLE]
    assert a.said("err") == ["agent 1: vehicle refused offboard/arm: OFFBOARD: DENIED"]


def test_vehicle_not_reached_exits_3_and_never_opens_the_bus() -> None:
    world, sc = FakeWorld(), _scenario()
    a = _agent(world, sc, 1, vehicle={"connect_failures": 1})
    assert _fly(world, a) == [EXIT_VEHICLE]
    assert a.said("err") == ["agent 1: vehicle not reached: no HEARTBEAT (fake)"]
    assert a.vehicle.calls == ["connect"] and world.network.present == set()
    assert a.lines == [("err", "agent 1: vehicle not reached: no HEARTBEAT (fake)")]


def test_hosted_connect_is_retried_within_its_timeout() -> None:
    world, sc = FakeWorld(), _scenario()
    ok = _agent(world, sc, 1, retry_connect=True, lockstep=True,
                vehicle={"connect_failures": 2, "connect_takes_s": 3.0})  # fmt: skip
    assert _fly(world, ok) == [EXIT_OK]
    assert ok.vehicle.calls[:4] == ["connect", "connect", "connect", "start_offboard"]
    world2 = FakeWorld()
    late = _agent(world2, sc, 1, retry_connect=True, connect_timeout_s=5.0,
                  vehicle={"connect_failures": 3, "connect_takes_s": 3.0})  # fmt: skip
    assert _fly(world2, late) == [EXIT_VEHICLE]
    assert late.vehicle.calls == ["connect", "connect"]  # 2 s left after the first try, then 0


def test_bus_that_cannot_open_exits_1() -> None:
    world, sc = FakeWorld(), _scenario()
    a = _agent(world, sc, 1, bus_error="cannot open zenoh peer session (fake)")
    assert _fly(world, a) == [EXIT_HOST]
    assert a.said("err") == ["agent 1: cannot open zenoh peer session (fake)"]
    assert a.vehicle.calls == ["connect", "hold"]


def test_hand_back_failure_is_logged_and_the_flight_still_counts(
    caplog: pytest.LogCaptureFixture,
) -> None:
    world, sc = FakeWorld(), _scenario()
    a = _agent(world, sc, 1, lockstep=True, vehicle={"hand_back_error": "LOITER: DENIED"})
    with caplog.at_level(logging.WARNING, logger="mavformation.agent"):
        assert _fly(world, a) == [EXIT_OK]
    assert "hand-back failed: LOITER: DENIED" in caplog.text


def test_solver_failures_pass_through_as_fallback_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    world, sc = FakeWorld(), _scenario()
    a = _agent(world, sc, 1, lockstep=True)
    mpc = a.mission.agent.mpc
    real = mpc.solve
    calls = [0]

    def flaky(*args: Any) -> Any:
        calls[0] += 1
        res = real(*args)
        return replace(res, status=SolveStatus.FAILED) if calls[0] % 3 == 0 else res

    monkeypatch.setattr(mpc, "solve", flaky)
    assert _fly(world, a) == [EXIT_OK]
    done = a.done()
    assert done is not None and done["steps"] == STEPS
    assert a.mission.agent.failures == STEPS // 3
    assert all(math.isfinite(sp.thrust_n) for sp in a.vehicle.setpoints)


def test_telemetry_rows_are_one_per_step(tmp_path: Path) -> None:
    world, sc = FakeWorld(), _scenario()
    a = _agent(world, sc, 1, lockstep=True)
    a.slot.telemetry_path = tmp_path / "agents" / "agent_1.csv"
    assert _fly(world, a) == [EXIT_OK]
    rows = a.slot.telemetry_path.read_text().splitlines()
    assert len(rows) == 1 + STEPS and rows[0].startswith("t_s,vehicle,")


def test_a_bus_failure_in_flight_exits_1_after_hand_back() -> None:
    world, sc = FakeWorld(), _scenario("duration_s=5.0")
    a = _agent(world, sc, 1)

    def break_bus() -> None:
        bus = a.mission.bus
        assert bus is not None
        bus.close()

    world.at(0.5, break_bus)
    assert _fly(world, a) == [EXIT_HOST]
    assert a.said("err") == ["agent 1: bus of vehicle 1 is closed"]
    assert a.vehicle.calls[-1] == "hold"


def test_a_line_to_a_stream_no_one_reads_is_dropped_not_raised() -> None:
    """The launcher killed with SIGKILL: the agent's stdout pipe has no reader, and the mission
    must still hand back (tests/integration/test_launcher_robustness.py, kill -9)."""
    import io
    import os

    from mavformation.agent_process import write_line

    r, w = os.pipe()
    os.close(r)
    stream = io.TextIOWrapper(io.FileIO(w, "w"), write_through=False)
    write_line(stream, '{"vehicle": 1, "done": true}')  # EPIPE: dropped
    write_line(stream, '{"vehicle": 1, "bus": {}}')  # now /dev/null
    stream.close()
