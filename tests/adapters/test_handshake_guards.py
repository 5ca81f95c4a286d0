"""Guards of the agent's handshake (issue 14): a vehicle whose origin is far from the scenario's
world reference is refused before anything is commanded, with the vehicle and the distance in
the message; SIM_* parameters are asked only of sim-vehicles (told by its AUTOPILOT_VERSION
uid), never of a real autopilot. A scripted autopilot on a real UDP socket (127.0.0.1)."""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavformation.adapters.mavlink.handshake import SIM_UID_TAG
from mavformation.adapters.mavlink.link import LinkError, MavlinkLinkConfig, MavlinkVehicleLink
from mavlink_common.geo import GeoPoint, geodetic_from_enu

WORLD = GeoPoint(-23.2108, -45.8761, 600.0)  # the scenarios' default [world] (ITA)
ZURICH = GeoPoint(47.397742, 8.545594, 488.0)  # PX4 SITL's default home


class ScriptedAutopilot:
    """sysid 1: HEARTBEAT at 5 Hz; answers REQUEST_MESSAGE for AUTOPILOT_VERSION (with ``uid``)
    and GPS_GLOBAL_ORIGIN (``origin``), PARAM_REQUEST_READ for MPC_THR_HOVER, ACCEPTED for every
    command; records every parameter name it was asked for."""

    def __init__(self, link_port: int, origin: GeoPoint, uid: int, drop_versions: int = 0) -> None:
        self.dest = ("127.0.0.1", link_port)
        self.origin, self.uid = origin, uid
        self.drop_versions = drop_versions  # AUTOPILOT_VERSION requests lost on the way
        self.asked: list[str] = []
        self.commands: list[int] = []
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.tx, self.rx = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 1, 1)
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.tx), self.dest)
        self.tx.seq = (self.tx.seq + 1) % 256

    def _ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000)

    def _answer(self, m: Any) -> None:
        t = m.get_type()
        if t == "PARAM_REQUEST_READ":
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            self.asked.append(name)
            if name == "MPC_THR_HOVER":
                self.send(mavlink.MAVLink_param_value_message(name.encode(), 0.5, 9, 1, 0))
        elif t == "COMMAND_LONG":
            self.commands.append(m.command)
            self.send(mavlink.MAVLink_command_ack_message(m.command, 0, 0, 0, 245, 191))
            if m.command == mavlink.MAV_CMD_REQUEST_MESSAGE and int(m.param1) == 148:
                if self.drop_versions > 0:
                    self.drop_versions -= 1
                    return
                self.send(
                    mavlink.MAVLink_autopilot_version_message(
                        mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, 0, 0, 0, 0,
                        [0] * 8, [0] * 8, [0] * 8, 0, 0, self.uid,
                    )
                )  # fmt: skip
            if m.command == mavlink.MAV_CMD_REQUEST_MESSAGE and int(m.param1) == 49:
                o = self.origin
                self.send(
                    mavlink.MAVLink_gps_global_origin_message(
                        round(o.lat_deg * 1e7), round(o.lon_deg * 1e7), round(o.alt_m * 1000)
                    )
                )

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 0.2
                self.send(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
                self.send(mavlink.MAVLink_local_position_ned_message(self._ms(), 0, 0, -2, 0, 0, 0))
            try:
                data, _ = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            for m in self.rx.parse_buffer(data) or []:
                self._answer(m)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _connect(
    origin: GeoPoint, uid: int, drop_versions: int = 0, **cfg: Any
) -> tuple[ScriptedAutopilot, Any]:
    port = _free_udp_port()
    link = MavlinkVehicleLink(
        MavlinkLinkConfig(mass_kg=1.0, world_ref=WORLD, listen_port=port, **cfg)
    )
    ap = ScriptedAutopilot(port, origin, uid, drop_versions)
    try:
        return ap, link.connect(timeout_s=10.0)
    except LinkError as exc:
        return ap, exc
    finally:
        link.close()
        ap.close()


def test_an_origin_on_another_continent_is_refused_with_vehicle_and_distance() -> None:
    ap, result = _connect(ZURICH, uid=0)
    assert isinstance(result, LinkError)
    text = str(result)
    # ITA (Brazil) to Zurich: ~9,600 km on the flat-earth map the agent uses; the message
    # says which vehicle, how far and what to do, and names the limit.
    assert text.startswith("vehicle 1: its origin") and " km from the world reference" in text
    km = float(text.split(" is ")[1].split(" km")[0])
    assert 9000 < km < 10500
    assert "max_origin_distance_m = 1000 m" in text and "[world]" in text
    assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in ap.commands
    assert mavlink.MAV_CMD_DO_SET_MODE not in ap.commands


@pytest.mark.parametrize(("east_m", "refused"), [(900.0, False), (1100.0, True)])
def test_the_limit_is_the_configured_distance(east_m: float, refused: bool) -> None:
    origin = geodetic_from_enu(WORLD, east_m, 0.0, 0.0)
    _, result = _connect(origin, uid=0)
    assert isinstance(result, LinkError) == refused, result
    if not refused:
        assert result.origin_offset_enu_m[0] == pytest.approx(east_m, abs=0.5)
    _, wider = _connect(origin, uid=0, max_origin_distance_m=2000.0)
    assert not isinstance(wider, LinkError), wider


def test_sim_parameters_are_asked_only_of_sim_vehicles() -> None:
    near = geodetic_from_enu(WORLD, 3.0, 4.0, 0.0)
    real, info = _connect(near, uid=0x0123_4567_89AB)  # a real autopilot's uid
    assert not isinstance(info, LinkError), info
    assert not info.simulator and not info.lockstep
    assert "MPC_THR_HOVER" in real.asked
    assert not [n for n in real.asked if n.startswith("SIM_")], real.asked
    sim, info = _connect(near, uid=(SIM_UID_TAG << 40) | 1)
    assert not isinstance(info, LinkError), info
    assert info.simulator
    assert {"SIM_LOCKSTEP", "SIM_STEP_MS", "SIM_THR_SEMANTIC"} <= set(sim.asked)


def test_a_lost_autopilot_version_is_asked_again() -> None:
    """A lossy link (the fault relay drops 10 % each way) can lose the request or its answer;
    taking the vehicle for a real autopilot would refuse a simulated disturbance (exit 2)."""
    near = geodetic_from_enu(WORLD, 3.0, 4.0, 0.0)
    sim, info = _connect(near, uid=(SIM_UID_TAG << 40) | 1, drop_versions=2)
    assert not isinstance(info, LinkError), info
    assert info.simulator
    assert sim.drop_versions == 0
    assert {"SIM_LOCKSTEP", "SIM_STEP_MS", "SIM_THR_SEMANTIC"} <= set(sim.asked)
