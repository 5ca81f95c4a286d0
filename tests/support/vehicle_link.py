"""The agent's MAVLink link against a real ``sim-vehicles`` subprocess: ports, the process,
the link, a GCS client, level attitudes and a flight loop, the vehicle's tlog round trips, and
a minimal fake vehicle on a raw socket (tests/adapters/test_mavlink_link*.py)."""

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
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavformation.adapters.mavlink.link import (  # noqa: E402
    MavlinkLinkConfig,
    MavlinkVehicleLink,
)
from mavformation.adapters.mavlink.view import decode_param  # noqa: E402
from mavformation.agent.ports import AttitudeThrustSetpoint, OwnState  # noqa: E402
from mavformation.launch.loopback import port_free
from mavlink_common.geo import GeoPoint  # noqa: E402
from tests.support.procs import read_ready  # noqa: E402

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


def until(pred: Any, timeout_s: float = 2.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > t_end:
            return False
        time.sleep(0.01)
    return True
