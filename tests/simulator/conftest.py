"""Fixtures for the MAVLink tests: free port blocks, vehicles in-process (a thread running the
Runner) or as a real ``sim-vehicles`` subprocess, and a pymavlink client. Every process and
thread started here is stopped in a ``finally`` (bounded wait, then kill)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # mavutil speaks MAVLink 2 like the vehicle

import pytest  # noqa: E402

from mavlink_common.geo import GeoPoint  # noqa: E402
from sim_vehicles.runner import Runner  # noqa: E402
from sim_vehicles.vehicle import SimVehicle
from sim_vehicles.vehicle_config import VehicleConfig  # noqa: E402
from tests.support.mavlink import Client, client  # noqa: E402
from tests.support.ports import PortBlock, random_block  # noqa: E402
from tests.support.procs import sim_vehicles, wait_until  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
WORLD_REF = GeoPoint(47.397742, 8.545594, 488.0)


Ports = PortBlock  # API, API-local, GCS, GCS-local bases (tests/support/ports.py)


def allocate_ports(n_vehicles: int = 3) -> Ports:
    """A free block of ports (up to 10 vehicles), well away from PX4's defaults."""
    if n_vehicles > 10:
        raise ValueError(f"a port block holds 10 vehicles, not {n_vehicles}")
    return random_block()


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
    """A real ``sim-vehicles`` process, its ready line awaited; stopped on exit."""
    with sim_vehicles(*args, ready_timeout_s=ready_timeout_s) as proc:
        yield proc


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
        wait_until=wait_until,
        REPO=REPO,
    )
