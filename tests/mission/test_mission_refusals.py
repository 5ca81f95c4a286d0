"""The mission state machine's refusals and failures (ground start, refused steps, connect
retry, bus failures, hand-back failure, solver fallback, telemetry, output), on the fakes."""

from __future__ import annotations

import logging
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from mavformation.agent.fakes import FakeWorld
from mavformation.agent.mission_protocol import (
    EXIT_HOST,
    EXIT_OK,
    EXIT_VEHICLE,
)
from mavformation.core.mpc import SolveStatus
from mission.flights import STEPS, fly, make_agent, scenario


def test_ground_start_takes_off_to_the_start_then_flies() -> None:
    world, sc = FakeWorld(), scenario('start="ground"')
    a = make_agent(world, sc, 1, mission_start_s=1.5)
    assert fly(world, a) == [EXIT_OK]
    assert a.vehicle.calls == ["connect", "takeoff", "start_offboard", "arm", "hold"]
    first = next(d for d in a.json_lines() if "t_s" in d)
    assert first["pos_enu_m"][2] == pytest.approx(2.0)  # climbed to start_enu_m's z


def test_takeoff_refused_exits_3_and_hands_back() -> None:
    world, sc = FakeWorld(), scenario('start="ground"')
    a = make_agent(world, sc, 1, vehicle={"takeoff_error": "MAV_RESULT_DENIED"})
    assert fly(world, a) == [EXIT_VEHICLE]
    assert a.said("err") == ["agent 1: takeoff refused: MAV_RESULT_DENIED"]
    assert a.vehicle.calls == ["connect", "takeoff", "hold"]


def test_offboard_refused_exits_3() -> None:
    world, sc = FakeWorld(), scenario()
    a = make_agent(world, sc, 1, lockstep=True, vehicle={"engage_error": "OFFBOARD: DENIED"})
    assert fly(world, a) == [EXIT_VEHICLE]
    assert a.said("err") == ["agent 1: vehicle refused offboard/arm: OFFBOARD: DENIED"]


def test_vehicle_not_reached_exits_3_and_never_opens_the_bus() -> None:
    world, sc = FakeWorld(), scenario()
    a = make_agent(world, sc, 1, vehicle={"connect_failures": 1})
    assert fly(world, a) == [EXIT_VEHICLE]
    assert a.said("err") == ["agent 1: vehicle not reached: no HEARTBEAT (fake)"]
    assert a.vehicle.calls == ["connect"] and world.network.present == set()
    assert a.lines == [("err", "agent 1: vehicle not reached: no HEARTBEAT (fake)")]


def test_hosted_connect_is_retried_within_its_timeout() -> None:
    world, sc = FakeWorld(), scenario()
    ok = make_agent(world, sc, 1, retry_connect=True, lockstep=True,
                vehicle={"connect_failures": 2, "connect_takes_s": 3.0})  # fmt: skip
    assert fly(world, ok) == [EXIT_OK]
    assert ok.vehicle.calls[:4] == ["connect", "connect", "connect", "start_offboard"]
    world2 = FakeWorld()
    late = make_agent(world2, sc, 1, retry_connect=True, connect_timeout_s=5.0,
                  vehicle={"connect_failures": 3, "connect_takes_s": 3.0})  # fmt: skip
    assert fly(world2, late) == [EXIT_VEHICLE]
    assert late.vehicle.calls == ["connect", "connect"]  # 2 s left after the first try, then 0


def test_bus_that_cannot_open_exits_1() -> None:
    world, sc = FakeWorld(), scenario()
    a = make_agent(world, sc, 1, bus_error="cannot open zenoh peer session (fake)")
    assert fly(world, a) == [EXIT_HOST]
    assert a.said("err") == ["agent 1: cannot open zenoh peer session (fake)"]
    assert a.vehicle.calls == ["connect"]  # never flown: no hand-back


def test_hand_back_failure_is_logged_and_the_flight_still_counts(
    caplog: pytest.LogCaptureFixture,
) -> None:
    world, sc = FakeWorld(), scenario()
    a = make_agent(world, sc, 1, lockstep=True, vehicle={"hand_back_error": "LOITER: DENIED"})
    with caplog.at_level(logging.WARNING, logger="mavformation.agent"):
        assert fly(world, a) == [EXIT_OK]
    assert "hand-back failed: LOITER: DENIED" in caplog.text


def test_solver_failures_pass_through_as_fallback_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    world, sc = FakeWorld(), scenario()
    a = make_agent(world, sc, 1, lockstep=True)
    mpc = a.mission.agent.mpc
    real = mpc.solve
    calls = [0]

    def flaky(*args: Any) -> Any:
        calls[0] += 1
        res = real(*args)
        return replace(res, status=SolveStatus.FAILED) if calls[0] % 3 == 0 else res

    monkeypatch.setattr(mpc, "solve", flaky)
    assert fly(world, a) == [EXIT_OK]
    done = a.done()
    assert done is not None and done["steps"] == STEPS
    assert a.mission.agent.failures == STEPS // 3
    assert all(math.isfinite(sp.thrust_n) for sp in a.vehicle.setpoints)


def test_telemetry_rows_are_one_per_step(tmp_path: Path) -> None:
    world, sc = FakeWorld(), scenario()
    a = make_agent(world, sc, 1, lockstep=True)
    a.slot.telemetry_path = tmp_path / "agents" / "agent_1.csv"
    assert fly(world, a) == [EXIT_OK]
    rows = a.slot.telemetry_path.read_text().splitlines()
    assert len(rows) == 1 + STEPS and rows[0].startswith("t_s,vehicle,")


def test_a_bus_failure_in_flight_exits_1_after_hand_back() -> None:
    world, sc = FakeWorld(), scenario("duration_s=5.0")
    a = make_agent(world, sc, 1)

    def break_bus() -> None:
        bus = a.mission.bus
        assert bus is not None
        bus.close()

    world.at(0.5, break_bus)
    assert fly(world, a) == [EXIT_HOST]
    assert a.said("err") == ["agent 1: bus of vehicle 1 is closed"]
    assert a.vehicle.calls[-1] == "hold"


def test_a_line_to_a_stream_no_one_reads_is_dropped_not_raised() -> None:
    """The launcher killed with SIGKILL: the agent's stdout pipe has no reader, and the mission
    must still hand back (tests/integration/test_launcher_robustness.py, kill -9)."""
    import io
    import os

    from mavformation.agent.process import write_line

    r, w = os.pipe()
    os.close(r)
    stream = io.TextIOWrapper(io.FileIO(w, "w"), write_through=False)
    write_line(stream, '{"vehicle": 1, "done": true}')  # EPIPE: dropped
    write_line(stream, '{"vehicle": 1, "bus": {}}')  # now /dev/null
    stream.close()
