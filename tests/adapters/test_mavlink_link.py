"""MavlinkVehicleLink against a real ``sim-vehicles`` subprocess on loopback (real UDP, real
pymavlink framing on both sides), plus the pure pieces (geo inverse, parameter encoding, config).

Ports: random free blocks in 24000-29999 (never PX4's defaults). Every process started here is
stopped in a ``finally`` (terminate, wait 5 s, kill). Timing is printed, not asserted, except the
vehicle-loss bound of the spec.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # the test-side mavutil speaks MAVLink 2

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavformation.adapters.mavlink.link import (  # noqa: E402
    AutopilotKind,
    LinkError,
    MavlinkLinkConfig,
    MavlinkVehicleLink,
)
from mavformation.adapters.mavlink.view import decode_param, encode_param  # noqa: E402
from mavformation.agent.ports import AttitudeThrustSetpoint, OwnState  # noqa: E402
from mavformation.core.frames import quat_mul  # noqa: E402
from mavformation.launch.loopback import port_free
from mavlink_common.geo import GeoPoint, enu_from_geodetic, geodetic_from_enu  # noqa: E402
from tests.support.procs import read_ready

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
WORLD = GeoPoint(47.397742, 8.545594, 488.0)  # sim-vehicles' default world reference
START_NED = (3.0, 4.0, -2.0)  # vehicle start, NED metres from the world reference
START_ENU = np.array([4.0, 3.0, 2.0])
MASS_KG, G = 1.0, 9.81
HOVER_PARAM = 0.45  # set on the vehicle before connecting: the link must learn it


# ---------------------------------------------------------------------------- helpers
@dataclass(frozen=True)
class Ports:
    api: int  # the link listens here (vehicle instance 0 sends here)
    api_local: int
    gcs: int
    gcs_local: int

    def args(self) -> list[str]:
        return ["--api-port-base", str(self.api), "--api-local-base", str(self.api_local),
                "--gcs-port", str(self.gcs), "--gcs-local-base", str(self.gcs_local)]  # fmt: skip


def free_ports() -> Ports:
    for _ in range(200):
        base = random.randrange(24000, 29900, 10)
        if all(port_free(base + k, tcp=False) for k in range(4)):
            return Ports(base, base + 1, base + 2, base + 3)
    raise RuntimeError("no free UDP port block in 24000-29999")


@contextlib.contextmanager
def sim(ports: Ports, *extra: str) -> Iterator[subprocess.Popen[str]]:
    """A real ``sim-vehicles --count 1`` process, its ready line awaited; stopped in a finally."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicles.cli", "--count", "1", *ports.args(), *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        read_ready(proc, 20.0)
        yield proc
    finally:
        stop(proc)


def stop(proc: subprocess.Popen[str]) -> str:
    """Terminate (wait 5 s, then kill); returns what is left on stdout."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)
    return proc.stdout.read() if proc.stdout and not proc.stdout.closed else ""


def summary(text: str) -> dict[str, Any]:
    line = next(ln for ln in text.splitlines() if ln.startswith("SUMMARY "))
    return json.loads(line[len("SUMMARY ") :])  # type: ignore[no-any-return]


@contextlib.contextmanager
def open_link(ports: Ports, **kw: Any) -> Iterator[MavlinkVehicleLink]:
    kw.setdefault("world_ref", WORLD)
    link = MavlinkVehicleLink(MavlinkLinkConfig(mass_kg=MASS_KG, listen_port=ports.api, **kw))
    try:
        yield link
    finally:
        link.close()


@contextlib.contextmanager
def gcs_client(ports: Ports) -> Iterator[Any]:
    """mavutil on the vehicle's GCS link (a second, independent view of the vehicle)."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.gcs}", source_system=250)
    try:
        assert conn.wait_heartbeat(timeout=5) is not None
        yield conn
    finally:
        conn.close()


def gcs_param(conn: Any, name: str, value: float | None = None) -> float:
    """Read (or set, then read back) a parameter over the GCS link; integers bytewise."""
    for _ in range(5):
        if value is None:
            conn.mav.param_request_read_send(1, 1, name.encode(), -1)
        else:
            ptype = mavlink.MAV_PARAM_TYPE_REAL32
            conn.mav.param_set_send(1, 1, name.encode(), value, ptype)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if m is not None and m.param_id == name:
                return decode_param(m.param_value, m.param_type, bytewise=True)
    raise AssertionError(f"no PARAM_VALUE {name}")


def q_level(heading_enu_rad: float) -> np.ndarray:
    """Level attitude with body x at ``heading_enu_rad`` (0 = East), q_enu_flu."""
    return np.array([math.cos(heading_enu_rad / 2), 0.0, 0.0, math.sin(heading_enu_rad / 2)])


# The simulated vehicles start facing North (NED yaw 0), which is ENU heading +90 deg; a level
# setpoint at that heading leaves the vehicle's yaw alone (heading 0 would yaw it 90 deg).
HEADING_NORTH = math.pi / 2


def setpoint(own: OwnState, thrust_n: float, q_enu_flu: np.ndarray) -> AttitudeThrustSetpoint:
    return AttitudeThrustSetpoint(own.t_s, thrust_n, q_enu_flu, own.seq)


def fly(link: MavlinkVehicleLink, seconds: float, thrust_n: float, q: np.ndarray) -> list[OwnState]:
    """Answer every state with the same setpoint for ``seconds`` of wall time."""
    states: list[OwnState] = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        own = link.wait_state(0.5)
        if own is not None:
            states.append(own)
            link.send_setpoint(setpoint(own, thrust_n, q))
    return states


def tlog_round_trips(path: Path, own_sysid: int = 245) -> tuple[list[float], list[int]]:
    """From the vehicle's .tlog: for each SET_ATTITUDE_TARGET received from us whose
    time_boot_ms equals a LOCAL_POSITION_NED's, the delay from that state's send to the
    setpoint's arrival at the vehicle [s]; and the echoed time_boot_ms values."""
    log = mavutil.mavlink_connection(str(path), robust_parsing=True)
    sent: dict[int, float] = {}
    delays: list[float] = []
    echoed: list[int] = []
    while (m := log.recv_match(type=["LOCAL_POSITION_NED", "SET_ATTITUDE_TARGET"])) is not None:
        if m.get_type() == "LOCAL_POSITION_NED":
            sent[m.time_boot_ms] = m._timestamp  # the last (re-)send before the answer
        elif m.get_srcSystem() == own_sysid and m.time_boot_ms in sent:
            delays.append(m._timestamp - sent[m.time_boot_ms])
            echoed.append(m.time_boot_ms)
    log.close()
    return delays, echoed


def pct(xs: list[float]) -> str:
    a = np.array(xs) * 1e3
    return f"n={a.size} p50={np.percentile(a, 50):.2f} ms p99={np.percentile(a, 99):.2f} ms"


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

    assert _until(all_counted), link.counters()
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

    assert _until(descending, 3.0), "LAND did not bring the vehicle down"


def test_round_trip_seen_by_the_vehicle(flight: dict[str, Any]) -> None:
    """Vehicle side (its .tlog): LOCAL_POSITION_NED sent -> answering SET_ATTITUDE_TARGET in."""
    out = stop(flight["proc"])
    counts = summary(out)["vehicles"]["1"]
    assert not any(k.startswith("setpoint_") for k in counts), counts  # none rejected
    delays, echoed = tlog_round_trips(flight["tlog"] / "vehicle_1.tlog")
    assert len(delays) > 150 and len(set(echoed)) == len(echoed)
    print(f"real-time round trip at the vehicle: {pct(delays)}")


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
class FakeVehicle:
    """A minimal MAVLink vehicle on a raw socket (sysid 1): HEARTBEAT at 5 Hz, ACCEPTED for
    every COMMAND_LONG, silence for parameters; records what the link sends."""

    def __init__(self, link_port: int) -> None:
        import threading

        self.dest = ("127.0.0.1", link_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, 1, 1)
        self.rx = mavlink.MAVLink(None, 1, 1)
        self.received: list[Any] = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def send(self, msg: Any) -> None:
        with self._lock:
            self.sock.sendto(msg.pack(self.mav), self.dest)
            self.mav.seq = (self.mav.seq + 1) % 256

    def lpos(self, t_ms: int, x: float = 0.0) -> None:
        self.send(mavlink.MAVLink_local_position_ned_message(t_ms, x, 0.5, -2.0, 0.1, 0, 0))

    def of_type(self, mtype: str) -> list[Any]:
        return [m for m in list(self.received) if m.get_type() == mtype]

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 0.2
                self.send(mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3))
            try:
                data, _ = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            for m in self.rx.parse_buffer(data) or []:
                self.received.append(m)
                if m.get_type() == "COMMAND_LONG":
                    self.send(mavlink.MAVLink_command_ack_message(m.command, 0, 0, 0, 245, 191))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()


def _until(pred: Any, timeout_s: float = 2.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > t_end:
            return False
        time.sleep(0.01)
    return True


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
            assert _until(lambda: len(fake.of_type("SET_ATTITUDE_TARGET")) == 1)
            sp = fake.of_type("SET_ATTITUDE_TARGET")[0]
            assert (sp.time_boot_ms, sp.target_system, sp.target_component) == (100, 1, 1)
            assert sp.type_mask == 7 and sp.thrust == pytest.approx(5.0 / (2 * G), rel=1e-6)
            np.testing.assert_allclose(sp.q, q_ned_frd_from_q_enu_flu(q_enu), atol=1e-6)
            assert (sp.get_srcSystem(), sp.get_srcComponent()) == (245, 191)
            fake.lpos(100)  # the same state again (its answer was lost): the link answers again
            assert _until(lambda: len(fake.of_type("SET_ATTITUDE_TARGET")) == 2)
            assert fake.of_type("SET_ATTITUDE_TARGET")[1].time_boot_ms == 100
            assert link.latest_state() is None  # ... and does not hand it to the agent twice
            fake.lpos(140, x=1.0)
            fake.lpos(120)  # late: dropped
            fake.lpos(160, x=2.0)  # supersedes 140, which nobody took
            assert _until(lambda: link.counters().get("superseded", 0) == 1)
            own = link.latest_state()
            assert own is not None and own.t_s == 0.16 and own.seq == 2
            assert own.pos_enu_m[1] == pytest.approx(2.0 + 2.0)
            fake.lpos(5000)
            fake.lpos(20)  # time went back by more than 1 s: a rebooted vehicle, accepted
            assert _until(lambda: link.counters().get("vehicle_time_reset", 0) == 1)
            assert link.wait_state(1.0) is not None
            c = link.counters()
            assert c["duplicate_state_reanswered"] == 1 and c["out_of_order_state"] == 1
            hb = [m for m in fake.of_type("HEARTBEAT") if m.get_srcSystem() == 245]
            assert hb and hb[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
            assert hb[0].autopilot == mavlink.MAV_AUTOPILOT_INVALID
            assert link.status().armed and (link.status().custom_mode >> 16) == 6
        finally:
            fake.close()
