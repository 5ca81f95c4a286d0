"""The agreed mission clock (mavformation/agent/mission_clock.py) and the start refusals, on the
fakes: vehicles booted at different times start the mission at one instant; no agreement, a vehicle
off its start, or a refusing agent end before anyone arms."""

from __future__ import annotations

import math

import pytest

from mavformation.agent.fakes import FakeWorld
from mavformation.agent.mission_clock import (
    Agreed,
    AgreementConfig,
    ClockAgreement,
    ClockVote,
    ClockVoteError,
    Refused,
    offset_from_probes,
)
from mavformation.agent.mission_protocol import EXIT_NEIGHBOURS, EXIT_OK, EXIT_VEHICLE
from mission.flights import STEPS, TS_S, Agent, fly, make_agent, scenario

BOOTS_S = {1: 0.0, 2: -7.3, 3: -60.011}  # world time of each vehicle's boot (up to 60 s apart)


def _clock_line(a: Agent) -> dict[str, float]:
    lines = [d["clock"] for d in a.json_lines() if "clock" in d]
    assert len(lines) == 1
    return lines[0]


def _agents(world: FakeWorld, sc_sets: tuple[str, ...] = (), **kw: object) -> list[Agent]:
    sc = scenario(*sc_sets)
    return [
        make_agent(
            world, sc, vid, mission_start_s=None, vehicle={"boot_at_s": BOOTS_S[vid]}, **kw
        )  # fmt: skip
        for vid in (1, 2, 3)
    ]


def test_vehicles_booted_apart_start_the_mission_at_the_one_agreed_instant() -> None:
    world = FakeWorld()
    agents = _agents(world)
    assert fly(world, *agents) == [EXIT_OK] * 3
    t0s = set()
    for a in agents:
        clock = _clock_line(a)
        boot = BOOTS_S[a.vid]
        assert clock["offset_s"] == pytest.approx(-boot)
        # the agreed t0 on the vehicle's clock is the same world instant for every vehicle
        assert clock["mission_start_s"] + boot == pytest.approx(clock["t0_unix_s"], abs=1e-9)
        t0s.add(clock["t0_unix_s"])
        done = a.done()
        assert done is not None and done["steps"] in (STEPS - 1, STEPS)  # t0 off the 20 ms grid
        assert a.vehicle.calls == ["connect", "sync_clock", "start_offboard", "arm", "hold"]
        first = next(d for d in a.json_lines() if "t_s" in d)
        assert 0.0 <= first["t_s"] < TS_S  # the first step is the first state from t0 on
    assert len(t0s) == 1
    (t0,) = t0s
    # proposed by vehicle 1 once all three voted (at once here), clock_lead_s = 3 s ahead
    assert t0 == pytest.approx(3.0, abs=0.25)


def test_an_agent_that_never_votes_makes_everyone_refuse_before_arming() -> None:
    world = FakeWorld()
    sc = scenario()
    agents = [make_agent(world, sc, vid, mission_start_s=None, clock_wait_s=4.0)
              for vid in (1, 2)]  # fmt: skip
    assert fly(world, *agents) == [EXIT_NEIGHBOURS] * 2
    for a in agents:
        (err,) = a.said("err")
        assert err == (
            f"agent {a.vid}: no agreed mission start (t = 0) within 4 s: vehicles [3] never voted "
            "(their agents not ready or not heard)"
        )
        assert "arm" not in a.vehicle.calls and not a.vehicle.armed
    assert world.clock.t_s == pytest.approx(4.0, abs=0.25)


def test_a_vehicle_2_m_off_its_start_is_refused_and_so_is_the_mission() -> None:
    world = FakeWorld()
    sc = scenario()
    agents = []
    for vid in (1, 2, 3):
        start = next(v.start_enu_m for v in sc.vehicles if v.vehicle_id == vid)
        veh = {} if vid != 2 else {"start_enu_m": (start[0] + 2.0, start[1], start[2])}
        agents.append(make_agent(world, sc, vid, mission_start_s=None, vehicle=veh))
    assert fly(world, *agents) == [EXIT_NEIGHBOURS, EXIT_VEHICLE, EXIT_NEIGHBOURS]
    why = ("vehicle 2 is 2.00 m from its start position [-2.6, 3.5, 2.0] "
           "(max_start_offset_m = 1 m)")  # fmt: skip
    assert agents[1].said("err") == [f"agent 2: refusing to start: {why}"]
    for a in (agents[0], agents[2]):
        assert a.said("err") == [f"agent {a.vid}: vehicle 2 refused: {why}"]
    for a in agents:
        assert "arm" not in a.vehicle.calls and not a.vehicle.armed


def test_the_expert_override_and_lockstep_need_no_agreement() -> None:
    world = FakeWorld()
    sc = scenario()
    one = make_agent(world, sc, 1, mission_start_s=1.5)  # 2 and 3 are not even running
    assert fly(world, one) == [EXIT_OK]
    world2 = FakeWorld()
    locked = [make_agent(world2, sc, vid, lockstep=True, mission_start_s=None) for vid in (1, 2, 3)]
    assert fly(world2, *locked) == [EXIT_OK] * 3
    assert world.network.vote_puts == 0 and world2.network.vote_puts == 0
    assert "sync_clock" not in one.vehicle.calls + locked[0].vehicle.calls


def test_ground_start_climbs_above_home_then_agrees() -> None:
    """Home 0.5 m above the world's z = 0: the takeoff is 1.5 m above home to reach z = 2 m,
    never an altitude from [world] (whose alt_m the fake does not even know)."""
    world = FakeWorld()
    sc = scenario('start="ground"')
    agents = []
    for vid in (1, 2, 3):
        s = next(v.start_enu_m for v in sc.vehicles if v.vehicle_id == vid)
        agents.append(make_agent(world, sc, vid, mission_start_s=None,
                                 vehicle={"start_enu_m": (s[0], s[1], 0.5)}))  # fmt: skip
    assert fly(world, *agents) == [EXIT_OK] * 3
    for a in agents:
        assert a.vehicle.takeoff_alt_m == pytest.approx(1.5)
        assert a.vehicle.calls[:3] == ["connect", "takeoff", "sync_clock"]
    assert len({_clock_line(a)["t0_unix_s"] for a in agents}) == 1


# --- the agreement alone ------------------------------------------------------------------------


def _step(ag: ClockAgreement, now: float, votes: dict[int, ClockVote]) -> object:
    vote, out = ag.step(now, votes)
    votes[ag.cfg.own_id] = vote
    return out


def test_an_unconfirmed_proposal_dies_and_is_proposed_anew() -> None:
    cfg = AgreementConfig(1, (1, 2), lead_s=3.0, margin_s=1.5, wait_s=30.0)
    ag, votes = ClockAgreement(cfg, 0.0), {2: ClockVote(2)}
    assert _step(ag, 0.0, votes) is None and votes[1].proposal_unix_s == 3.0
    assert _step(ag, 1.6, votes) is None  # 2 never confirmed: at t0 - margin the proposal died
    assert votes[1].proposal_unix_s == pytest.approx(4.6) and ag.proposals == 2
    votes[2] = ClockVote(2, confirm_unix_s=4.6)
    out = _step(ag, 1.7, votes)
    assert out == Agreed(pytest.approx(4.6), 1)  # type: ignore[arg-type]


def test_a_proposal_heard_too_late_is_not_confirmed_and_the_wait_ends_in_a_refusal() -> None:
    cfg = AgreementConfig(2, (1, 2), lead_s=3.0, margin_s=1.5, wait_s=5.0)
    ag = ClockAgreement(cfg, 0.0)
    late = {1: ClockVote(1, proposal_unix_s=1.0, confirm_unix_s=1.0)}
    assert _step(ag, 0.0, late) is None and late[2].confirm_unix_s is None
    out = _step(ag, 5.0, {1: ClockVote(1)})
    assert isinstance(out, Refused)
    assert out.reason.endswith("no proposal heard from vehicle 1 (the proposer)")


def test_agreement_config_rules() -> None:
    with pytest.raises(ValueError, match="not in the clock group"):
        AgreementConfig(4, (1, 2))
    with pytest.raises(ValueError, match="lead_s .* must exceed margin_s"):
        AgreementConfig(1, (1, 2), lead_s=1.0, margin_s=1.5)


def test_votes_round_trip_and_bad_payloads_are_refused() -> None:
    v = ClockVote(3, 1.25e9, 1.25e9, None)
    assert ClockVote.decode(v.encode()) == v
    for bad in (b"{", b'{"v": 0, "p": null, "c": null, "r": null}',
                b'{"v": 1, "p": "x", "c": null, "r": null}', b"x" * 600,
                b'{"v": 1, "p": NaN, "c": null, "r": null}'):  # fmt: skip
        with pytest.raises(ClockVoteError):
            ClockVote.decode(bad)


def test_offset_from_timesync_probes() -> None:
    # a continuous clock, offset 100 s, answering in the middle of 2 ms round trips
    probes = [(t, t + 0.001 + 100.0, t + 0.002) for t in (0.0, 0.05, 0.1)]
    s = offset_from_probes(probes)
    assert s.offset_s == pytest.approx(100.0) and s.uncertainty_s == pytest.approx(0.001)
    # a clock stepping every 20 ms answers with its last tick: the lower bounds stay true
    step = 0.02
    stepped = [(t, math.floor((t + 1e-4 + 100.0) / step) * step, t + 2e-4)
               for t in [i * 0.0047 for i in range(12)]]  # fmt: skip
    s = offset_from_probes(stepped)
    assert 100.0 - 2e-3 <= s.offset_s <= 100.0 and s.probes == 12
    with pytest.raises(ValueError):
        offset_from_probes([])


def test_the_neighbour_hint_names_the_endpoints_or_their_absence() -> None:
    from mavformation.adapters.zenoh.config import ZenohSessionConfig
    from mavformation.agent.options import neighbour_hint

    none = neighbour_hint(ZenohSessionConfig(), "default")
    assert "no endpoint, and multicast scouting is off" in none and "--zenoh-listen" in none
    some = neighbour_hint(ZenohSessionConfig(listen=("tcp/127.0.0.1:7460",)), "s1")
    assert "listens on ['tcp/127.0.0.1:7460'] and connects to []" in some
    assert "--swarm s1" in some


# --- heading --------------------------------------------------------------------------------------


def _yaws_near(a: Agent, heading_enu_rad: float) -> bool:
    """Every setpoint at this heading: eq 38 fixes the heading of body x projected on the
    horizontal, the quaternion's yaw differs from it by a second-order tilt term (< 0.01 rad
    at the few degrees of tilt these flights reach)."""
    from mavformation.agent.mission_protocol import yaw_enu_rad

    yaws = [yaw_enu_rad(sp.q_enu_flu) for sp in a.vehicle.setpoints]
    return len(yaws) > 0 and max(abs(y - heading_enu_rad) for y in yaws) < 0.01


def test_real_time_keeps_the_vehicles_heading_unless_the_scenario_sets_one() -> None:
    world = FakeWorld()
    kept = make_agent(world, scenario(), 1, mission_start_s=1.5, vehicle={"heading_enu_rad": 1.2})
    assert fly(world, kept) == [EXIT_OK]
    assert _yaws_near(kept, 1.2)  # the hover stream and every step: no turn to East
    world2 = FakeWorld()
    asked = make_agent(world2, scenario("controller.heading_enu_rad=0.5"), 1, mission_start_s=1.5,
                       vehicle={"heading_enu_rad": 1.2})  # fmt: skip
    assert fly(world2, asked) == [EXIT_OK]
    assert _yaws_near(asked, 0.5)
    world3 = FakeWorld()
    locked = make_agent(world3, scenario(), 1, lockstep=True, vehicle={"heading_enu_rad": 1.2})
    assert fly(world3, locked) == [EXIT_OK]
    assert _yaws_near(locked, 0.0)  # lockstep: exactly the offline run's setpoints


def test_disturbances_on_a_real_autopilot_are_refused_by_name_unless_ignored() -> None:
    from mavformation.agent.mission_protocol import EXIT_CONFIG

    push = ('disturbances=[{vehicle_id = 1, kind = "step", force_enu_n = [0.0, -1.58, 0.0], '
            "start_s = 0.1, end_s = 0.3}]")  # fmt: skip
    world = FakeWorld()
    a = make_agent(world, scenario(push), 1, mission_start_s=1.5, vehicle={"simulator": False})
    assert fly(world, a) == [EXIT_CONFIG]
    (err,) = a.said("err")
    assert "disturbance step [0.0, -1.58, 0.0] N from t = 0.1 s (vehicle 1)" in err
    assert "--disturbances ignore" in err and a.vehicle.calls == ["connect"]
    world2 = FakeWorld()
    ok = make_agent(world2, scenario(push), 1, mission_start_s=1.5, ignore_disturbances=True,
                    vehicle={"simulator": False})  # fmt: skip
    assert fly(world2, ok) == [EXIT_OK]
    world3 = FakeWorld()  # our simulator applies them itself: flown
    sim = make_agent(world3, scenario(push), 1, mission_start_s=1.5)
    assert fly(world3, sim) == [EXIT_OK]
