"""Fixtures for the MAVLink tests: free port blocks, vehicles in-process (a thread running the
Runner) or as a real ``sim-vehicles`` subprocess, and a pymavlink client. Every process and
thread started here is stopped in a ``finally`` (bounded wait, then kill)."""

from __future__ import annotations

import contextlib
import os
import random
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # mavutil speaks MAVLink 2 like the vehicle

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from mavformation.loopback import port_free
from sim_vehicles.geo import GeoPoint  # noqa: E402
from sim_vehicles.runner import Runner  # noqa: E402
from sim_vehicles.vehicle import SimVehicle, VehicleConfig  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
SIM_VEHICLES = [sys.executable, "-m", "sim_vehicles.cli"]
WORLD_REF = GeoPoint(47.397742, 8.545594, 488.0)


@dataclass(frozen=True)
class Ports:
    """A block of free UDP ports, laid out like PX4's (api/api-local/gcs/gcs-local bases)."""

    api_port_base: int
    api_local_base: int
    gcs_port: int
    gcs_local_base: int

    def cli_args(self) -> list[str]:
        return [
            "--api-port-base", str(self.api_port_base),
            "--api-local-base", str(self.api_local_base),
            "--gcs-port", str(self.gcs_port),
            "--gcs-local-base", str(self.gcs_local_base),
        ]  # fmt: skip


def allocate_ports(n_vehicles: int = 3) -> Ports:
    """Four blocks of 10 free ports each, well away from PX4's defaults."""
    for _ in range(200):
        base = random.randrange(30000, 60000, 50)
        if all(port_free(base + off, tcp=False) for off in range(40)):
            return Ports(base, base + 10, base + 20, base + 30)
    raise RuntimeError("no free UDP port block found")


@pytest.fixture
def ports() -> Ports:
    return allocate_ports()


def make_config(i: int, ports: Ports, **kw: Any) -> VehicleConfig:
    """Config of instance ``i`` on the given port block."""
    start = kw.pop("start_world_ned_m", (0.0, 2.0 * i, 0.0))
    return VehicleConfig(
        sysid=kw.pop("sysid", i + 1),
        start_world_ned_m=start,
        world_ref=WORLD_REF,
        api_local=("127.0.0.1", ports.api_local_base + i),
        api_remote=("127.0.0.1", ports.api_port_base + i),
        gcs_local=("127.0.0.1", ports.gcs_local_base + i),
        gcs_remote=("127.0.0.1", ports.gcs_port),
        **kw,
    )


@contextlib.contextmanager
def run_inprocess(configs: list[VehicleConfig]) -> Iterator[list[SimVehicle]]:
    """Vehicles on a Runner thread; stopped and closed on exit."""
    vehicles = [SimVehicle(c, time.monotonic()) for c in configs]
    runner = Runner(vehicles, configs[0].lockstep, configs[0].step_s)
    thread = threading.Thread(target=runner.run, name="sim-vehicles", daemon=True)
    thread.start()
    try:
        yield vehicles
    finally:
        runner.stop()
        thread.join(timeout=5.0)
        runner.close()
        assert not thread.is_alive(), "runner thread did not stop"


@contextlib.contextmanager
def run_subprocess(
    args: list[str], ready_timeout_s: float = 20.0
) -> Iterator[subprocess.Popen[str]]:
    """A real ``sim-vehicles`` process; waits for READY; SIGTERM then kill on exit."""
    proc = subprocess.Popen(
        [*SIM_VEHICLES, *args], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + ready_timeout_s
        assert proc.stdout is not None
        while True:
            line = proc.stdout.readline()
            if "READY" in line:
                break
            if not line or time.monotonic() > deadline:
                raise RuntimeError(
                    f"sim-vehicles did not start: {proc.stderr.read() if proc.stderr else ''}"
                )
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)


class Client:
    """pymavlink client bound on a port (``udpin``): what an agent or a GCS does."""

    def __init__(self, port: int, source_system: int = 250, source_component: int = 191) -> None:
        self.conn: Any = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=source_system,
            source_component=source_component,
        )
        self.mav: Any = self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def recv(self, types: str | list[str] | None = None, timeout: float = 2.0, **match: Any) -> Any:
        """Next message of ``types`` whose fields equal ``match``, within ``timeout`` s, or None."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(type=types, blocking=True, timeout=min(left, 0.2))
            if m is not None and all(getattr(m, k) == v for k, v in match.items()):
                return m

    def wait_heartbeat(self, timeout: float = 3.0) -> Any:
        m = self.recv("HEARTBEAT", timeout)
        assert m is not None, "no HEARTBEAT"
        return m

    def command(self, sysid: int, command: int, *params: float, timeout: float = 2.0) -> Any:
        """COMMAND_LONG and its COMMAND_ACK (None if none arrived)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.mav.command_long_send(sysid, 1, command, 0, *p)
        return self.recv("COMMAND_ACK", timeout, command=command)

    def set_mode_px4(self, sysid: int, main: int, sub: int = 0) -> Any:
        return self.command(sysid, 176, 1.0, float(main), float(sub))  # DO_SET_MODE, custom

    def get_param(self, sysid: int, name: str, timeout: float = 2.0) -> Any:
        self.mav.param_request_read_send(sysid, 1, name.encode(), -1)
        return self.recv("PARAM_VALUE", timeout, param_id=name)


@contextlib.contextmanager
def client(port: int, **kw: Any) -> Iterator[Client]:
    c = Client(port, **kw)
    try:
        yield c
    finally:
        c.close()


@pytest.fixture
def mh() -> Any:
    """The helpers of this conftest as a namespace (test modules cannot import conftest)."""
    import types

    return types.SimpleNamespace(
        Client=Client,
        client=client,
        make_config=make_config,
        run_inprocess=run_inprocess,
        run_subprocess=run_subprocess,
        allocate_ports=allocate_ports,
        REPO=REPO,
    )
