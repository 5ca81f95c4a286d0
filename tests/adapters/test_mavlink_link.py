"""MavlinkVehicleLink against a real ``sim-vehicles`` subprocess on loopback (real UDP, real
pymavlink framing on both sides), plus the pure pieces (geo inverse, parameter encoding, config).

Ports: random free blocks in 24000-29999 (never PX4's defaults). Every process started here is
stopped in a ``finally`` (terminate, wait 5 s, kill). Timing is printed, not asserted, except the
vehicle-loss bound of the spec.
"""

from __future__ import annotations

import math
import os
import socket
import time
from collections.abc import Iterator
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # the test-side mavutil speaks MAVLink 2

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavformation.adapters.mavlink.link import (  # noqa: E402
    AutopilotKind,
    MavlinkLinkConfig,
    MavlinkVehicleLink,
)
from mavformation.adapters.mavlink.view import decode_param, encode_param  # noqa: E402
from mavformation.core.frames import quat_mul  # noqa: E402
from mavlink_common.geo import enu_from_geodetic, geodetic_from_enu  # noqa: E402
from tests.support.vehicle_link import (  # noqa: E402
    HEADING_NORTH,
    HOVER_PARAM,
    MASS_KG,
    START_ENU,
    START_NED,
    WORLD,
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


# ---------------------------------------------------------------------------- pure pieces
def test_geo_inverse_of_the_simulators_flat_earth() -> None:
    from mavlink_common.geo import GeoPoint as SimGeo
    from mavlink_common.geo import offset

    for n, e, d in [(3.0, 4.0, 0.0), (-250.0, 800.0, -12.0), (0.0, 0.0, 5.0)]:
        g = offset(SimGeo(WORLD.lat_deg, WORLD.lon_deg, WORLD.alt_m), n, e, d)
        enu = enu_from_geodetic(WORLD, g)
        np.testing.assert_allclose(enu, [e, n, -d], atol=1e-6)
        back = geodetic_from_enu(WORLD, *enu)
        assert math.isclose(back.lat_deg, g.lat_deg, abs_tol=1e-12)
        assert math.isclose(back.lon_deg, g.lon_deg, abs_tol=1e-12)


def test_param_encoding_bytewise_and_c_cast() -> None:
    from sim_vehicles.autopilot.param_table import PARAM_TYPE_INT32, ParamSpec, encode_wire_value

    spec = ParamSpec("X", PARAM_TYPE_INT32, 0, -1e9, 1e9, "")
    for v in (0, 1, 2, 8, 20, -5, 475_000_000):
        wire = encode_wire_value(spec, v)
        assert encode_param(v, PARAM_TYPE_INT32, bytewise=True) == wire or math.isnan(wire)
        assert decode_param(wire, PARAM_TYPE_INT32, bytewise=True) == v
        assert decode_param(float(v), PARAM_TYPE_INT32, bytewise=False) == v
    assert decode_param(0.45, mavlink.MAV_PARAM_TYPE_REAL32, bytewise=True) == 0.45


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="exactly one of world_ref"):
        MavlinkLinkConfig(mass_kg=1.0)
    with pytest.raises(ValueError, match="hover_thrust_norm"):
        MavlinkLinkConfig(mass_kg=1.0, world_ref=WORLD, hover_thrust_norm=1.5)
    with pytest.raises(ValueError, match="mass_kg"):
        MavlinkLinkConfig(mass_kg=0.0, origin_offset_enu_m=(0, 0, 0))
    assert MavlinkLinkConfig.for_instance(3, mass_kg=1.0, world_ref=WORLD).listen_port == 14543


# ---------------------------------------------------------------------------- real time, PX4
@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """One in-air vehicle at START_NED with MPC_THR_HOVER = 0.45, and a connected link."""
    ports = free_ports()
    tlog = tmp_path_factory.mktemp("tlog")
    start = ",".join(str(c) for c in START_NED)
    with sim(ports, "--in-air", "--start-positions", start, "--tlog", str(tlog)) as proc:
        with gcs_client(ports) as gcs:
            assert gcs_param(gcs, "MPC_THR_HOVER", HOVER_PARAM) == pytest.approx(HOVER_PARAM)
            with open_link(ports, vehicle_sysid=1) as link:
                t0 = time.monotonic()
                info = link.connect(timeout_s=10.0)
                print(f"\nconnect took {time.monotonic() - t0:.2f} s")
                yield {"link": link, "info": info, "proc": proc, "tlog": tlog, "gcs": gcs}


def test_connect_learns_thrust_scale_and_origin(flight: dict[str, Any]) -> None:
    info, link = flight["info"], flight["link"]
    assert info.kind is AutopilotKind.PX4 and info.sysid == 1
    assert info.hover_source == "MPC_THR_HOVER"
    assert info.hover_thrust_norm == pytest.approx(HOVER_PARAM, rel=1e-6)
    assert info.max_thrust_n == pytest.approx(MASS_KG * G / HOVER_PARAM, rel=1e-6)
    assert info.param_bytewise and not info.lockstep
    assert info.lpos_interval_result == "MAV_RESULT_ACCEPTED"
    assert info.origin_source == "GPS_GLOBAL_ORIGIN"
    # the vehicle's origin is the ground below its start: world ENU (E=4, N=3, U=0)
    np.testing.assert_allclose(info.origin_offset_enu_m, [4.0, 3.0, 0.0], atol=0.01)
    own = link.wait_state(1.0)
    assert own is not None
    np.testing.assert_allclose(own.pos_enu_m, START_ENU, atol=0.01)
    np.testing.assert_allclose(own.vel_enu_m_s, 0.0, atol=1e-3)
    later = link.wait_state(1.0)
    assert later is not None and later.seq > own.seq and later.t_s > own.t_s
    assert link.vehicle_alive()


def test_malformed_datagrams_are_counted_and_harmless(flight: dict[str, Any]) -> None:
    link: MavlinkVehicleLink = flight["link"]
    port = link.cfg.listen_port
    stranger = mavlink.MAVLink(None, 77, 1)  # another system
    good = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(stranger)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = (60000).to_bytes(3, "little")  # message id nobody knows
    vehicle_nan = mavlink.MAVLink(None, 1, 1)  # a forged state from the vehicle's sysid
    nan_state = mavlink.MAVLink_local_position_ned_message(1, math.nan, 0, 0, 0, 0, 0)
    datagrams = [b"hello, not mavlink", good, bytes(bad_crc), good[:9], bytes(unknown),
                 nan_state.pack(vehicle_nan), b"\xfd"]  # fmt: skip
    before = link.counters()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for d in datagrams:
            s.sendto(d, ("127.0.0.1", port))
    finally:
        s.close()
    kinds = ("bad_prefix", "other_sysid", "bad_crc", "truncated_frame", "unknown_msgid",
             "nonfinite_state")  # fmt: skip

    def all_counted() -> bool:
        c = link.counters()
        return all(c.get(kind, 0) > before.get(kind, 0) for kind in kinds)

    assert until(all_counted), link.counters()
    assert link.vehicle_alive()
    own = link.wait_state(1.0)
    assert own is not None and np.all(np.isfinite(own.pos_enu_m))


def test_invalid_setpoints_are_never_sent(flight: dict[str, Any]) -> None:
    link: MavlinkVehicleLink = flight["link"]
    own = link.wait_state(1.0)
    assert own is not None
    sent = link.counters().get("setpoints_sent", 0)
    link.send_setpoint(setpoint(own, math.nan, q_level(0.0)))
    link.send_setpoint(setpoint(own, 9.81, np.array([math.nan, 0, 0, 1.0])))
    link.send_setpoint(setpoint(own, 9.81, np.zeros(4)))
    c = link.counters()
    assert c["setpoint_invalid"] == 3 and c.get("setpoints_sent", 0) == sent


def test_offboard_hover_holds_within_5_cm(flight: dict[str, Any]) -> None:
    link: MavlinkVehicleLink = flight["link"]
    hover_q = q_level(HEADING_NORTH)
    q_now = link.attitude_q_enu_flu()
    assert q_now is not None and abs(abs(float(np.dot(q_now, hover_q))) - 1.0) < 1e-3
    own = link.wait_state(1.0)
    assert own is not None
    hover = setpoint(own, MASS_KG * G, hover_q)
    link.start_offboard(hover)
    link.arm(hover)  # --in-air: already armed, accepted
    st = link.status()
    assert st.armed and (st.custom_mode >> 16) & 0xFF == 6  # OFFBOARD in the HEARTBEAT
    states = fly(link, 3.0, MASS_KG * G, hover_q)
    assert len(states) > 100  # ~50 Hz
    dev = max(float(np.linalg.norm(s.pos_enu_m - START_ENU)) for s in states)
    print(f"hover: {len(states)} states, max deviation {dev * 100:.2f} cm")
    assert dev < 0.05
    lat = link.latency_stats()
    print(f"link latency (state in -> setpoint out): n={lat['n']:.0f} "
          f"p50={lat['p50_ms']:.3f} ms p99={lat['p99_ms']:.3f} ms")  # fmt: skip


def test_east_tilt_accelerates_east(flight: dict[str, Any]) -> None:
    link: MavlinkVehicleLink = flight["link"]
    tilt = math.radians(3.0)
    q_tilt_east = np.array([math.cos(tilt / 2), 0.0, math.sin(tilt / 2), 0.0])  # about +North
    q = quat_mul(q_tilt_east, q_level(HEADING_NORTH))
    states = fly(link, 1.0, MASS_KG * G / math.cos(tilt), q)
    d = states[-1].pos_enu_m - states[0].pos_enu_m
    v = states[-1].vel_enu_m_s
    print(f"east tilt 3 deg for 1 s: displacement {d.round(3)}, velocity {v.round(3)}")
    assert d[0] > 0.1 and v[0] > 0.2  # ~ g tan(3 deg) = 0.51 m/s^2
    assert abs(d[1]) < 0.02
    # The airframe itself loses ~0.07 m/s of climb rate in the first 0.1 s of a 3 deg attitude
    # step (its mixer trades collective for torque); the link adds nothing to that.
    assert abs(d[2]) < 0.1
    fly(link, 0.3, MASS_KG * G, q_level(HEADING_NORTH))


def test_hold_and_land_hand_back(flight: dict[str, Any]) -> None:
    link: MavlinkVehicleLink = flight["link"]
    link.hold()
    st = link.status()
    assert (st.custom_mode >> 16) & 0xFF == 4 and (st.custom_mode >> 24) & 0xFF == 3
    link.land()
    st = link.status()
    assert (st.custom_mode >> 16) & 0xFF == 4 and (st.custom_mode >> 24) & 0xFF == 6
    own = link.wait_state(1.0)
    assert own is not None

    def descending() -> bool:
        later = link.wait_state(1.0)
        return later is not None and later.pos_enu_m[2] < own.pos_enu_m[2] - 0.05

    assert until(descending, 3.0), "LAND did not bring the vehicle down"


def test_round_trip_seen_by_the_vehicle(flight: dict[str, Any]) -> None:
    """Vehicle side (its .tlog): LOCAL_POSITION_NED sent -> answering SET_ATTITUDE_TARGET in."""
    out = stop(flight["proc"])
    counts = summary(out)["vehicles"]["1"]
    assert not any(k.startswith("setpoint_") for k in counts), counts  # none rejected
    delays, echoed = tlog_round_trips(flight["tlog"] / "vehicle_1.tlog")
    assert len(delays) > 150 and len(set(echoed)) == len(echoed)
    print(f"real-time round trip at the vehicle: {pct(delays)}")
