"""MavlinkVehicleLink, other paths: lockstep, the ArduPilot and third-party autopilots, another
sysid, vehicle loss, and the wire format against a fake vehicle on a raw socket.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # the test-side mavutil speaks MAVLink 2

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavformation.adapters.mavlink.link import (  # noqa: E402
    AutopilotKind,
    LinkError,
)
from mavformation.agent.ports import AttitudeThrustSetpoint  # noqa: E402
from tests.support.vehicle_link import (  # noqa: E402
    HEADING_NORTH,
    MASS_KG,
    FakeVehicle,
    G,
    fly,
    free_ports,
    gcs_client,
    gcs_param,
    open_link,
    pct,
    q_level,
    setpoint,
    sim,
    stop,
    summary,
    tlog_round_trips,
    until,
)

pytestmark = pytest.mark.integration


# ---------------------------------------------------------------------------- lockstep
def test_lockstep_one_step_per_answer(tmp_path: Path) -> None:
    ports = free_ports()
    n_steps = 150
    args = ("--in-air", "--lockstep", "--lockstep-timeout", "30", "--tlog", str(tmp_path))
    with sim(ports, *args) as proc, open_link(ports) as link:
        info = link.connect(timeout_s=10.0)
        assert info.lockstep and info.step_ms == 20
        first = link.wait_state(1.0)
        assert first is not None and first.seq == 0 and first.t_s == 0.0
        hover = setpoint(first, MASS_KG * G, q_level(HEADING_NORTH))
        link.start_offboard(hover)  # its stream answers no state: time must not move
        link.arm(hover)
        assert link.wait_state(0.3) is None  # still step 0 (re-sends are not new states)
        link.send_setpoint(hover)
        t0 = time.monotonic()
        prev = first
        for _ in range(n_steps - 1):
            own = link.wait_state(2.0)
            assert own is not None
            assert own.seq == prev.seq + 1 and round(own.t_s * 1000) == round(prev.t_s * 1000) + 20
            link.send_setpoint(setpoint(own, MASS_KG * G, q_level(HEADING_NORTH)))
            prev = own
        wall = time.monotonic() - t0
        own = link.wait_state(2.0)
        assert own is not None and own.seq == n_steps
        np.testing.assert_allclose(own.pos_enu_m, first.pos_enu_m, atol=1e-3)
        rtf = n_steps * 0.02 / wall
        print(f"\nlockstep: {n_steps} steps in {wall:.3f} s wall = {rtf:.1f}x real time")
        print(f"link counters {link.counters()}")
        out = stop(proc)
    counts = summary(out)["vehicles"]["1"]
    assert counts["steps"] == n_steps and "lockstep_miss" not in counts, counts
    delays, echoed = tlog_round_trips(tmp_path / "vehicle_1.tlog")
    assert sorted(set(echoed)) == [20 * k for k in range(n_steps)]  # every state answered
    print(f"lockstep round trip at the vehicle: {pct(delays)}")


# ---------------------------------------------------------------------------- other paths
def test_ardupilot_path_sets_real_thrust_and_hovers() -> None:
    """autopilot='ardupilot' on sim-vehicles: MOT_THST_HOVER, SIM_THR_SEMANTIC -> 2 (real
    thrust, the emulation of GUID_OPTIONS bit 3), and a hover flown with that meaning."""
    ports = free_ports()
    with sim(ports, "--in-air") as _proc, gcs_client(ports) as gcs:
        assert gcs_param(gcs, "SIM_THR_SEMANTIC", 1) == 1  # ArduPilot's default: climb rate
        with open_link(ports, autopilot="ardupilot") as link:
            info = link.connect(timeout_s=10.0)
            assert info.kind is AutopilotKind.ARDUPILOT and info.hover_source == "MOT_THST_HOVER"
            assert "real thrust" in info.thrust_semantic
            assert gcs_param(gcs, "SIM_THR_SEMANTIC") == 2
            own = link.wait_state(1.0)
            assert own is not None
            hover_q = q_level(HEADING_NORTH)
            hover = setpoint(own, MASS_KG * G, hover_q)
            try:
                link.start_offboard(hover)
            except LinkError as exc:  # sim-vehicles flies PX4 modes only: enter them by hand
                assert "UNSUPPORTED" in str(exc)
                gcs.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
                for _ in range(10):  # keep streaming while OFFBOARD is entered
                    fly(link, 0.05, MASS_KG * G, hover_q)
            states = fly(link, 2.0, MASS_KG * G, hover_q)
            assert (link.status().custom_mode >> 16) & 0xFF == 6
            dev = max(float(np.linalg.norm(s.pos_enu_m - own.pos_enu_m)) for s in states)
            assert dev < 0.05, dev


def test_ardupilot_guided_nogps_mode() -> None:
    """A vehicle reporting ArduPilot (ArduCopter mode numbers): the link detects it, sets real
    thrust semantics, enters GUIDED_NOGPS (custom mode 20) and hovers; hold() hands back in
    BRAKE (a hold that needs no pilot: LOITER would read the throttle stick)."""
    ports = free_ports()
    with sim(ports, "--in-air", "--autopilot", "ardupilot") as _proc, open_link(ports) as link:
        info = link.connect(timeout_s=10.0)
        assert info.kind is AutopilotKind.ARDUPILOT and info.heartbeat_autopilot == 3
        own = link.wait_state(1.0)
        assert own is not None
        hover_q = q_level(HEADING_NORTH)
        link.start_offboard(setpoint(own, MASS_KG * G, hover_q))
        assert link.status().custom_mode == 20
        states = fly(link, 2.0, MASS_KG * G, hover_q)
        dev = max(float(np.linalg.norm(s.pos_enu_m - own.pos_enu_m)) for s in states)
        assert dev < 0.05, dev
        link.hold()
        assert link.status().custom_mode == 17  # BRAKE


def test_third_party_overrides_generic_autopilot() -> None:
    """HEARTBEAT autopilot GENERIC -> PX4-style; hover thrust and origin from the config."""
    ports = free_ports()
    with sim(ports, "--in-air", "--autopilot", "generic", "--start-positions", "0,0,-3") as _p:
        offset = (10.0, -20.0, 1.5)
        with open_link(ports, world_ref=None, origin_offset_enu_m=offset,
                       hover_thrust_norm=0.5) as link:  # fmt: skip
            info = link.connect(timeout_s=10.0)
            assert info.kind is AutopilotKind.PX4 and info.heartbeat_autopilot == 0
            assert info.hover_source == "config" and info.max_thrust_n == pytest.approx(2 * G)
            assert info.origin_source == "config" and info.origin is None
            own = link.wait_state(1.0)
            assert own is not None
            np.testing.assert_allclose(own.pos_enu_m, [10.0, -20.0, 4.5], atol=1e-6)


def test_other_sysid_is_ignored() -> None:
    ports = free_ports()
    with (
        sim(ports, "--in-air", "--base-sysid", "7") as _p,
        open_link(ports, vehicle_sysid=1) as link,
    ):
        with pytest.raises(LinkError, match="no HEARTBEAT from vehicle 1"):
            link.connect(timeout_s=1.5)
        assert link.counters()["other_sysid"] > 10


def test_vehicle_kill_detected_within_bound() -> None:
    ports = free_ports()
    timeout_s = 1.5
    with sim(ports, "--in-air") as proc, open_link(ports, heartbeat_timeout_s=timeout_s) as link:
        link.connect(timeout_s=10.0)
        assert link.vehicle_alive()
        proc.kill()
        proc.wait(timeout=5.0)
        t_kill = time.monotonic()
        while link.vehicle_alive():
            assert time.monotonic() - t_kill < timeout_s + 0.5, "vehicle loss not detected"
            time.sleep(0.02)
        print(f"\nvehicle loss detected {time.monotonic() - t_kill:.2f} s after the kill")
        link.send_setpoint(AttitudeThrustSetpoint(0.0, G, q_level(0.0), -1))  # nothing raised


# ---------------------------------------------------------------------------- wire details
def test_wire_format_duplicates_order_and_our_heartbeat() -> None:
    from mavformation.core.frames import q_ned_frd_from_q_enu_flu

    ports = free_ports()
    offset = (1.0, 2.0, 3.0)
    with open_link(ports, world_ref=None, origin_offset_enu_m=offset, hover_thrust_norm=0.5,
                   vehicle_sysid=1, optional_param_timeout_s=0.2) as link:  # fmt: skip
        fake = FakeVehicle(ports.api)
        try:
            fake.lpos(100)
            info = link.connect(timeout_s=5.0)
            assert info.max_thrust_n == pytest.approx(2 * G) and not info.lockstep
            own = link.latest_state()
            assert own is not None and own.t_s == 0.1 and own.seq == 0
            np.testing.assert_allclose(own.pos_enu_m, [1.5, 2.0, 5.0], atol=1e-6)  # E, N, U
            np.testing.assert_allclose(own.vel_enu_m_s, [0.0, 0.1, 0.0], atol=1e-6)
            tilt = math.radians(3.0)
            q_enu = np.array([math.cos(tilt / 2), 0.0, math.sin(tilt / 2), 0.0])
            link.send_setpoint(AttitudeThrustSetpoint(own.t_s, 5.0, q_enu, own.seq))
            assert until(lambda: len(fake.of_type("SET_ATTITUDE_TARGET")) == 1)
            sp = fake.of_type("SET_ATTITUDE_TARGET")[0]
            assert (sp.time_boot_ms, sp.target_system, sp.target_component) == (100, 1, 1)
            assert sp.type_mask == 7 and sp.thrust == pytest.approx(5.0 / (2 * G), rel=1e-6)
            np.testing.assert_allclose(sp.q, q_ned_frd_from_q_enu_flu(q_enu), atol=1e-6)
            assert (sp.get_srcSystem(), sp.get_srcComponent()) == (245, 191)
            fake.lpos(100)  # the same state again (its answer was lost): the link answers again
            assert until(lambda: len(fake.of_type("SET_ATTITUDE_TARGET")) == 2)
            assert fake.of_type("SET_ATTITUDE_TARGET")[1].time_boot_ms == 100
            assert link.latest_state() is None  # ... and does not hand it to the agent twice
            fake.lpos(140, x=1.0)
            fake.lpos(120)  # late: dropped
            fake.lpos(160, x=2.0)  # supersedes 140, which nobody took
            assert until(lambda: link.counters().get("superseded", 0) == 1)
            own = link.latest_state()
            assert own is not None and own.t_s == 0.16 and own.seq == 2
            assert own.pos_enu_m[1] == pytest.approx(2.0 + 2.0)
            fake.lpos(5000)
            fake.lpos(20)  # time went back by more than 1 s: a rebooted vehicle, accepted
            assert until(lambda: link.counters().get("vehicle_time_reset", 0) == 1)
            assert link.wait_state(1.0) is not None
            c = link.counters()
            assert c["duplicate_state_reanswered"] == 1 and c["out_of_order_state"] == 1
            hb = [m for m in fake.of_type("HEARTBEAT") if m.get_srcSystem() == 245]
            assert hb and hb[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
            assert hb[0].autopilot == mavlink.MAV_AUTOPILOT_INVALID
            assert link.status().armed and (link.status().custom_mode >> 16) == 6
        finally:
            fake.close()
