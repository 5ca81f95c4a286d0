"""Every path of the mission state machine (mavformation/agent/mission.py), on the fakes of
mavformation/agent/fakes.py, through the same driver the agent processes use, in simulated time:
the flights (real time, lockstep, neighbours, loss, takeover, stop)."""

from __future__ import annotations

import pytest

from mavformation.agent.fakes import FakeWorld
from mavformation.agent.mission_driver import MissionDriver, spawn_inline
from mavformation.agent.mission_protocol import (
    EXIT_LEFT_OFFBOARD,
    EXIT_NEIGHBOURS,
    EXIT_OK,
    EXIT_VEHICLE,
    Phase,
)
from mission.flights import STEPS, TS_S, Neighbour, fly, make_agent, scenario

# --- the whole mission ---------------------------------------------------------------------------


def test_three_agents_real_time_fly_the_mission_and_hand_back() -> None:
    world, sc = FakeWorld(), scenario()
    agents = [make_agent(world, sc, vid, mission_start_s=1.5) for vid in (1, 2, 3)]
    assert fly(world, *agents) == [EXIT_OK] * 3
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
    world, sc = FakeWorld(), scenario("duration_s=2.0")
    a = make_agent(world, sc, 1, lockstep=True)
    assert fly(world, a) == [EXIT_OK]
    x_m = a.vehicle.pos_enu_m[0]
    assert x_m == pytest.approx(0.5 * 2.0, abs=0.25)  # r_x = lambda t, with the start-up lag
    assert abs(a.vehicle.pos_enu_m[1] - 2.0) < 1e-6 and abs(a.vehicle.pos_enu_m[2] - 2.0) < 0.05


def test_lockstep_agents_solve_each_step_with_their_neighbours_state_of_that_step() -> None:
    world, sc = FakeWorld(), scenario()
    agents = [make_agent(world, sc, vid, lockstep=True) for vid in (1, 2, 3)]
    assert fly(world, *agents) == [EXIT_OK] * 3
    for a in agents:
        done = a.done()
        assert done is not None and done["steps"] == STEPS and done["misses"] == 0
        assert [sp.answers_seq for sp in a.vehicle.setpoints] == list(range(STEPS))
    assert world.clock.t_s == 0.0  # lockstep: no wall time passed, nobody waited


def test_lockstep_waits_for_a_slow_neighbour_and_republishes_meanwhile() -> None:
    world, sc = FakeWorld(), scenario()
    Neighbour(world, 1, (0.0, 2.0, 2.0), period_s=0.25)  # a step every 0.25 s of wall time
    a = make_agent(world, sc, 2, lockstep=True)
    assert fly(world, a) == [EXIT_OK]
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
    world, sc = FakeWorld(), scenario()
    Neighbour(world, 1, (0.0, 2.0, 2.0), last_seq=5, period_s=0.0)
    a = make_agent(world, sc, 2, lockstep=True, step_timeout_s=0.05)
    assert fly(world, a) == [EXIT_OK]
    done = a.done()
    assert done is not None and done["steps"] == STEPS and done["misses"] == STEPS - 6
    assert world.clock.t_s == pytest.approx(0.05 * (STEPS - 6))


def test_late_neighbour_the_mission_starts_once_it_is_present() -> None:
    world, sc = FakeWorld(), scenario()
    Neighbour(world, 1, (0.0, 2.0, 2.0), join_s=2.5)
    a = make_agent(world, sc, 2)
    assert fly(world, a) == [EXIT_OK]
    assert a.vehicle.calls == ["connect", "start_offboard", "arm", "hold"]
    status = [d for d in a.json_lines() if "t_s" in d]
    assert status[0]["t_s"] >= 2.5  # the mission clock is the vehicle's: it went on meanwhile


def test_neighbours_never_heard_exit_4_after_the_wait() -> None:
    world, sc = FakeWorld(), scenario()
    a = make_agent(world, sc, 2, neighbour_wait_s=3.0)
    assert fly(world, a) == [EXIT_NEIGHBOURS]
    (err,) = a.said("err")
    # the message says why (no endpoint, no scouting) and what to pass
    assert err.startswith("agent 2: neighbours [1] not present after 3.0 s: this agent is a ")
    assert "--zenoh-listen tcp/127.0.0.1:7447" in err and "--zenoh-connect" in err
    assert world.clock.t_s == pytest.approx(3.0)
    assert a.vehicle.calls == ["connect"]  # never flown: no hand-back either
    assert a.done() is None and not a.vehicle.armed


def test_lost_vehicle_exits_3_without_hand_back() -> None:
    world, sc = FakeWorld(), scenario("duration_s=5.0")
    a = make_agent(world, sc, 1, vehicle={"lost_at_s": 1.0})
    assert fly(world, a) == [EXIT_VEHICLE]
    assert a.said("err") == ["agent 1: vehicle lost (no heartbeat)"]
    assert a.vehicle.calls == ["connect", "start_offboard", "arm"]
    assert 1.0 <= world.clock.t_s <= 1.0 + 0.5 + 1e-9  # noticed within one ALIVE_CHECK_S
    assert a.done() is None


def test_pilot_takeover_exits_5_and_leaves_the_vehicle_alone() -> None:
    world, sc = FakeWorld(), scenario("duration_s=5.0")
    a = make_agent(world, sc, 1, vehicle={"pilot_at_s": 0.3})
    assert fly(world, a) == [EXIT_LEFT_OFFBOARD]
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
    world, sc = FakeWorld(), scenario("duration_s=5.0")
    agents = [make_agent(world, sc, vid, end_action="land") for vid in (1, 2)]
    assert fly(world, *agents, stop_at_s=0.5) == [EXIT_OK, EXIT_OK]
    for a in agents:
        assert a.vehicle.calls == ["connect", "start_offboard", "arm", "land"]
        done = a.done()
        assert done is not None and 0 < done["steps"] < 5.0 / TS_S


def test_stop_while_waiting_for_neighbours_exits_0_without_arming() -> None:
    world, sc = FakeWorld(), scenario()
    a = make_agent(world, sc, 2)
    assert fly(world, a, stop_at_s=1.0) == [EXIT_OK]
    assert a.vehicle.calls == ["connect"] and not a.vehicle.armed  # never flown: no hand-back
    assert world.clock.t_s == pytest.approx(1.0)


def test_stop_during_connect_goes_no_further() -> None:
    world, sc = FakeWorld(), scenario()
    a = make_agent(world, sc, 1, retry_connect=True, vehicle={"connect_failures": 1})
    driver = MissionDriver([a.slot], clock=world.clock, spawn=spawn_inline, wait=world.wait)
    driver.request_stop()  # before the first poll: the connect is asked for, then stopped
    assert driver.run() == [EXIT_OK]
    assert a.vehicle.calls == ["connect"]


def test_the_bus_wakes_the_loop_only_when_a_neighbour_can_move_the_mission_on() -> None:
    """Lockstep, parked on a slow neighbour: its state matters; real-time flight: own states pace
    the loop, a neighbour's state need not wake it (mission.waits_on_bus)."""
    for lockstep in (True, False):
        world, sc = FakeWorld(), scenario()
        Neighbour(world, 1, (0.0, 2.0, 2.0), period_s=0.25 if lockstep else TS_S)
        a = make_agent(world, sc, 2, lockstep=lockstep)
        seen: list[tuple[Phase, bool]] = []
        world.network.listeners.append(
            lambda a=a, seen=seen: seen.append((a.mission.phase, a.mission.waits_on_bus))
        )
        assert fly(world, a) == [EXIT_OK]
        flying = [w for phase, w in seen if phase is Phase.FLYING]
        assert flying and (any(flying) if lockstep else not any(flying))
        assert (Phase.WAITING_NEIGHBOURS, True) in seen or (Phase.OPENING_BUS, True) in seen
