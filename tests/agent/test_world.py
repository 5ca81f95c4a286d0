"""world = "from_vehicle" (mavformation/agent/mission_world.py) on the fakes: the world derived from
the reference vehicle's origin and start, adopted by every agent over the bus; disagreement, a
missing world, an origin too far from it and a reference off its start refuse before arming."""

from __future__ import annotations

import re

import pytest
from mission.flights import SCENARIO, Agent, fly, make_agent, scenario

from mavformation.agent.fakes import FakeWorld
from mavformation.agent.mission_clock import ClockVote
from mavformation.agent.mission_protocol import EXIT_NEIGHBOURS, EXIT_OK, EXIT_VEHICLE
from mavformation.agent.mission_world import (
    WorldVote,
    WorldVoteError,
    world_from_origin,
)
from mavformation.scenario.load import ConfigError, loads_scenario
from mavlink_common.geo import GeoPoint, enu_from_geodetic, geodetic_from_enu

# Where the vehicles really are: 9,600 km from the scenario's default [world] (ITA), at PX4's
# default SITL home; each booted (origin) on the ground below its start.
TRUE_WORLD = GeoPoint(47.397742, 8.545594, 488.0)
STARTS = {1: (0.0, 2.0, 2.0), 2: (-2.6, 3.5, 2.0), 3: (-2.6, 0.5, 2.0)}


def _origin(
    start: tuple[float, float, float], moved_m: tuple[float, float] = (0.0, 0.0)
) -> GeoPoint:
    return geodetic_from_enu(TRUE_WORLD, start[0] + moved_m[0], start[1] + moved_m[1], 0.0)


def _agents(
    world: FakeWorld,
    sets: tuple[str, ...] = ('world="from_vehicle"',),
    **per_vid: dict[str, object],
) -> list[Agent]:
    sc = scenario(*sets)
    out = []
    for vid in (1, 2, 3):
        veh: dict[str, object] = {"origin": _origin(STARTS[vid]), "true_world": TRUE_WORLD}
        veh.update(per_vid.get(f"v{vid}", {}))
        out.append(make_agent(world, sc, vid, mission_start_s=None, vehicle=veh,
                              world_wait_s=5.0))  # fmt: skip
    return out


def _world_line(a: Agent) -> dict[str, float]:
    (w,) = [d["world"] for d in a.json_lines() if "world" in d]
    return w


def test_world_from_origin_puts_the_origin_at_the_start_exactly() -> None:
    origin = GeoPoint(47.4, 8.5, 488.0)
    w = world_from_origin(origin, (-2.6, 3.5, 2.0))
    assert enu_from_geodetic(w, origin) == pytest.approx([-2.6, 3.5, 0.0], abs=1e-9)
    assert w.alt_m == origin.alt_m  # the ground the vehicle booted on is z = 0


def test_every_agent_flies_the_world_derived_from_the_lowest_id() -> None:
    world = FakeWorld()
    agents = _agents(world)
    assert fly(world, *agents) == [EXIT_OK] * 3
    expected = world_from_origin(_origin(STARTS[1]), STARTS[1])
    for a in agents:
        w = _world_line(a)
        assert w["from_vehicle"] == 1
        assert (w["lat_deg"], w["lon_deg"], w["alt_m"]) == (
            expected.lat_deg, expected.lon_deg, expected.alt_m)  # fmt: skip
        assert a.vehicle.calls[:2] == ["connect", "set_world"]
        assert "arm" in a.vehicle.calls
        # flown in the true world's frame: the first step starts at its start position
        first = next(d for d in a.json_lines() if "pos_enu_m" in d)
        assert first["pos_enu_m"] == pytest.approx(STARTS[a.vid], abs=1e-6)
    # the agreed t = 0's votes carried that world
    votes = world.network.votes.values()
    assert {v.world for v in votes} == {(expected.lat_deg, expected.lon_deg, expected.alt_m)}


def test_a_named_reference_vehicle() -> None:
    world = FakeWorld()
    agents = _agents(world, ("world.from_vehicle=3",))
    assert fly(world, *agents) == [EXIT_OK] * 3
    expected = world_from_origin(_origin(STARTS[3]), STARTS[3])
    for a in agents:
        assert _world_line(a)["from_vehicle"] == 3
        assert _world_line(a)["lat_deg"] == expected.lat_deg


def test_no_world_from_the_reference_refuses_everyone_before_arming() -> None:
    world = FakeWorld()
    sc = scenario('world="from_vehicle"')
    agents = [make_agent(world, sc, vid, mission_start_s=None, world_wait_s=5.0,
                         vehicle={"origin": _origin(STARTS[vid]), "true_world": TRUE_WORLD})
              for vid in (2, 3)]  # fmt: skip
    assert fly(world, *agents) == [EXIT_NEIGHBOURS] * 2
    for a in agents:
        err = a.said("err")
        assert err[0].startswith(f"agent {a.vid}: refusing the world: ")
        assert "no world from vehicle 1 within 5 s" in err[0] or "refused" in err[0]
        assert not a.vehicle.armed and "arm" not in a.vehicle.calls
    assert world.clock.t_s == pytest.approx(5.0, abs=0.25)


def test_agents_naming_different_reference_vehicles_refuse() -> None:
    world = FakeWorld()
    sc1, sc2 = scenario("world.from_vehicle=1"), scenario("world.from_vehicle=2")
    kw = {"mission_start_s": None, "world_wait_s": 5.0}
    agents = [
        make_agent(world, sc1 if vid != 3 else sc2, vid, **kw,  # type: ignore[arg-type]
                   vehicle={"origin": _origin(STARTS[vid]), "true_world": TRUE_WORLD})
        for vid in (1, 2, 3)
    ]  # fmt: skip
    rcs = fly(world, *agents)
    assert rcs == [EXIT_NEIGHBOURS] * 3
    (why,) = agents[2].said("err")
    assert why == (
        "agent 3: refusing the world: vehicle 1's agent derives the world from vehicle 1, this "
        'one from vehicle 2 (world = "from_vehicle"): their scenarios differ'
    )
    for a in agents[:2]:  # told by vehicle 3's refusal
        assert a.said("err") == [
            f"agent {a.vid}: refusing the world: vehicle 3 refused: {why[29:]}"
        ]
    assert world.clock.t_s < 1.0  # at once, not at the timeout
    assert not any(a.vehicle.armed for a in agents)


def test_an_agent_on_the_scenario_world_and_the_deriving_ones_refuse_at_the_clock() -> None:
    world = FakeWorld()
    derived, fixed = scenario('world="from_vehicle"'), scenario()
    agents = []
    for vid in (1, 2, 3):
        veh: dict[str, object] = {"origin": _origin(STARTS[vid]), "true_world": TRUE_WORLD}
        if vid == 3:  # its link maps with [world] itself: states in the world frame
            veh = {}
        agents.append(make_agent(world, fixed if vid == 3 else derived, vid,
                                 mission_start_s=None, vehicle=veh))  # fmt: skip
    assert fly(world, *agents) == [EXIT_NEIGHBOURS] * 3
    err = agents[2].said("err")[0]
    assert "flies the world (47.39" in err and "this agent (-23.2108000, -45.8761000" in err
    assert not any(a.vehicle.armed for a in agents)


def test_a_vehicle_whose_origin_is_far_from_the_derived_world_is_refused() -> None:
    world = FakeWorld()
    far = {"origin": geodetic_from_enu(TRUE_WORLD, 5000.0, 0.0, 0.0)}  # booted 5 km away
    agents = _agents(world, v2=far)
    rcs = fly(world, *agents)
    assert rcs[1] == EXIT_VEHICLE
    assert agents[1].said("err")[0].startswith("agent 2: refusing the world: origin 5")
    assert rcs[0] == rcs[2] == EXIT_NEIGHBOURS  # it said so on the bus: "vehicle 2 refused: ..."
    assert "vehicle 2 refused" in agents[0].said("err")[0]
    assert not any(a.vehicle.armed for a in agents)


def test_a_reference_vehicle_off_its_start_is_refused() -> None:
    """The derivation assumes the origin below the start: a reference vehicle carried 2 m north
    after boot stands 2 m from its start in the derived world."""
    world = FakeWorld()
    moved = {"start_enu_m": (0.0, 4.0, 2.0)}  # its true position; its origin stayed at boot
    agents = _agents(world, v1=moved)
    rcs = fly(world, *agents)
    assert rcs[0] == EXIT_VEHICLE
    (err,) = agents[0].said("err")
    assert err == (
        "agent 1: refusing the world: vehicle 1 stands 2.00 m (east, north) from its start "
        "[0.0, 2.0, 2.0] in the world derived from its origin (max_start_offset_m = 1 m): the "
        "derivation needs its origin on the ground below its start (where it booted)"
    )
    assert rcs[1:] == [EXIT_NEIGHBOURS] * 2
    assert not any(a.vehicle.armed for a in agents)


def test_lockstep_agents_adopt_the_world_too() -> None:
    world = FakeWorld()
    sc = scenario('world="from_vehicle"')
    agents = [make_agent(world, sc, vid, lockstep=True, world_wait_s=5.0,
                         vehicle={"origin": _origin(STARTS[vid]), "true_world": TRUE_WORLD})
              for vid in (1, 2, 3)]  # fmt: skip
    assert fly(world, *agents) == [EXIT_OK] * 3
    assert len({_world_line(a)["lon_deg"] for a in agents}) == 1


def test_world_vote_codec() -> None:
    v = WorldVote(2, 1, GeoPoint(47.0, 8.0, 488.0), None)
    assert WorldVote.decode(v.encode()) == v
    assert WorldVote.decode(WorldVote(3, 1, None, "why").encode()).refused == "why"
    for bad in (b"{}", b"x", b'{"v": 0, "ref": 1, "w": null, "r": null}',
                b'{"v": 1, "ref": 1, "w": [1, 2], "r": null}',
                b'{"v": 1, "ref": 1, "w": [95, 2, 3], "r": null}', b" " * 600):  # fmt: skip
        with pytest.raises(WorldVoteError):
            WorldVote.decode(bad)
    c = ClockVote(1, 3.0, 3.0, None, (47.0, 8.0, 488.0))
    assert ClockVote.decode(c.encode()) == c
    assert ClockVote.decode(b'{"v": 1, "p": null, "c": null, "r": null}').world is None


def test_scenario_world_keys() -> None:
    assert scenario('world="from_vehicle"').world.from_vehicle == 1
    assert scenario("world.from_vehicle=2").world.from_vehicle == 2
    bad = {
        "world.from_vehicle=4": "world.from_vehicle: names unknown vehicle 4",
        'world="vehicle"': 'world: must be a table ([world]) or "from_vehicle"',
    }
    for s, msg in bad.items():
        with pytest.raises(ConfigError, match=re.escape(msg)):
            scenario(s)
    text = SCENARIO + "[world]\nfrom_vehicle = 1\nlat_deg = 47.0\n"
    with pytest.raises(ConfigError, match="world.lat_deg: not with world.from_vehicle"):
        loads_scenario(text, "x.toml")


def test_the_launcher_places_a_derived_world_swarm_and_refuses_it_in_lockstep() -> None:
    from mavformation.launch.options import SwarmOptions
    from mavformation.launch.plan import UNPLACED_SITE, PlanError, check_options, vehicle_spec

    sc = scenario('world="from_vehicle"')
    w = vehicle_spec(sc, 0.0)["world"]
    assert (w["lat_deg"], w["lon_deg"], w["alt_m"]) == (
        UNPLACED_SITE.lat_deg, UNPLACED_SITE.lon_deg, UNPLACED_SITE.alt_m)  # fmt: skip
    check_options(sc, SwarmOptions())
    with pytest.raises(PlanError, match='world: "from_vehicle" needs each vehicle\'s own origin'):
        check_options(sc, SwarmOptions(lockstep=True))
