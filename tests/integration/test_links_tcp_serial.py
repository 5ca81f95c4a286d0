"""The agent's MAVLink link over TCP and over a serial line (issue 14): a real ``sim-vehicles``
process serving its API link as a TCP server (``--api-url tcpin://``, as ArduPilot SITL's 5760)
or on a pseudo-terminal (``--api-url serial://``), and MavlinkVehicleLink connecting with
``tcp://`` / ``serial://``: connect, OFFBOARD, arm, hover on the agent's setpoints. The serial
line is two pseudo-terminal pairs joined by a relay thread of the test, which then pulls the
cable: the agent must see its vehicle lost, the vehicle must fail safe on its own, and nobody
may raise."""

from __future__ import annotations

import contextlib
import os
import pty
import select
import socket
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Iterator

import numpy as np
import pytest

from mavformation.adapters.mavlink.link import MavlinkLinkConfig, MavlinkVehicleLink
from mavformation.agent.ports import AttitudeThrustSetpoint
from mavlink_common.geo import GeoPoint

pytestmark = pytest.mark.integration
WORLD = GeoPoint(47.397742, 8.545594, 488.0)
Q_NORTH = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
HOVER_N = 9.81  # m g of the default 1 kg vehicle
# A hover on the agent's constant setpoint drifts only by what the vehicle's own transients
# give: the sim's in-air start is trimmed (docs/mavlink.md), so 10 cm in 2 s is a failure.
HOVER_DRIFT_M = 0.1


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _free_udp_port_pair() -> int:
    for _ in range(100):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a:
            a.bind(("127.0.0.1", 0))
            port = int(a.getsockname()[1])
            if port >= 65535:
                continue
            try:
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
                    b.bind(("127.0.0.1", port + 1))
            except OSError:
                continue
            return port
    raise RuntimeError("no free UDP port pair")


@contextlib.contextmanager
def sim_vehicle(api_url: str) -> Iterator[subprocess.Popen[str]]:
    """One in-air sim-vehicles process serving its API link on ``api_url``; always stopped."""
    gcs = _free_udp_port_pair()  # its GCS link, unused here, on free loopback ports
    cmd = [
        sys.executable, "-m", "sim_vehicles.cli", "--count", "1", "--in-air", "--common-origin",
        "--home-lat", str(WORLD.lat_deg), "--home-lon", str(WORLD.lon_deg),
        "--home-alt", str(WORLD.alt_m), "--api-url", api_url,
        "--gcs-port", str(gcs), "--gcs-local-base", str(gcs + 1), "--exit-with-parent",
    ]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: list[str] = []
    ready = threading.Event()

    def read() -> None:  # every line, so that the pipe never fills
        assert p.stdout is not None
        for line in p.stdout:
            seen.append(line)
            if "ready" in line.lower():
                ready.set()
        ready.set()  # EOF: the process is gone

    threading.Thread(target=read, daemon=True).start()
    try:
        if not ready.wait(20.0) or p.poll() is not None:
            pytest.fail(f"sim-vehicles did not get ready: {''.join(seen)}")
        yield p
    finally:
        p.terminate()
        try:
            p.wait(5.0)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _link(url: str) -> MavlinkVehicleLink:
    return MavlinkVehicleLink(MavlinkLinkConfig(mass_kg=1.0, world_ref=WORLD, url=url))


def _hover(link: MavlinkVehicleLink, seconds: float) -> tuple[int, float]:
    """Fly the hover setpoint on every state for ``seconds``: (states, max drift m)."""
    own = link.wait_state(2.0)
    assert own is not None
    p0 = own.pos_enu_m.copy()
    n, drift = 0, 0.0
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        own = link.wait_state(0.5)
        if own is not None:
            n += 1
            drift = max(drift, float(np.linalg.norm(own.pos_enu_m - p0)))
            link.send_setpoint(AttitudeThrustSetpoint(own.t_s, HOVER_N, Q_NORTH, own.seq))
    return n, drift


def _take_offboard(link: MavlinkVehicleLink) -> None:
    link.connect(timeout_s=15.0)
    own = link.wait_state(2.0)
    assert own is not None
    hover = AttitudeThrustSetpoint(own.t_s, HOVER_N, Q_NORTH, own.seq)
    link.start_offboard(hover)
    link.arm(hover)
    st = link.status()
    assert st.armed and (st.custom_mode >> 16) & 0xFF == 6  # PX4 main mode OFFBOARD


def test_agent_flies_sim_vehicles_over_tcp() -> None:
    port = _free_tcp_port()
    with sim_vehicle(f"tcpin://127.0.0.1:{port}"):
        link = _link(f"tcp://127.0.0.1:{port}")
        try:
            _take_offboard(link)
            n, drift = _hover(link, 2.0)
            # 50 Hz LOCAL_POSITION_NED for 2 s: 100 states; a link that lost half is broken.
            assert n > 50 and drift < HOVER_DRIFT_M, (n, drift)
            c = link.counters()
            assert not {k for k in c if k.startswith("bad_") or k == "truncated_frame"}, c
        finally:
            link.close()


class PtyCable:
    """Two pseudo-terminal pairs joined by a relay thread: a serial cable that can be pulled."""

    def __init__(self) -> None:
        self._a_master, a_slave = pty.openpty()
        self._b_master, b_slave = pty.openpty()
        for fd in (self._a_master, self._b_master, a_slave, b_slave):
            tty.setraw(fd)
        self.vehicle_end, self.agent_end = os.ttyname(a_slave), os.ttyname(b_slave)
        self._slaves = (a_slave, b_slave)  # held open so that the devices exist until pulled
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._relay, daemon=True)
        self._thread.start()

    def _relay(self) -> None:
        pair = {self._a_master: self._b_master, self._b_master: self._a_master}
        while not self._stop.is_set():
            ready, _, _ = select.select(list(pair), [], [], 0.1)
            for fd in ready:
                try:
                    os.write(pair[fd], os.read(fd, 4096))
                except OSError:
                    return

    def pull(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for fd in (self._a_master, self._b_master, *self._slaves):
            with contextlib.suppress(OSError):
                os.close(fd)


def test_agent_flies_sim_vehicles_over_a_serial_line_and_survives_the_cable_pulled() -> None:
    pytest.importorskip("serial")
    cable = PtyCable()
    try:
        with sim_vehicle(f"serial://{cable.vehicle_end}:921600") as proc:
            link = _link(f"serial://{cable.agent_end}:921600")
            try:
                _take_offboard(link)
                n, drift = _hover(link, 2.0)
                assert n > 50 and drift < HOVER_DRIFT_M, (n, drift)
                cable.pull()
                t_pull = time.monotonic()
                # The agent's heartbeat timeout (3 s) declares the vehicle lost; the link must
                # report the device gone meanwhile instead of raising.
                deadline = t_pull + 10.0
                while link.status().alive and time.monotonic() < deadline:
                    link.wait_state(0.2)
                assert not link.status().alive, (
                    "the agent still sees a vehicle behind a pulled cable"
                )
                assert link.counters().get("link_lost", 0) == 1, link.counters()
                assert proc.poll() is None, "the vehicle process died when its cable was pulled"
            finally:
                link.close()
    finally:
        cable.pull()
