"""The launcher's t = 0 (mavformation/launch/start.py) on fake children in simulated time, and
the start lines as both ends read them (sim_vehicles/cli_start.py, the agents' driver)."""

from __future__ import annotations

import io
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import pytest

from mavformation.agent.mission_driver import MissionDriver, read_starts
from mavformation.launch.start import (
    give_start,
    mission_start_line,
    parse_mission_start,
    start_request,
)
from mavlink_common.geo import GeoPoint
from sim_vehicles.cli_start import (
    StartRequestError,
    held,
    mission_start_s,
    parse_start_request,
    serve_start,
    start_line,
    start_vehicles,
)
from sim_vehicles.vehicle_config import VehicleConfig


@dataclass
class FakeChild:
    name: str
    eof: bool = False
    is_ready: bool = False
    mission_start_s: float | None = None
    stdin: list[str] = field(default_factory=list)


class Sim:
    """Simulated time: ``wait_for`` runs the scripted events due by the wait's end."""

    def __init__(self) -> None:
        self.t_s = 0.0
        self.events: list[tuple[float, Callable[[], None]]] = []

    def at(self, t_s: float, fn: Callable[[], None]) -> None:
        self.events.append((t_s, fn))
        self.events.sort(key=lambda e: e[0])

    def clock(self) -> float:
        return self.t_s

    def wait_for(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        end = self.t_s + timeout_s
        while not pred():
            if not self.events or self.events[0][0] > end:
                self.t_s = end
                return pred()
            t, fn = self.events.pop(0)
            self.t_s = max(self.t_s, t)
            fn()
        return True


def send(child: FakeChild, line: str) -> None:
    child.stdin.append(line)


def vehicles_answer(sim: Sim, v: FakeChild, t0_s: float) -> Callable[[FakeChild, str], None]:
    """``send`` as the launcher's: sim-vehicles answers a start request 10 ms later."""

    def send_and_answer(child: FakeChild, line: str) -> None:
        send(child, line)
        if child is v:
            sim.at(sim.t_s + 0.01, lambda: setattr(v, "mission_start_s", t0_s))

    return send_and_answer


def test_t0_once_the_last_agent_is_ready_then_handed_to_every_agent() -> None:
    sim, v = Sim(), FakeChild("sim-vehicles")
    agents = [FakeChild("agent_1"), FakeChild("agents_2-3")]
    sim.at(1.0, lambda: setattr(agents[0], "is_ready", True))
    sim.at(7.3, lambda: setattr(agents[1], "is_ready", True))  # a slow host
    got = give_start(agents, v, vehicles_answer(sim, v, 9.84), sim.wait_for, 2.0, 60.0,
                     lambda: False, sim.clock)  # fmt: skip
    assert got == 9.84
    assert v.stdin == [start_request(2.0)] == ['{"start": {"lead_s": 2.0}}']
    assert 7.3 <= sim.t_s <= 7.3 + 0.1 + 0.01 + 1e-9  # asked within one wait of the last ready
    for a in agents:
        assert a.stdin == [mission_start_line(9.84)] == ['{"mission_start_s": 9.84}']


@pytest.mark.parametrize(
    ("script", "why"),
    [
        ({"agent_2": "eof"}, "agent_2 ended before every agent was ready: no t = 0 given"),
        ({"sim-vehicles": "eof"}, "sim-vehicles exited before t = 0"),
        ({"interrupt": True}, "interrupted before t = 0"),
        ({}, "agent_2 not ready for t = 0 after 60 s"),
    ],
)
def test_no_start_when_the_swarm_cannot_fly(script: dict[str, object], why: str) -> None:
    sim, v = Sim(), FakeChild("sim-vehicles")
    agents = [FakeChild("agent_1"), FakeChild("agent_2")]
    stop = {"now": False}
    sim.at(1.0, lambda: setattr(agents[0], "is_ready", True))
    if "agent_2" in script:
        sim.at(3.0, lambda: setattr(agents[1], "eof", True))
    if "sim-vehicles" in script:
        sim.at(3.0, lambda: setattr(v, "eof", True))
    if "interrupt" in script:
        sim.at(3.0, lambda: stop.update(now=True))
    got = give_start(agents, v, send, sim.wait_for, 2.0, 60.0, lambda: stop["now"], sim.clock)
    assert isinstance(got, str) and got.startswith(why)
    assert v.stdin == [] and all(a.stdin == [] for a in agents)  # nothing started
    assert sim.t_s == pytest.approx(60.0 if not script else 3.0, abs=0.11)


def test_vehicles_that_never_answer() -> None:
    sim, v, a = Sim(), FakeChild("sim-vehicles"), FakeChild("agent_1", is_ready=True)
    got = give_start([a], v, send, sim.wait_for, 2.0, 60.0, lambda: False, sim.clock)
    assert got == "sim-vehicles did not answer the start request (see its log)"
    assert len(v.stdin) == 1 and a.stdin == []


def test_start_lines_read_by_both_ends() -> None:
    assert parse_start_request(start_request(2.0)) == 2.0
    assert parse_mission_start(start_line(7.34)) == 7.34  # sim-vehicles' answer
    assert parse_mission_start(mission_start_line(7.34)) == 7.34
    others = ['{"ready": "agent", "vehicle": 1}', '{"mission_start_s": -1}', "7.34", "{x",
              '{"mission_start_s": NaN}', '{"mission_start_s": 1, "vehicle": 2}']  # fmt: skip
    for other in others:
        assert parse_mission_start(other) is None
    with pytest.raises(ValueError, match="lead_s"):
        start_request(math.inf)
    bad = [("{}", 'not {"start": {"lead_s": L}}'),
           ('{"start": {"lead_s": "2"}}', "must be a number"),
           ('{"start": {"lead_s": 99}}', "in [0, 60] s")]  # fmt: skip
    for line, rule in bad:
        with pytest.raises(StartRequestError, match=re.escape(rule)):
            parse_start_request(line)


def test_t0_is_a_step_of_the_reported_clock() -> None:
    # Step 100 of 20 ms, lead 2 s: step 200, 4.0 s; with a boot age, on the reported clock.
    assert mission_start_s(100, 0.02, 0.0, 2.0) == 4.0
    assert mission_start_s(100, 0.02, 3.5, 2.0) == 7.5
    assert mission_start_s(7, 0.02, 0.0, 0.0) == 0.16  # at least one step ahead
    # Whole milliseconds, as an agent reads time_boot_ms / 1000 (step 35: 35 * 0.02 is
    # 0.7000000000000001 in binary, the state's t = 700 / 1000 = 0.7).
    t0 = mission_start_s(0, 0.02, 0.0, 0.7)
    assert t0 == 700 / 1000 == 0.7 and t0 != 35 * 0.02


@dataclass
class FakeVehicle:
    cfg: VehicleConfig
    k: int = 0


def config(sysid: int) -> VehicleConfig:
    a = ("127.0.0.1", 0)
    return VehicleConfig(sysid, (0.0, 0.0, -2.0), GeoPoint(47.0, 8.0, 400.0), a, a, a, a)


def test_sim_vehicles_hold_then_start_every_vehicle_once() -> None:
    cfgs = held([config(1), config(2)])
    assert [c.mission_start_s for c in cfgs] == [math.inf, math.inf]  # disturbances wait
    vehicles = [FakeVehicle(c, k=250) for c in cfgs]
    stdin = io.StringIO(start_request(2.0) + "\n\n" + start_request(1.0) + "\n")
    out = io.StringIO()
    serve_start(vehicles, stdin, out).join(timeout=5)  # type: ignore[arg-type]
    assert out.getvalue() == start_line(7.0) + "\n"  # the second request refused
    assert [v.cfg.mission_start_s for v in vehicles] == [7.0, 7.0]
    assert vehicles[0].cfg == replace(config(1), mission_start_s=7.0)
    assert start_vehicles(vehicles, 0.5) == 5.5  # type: ignore[arg-type]


def test_agents_driver_hands_each_start_line_to_every_slot() -> None:
    posted: list[tuple[object, object]] = []

    class Driver(MissionDriver):
        def post(self, slot: object, event: object) -> None:  # type: ignore[override]
            posted.append((slot, event))

    d = Driver()
    d.slots = ["slot_1", "slot_2"]  # type: ignore[list-item]
    lines = "noise\n" + mission_start_line(4.9) + "\n" + json.dumps({"other": 1}) + "\n"
    read_starts([d], io.StringIO(lines)).join(timeout=5)
    assert [(s, getattr(e, "mission_start_s", None)) for s, e in posted] == [
        ("slot_1", 4.9),
        ("slot_2", 4.9),
    ]


def test_both_ends_refuse_a_start_from_stdin_with_a_fixed_t0(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from mavformation.cli.main import main as mavformation
    from sim_vehicles.cli import main as sim_vehicles

    assert sim_vehicles(["--lockstep", "--start-from-stdin"]) == 2
    assert "--start-from-stdin: lockstep's t = 0 is step 0" in capsys.readouterr().err
    fig9b = str(Path(__file__).resolve().parents[2] / "tools" / "scenarios" / "paper_fig9b.toml")
    for fixed in (["--mission-start-s", "5.5"], ["--lockstep"]):
        rc = mavformation(["agent", fig9b, "--vehicle-id", "1", "--start-from-stdin", *fixed])
        assert rc == 2
        assert "--start-from-stdin: not with --mission-start-s or --lockstep" in (
            capsys.readouterr().err
        )
