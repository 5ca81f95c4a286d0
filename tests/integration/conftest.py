"""Shared pieces of the integration tests: real processes (sim-vehicles, agents, Zenoh routers),
real UDP and real Zenoh, on 127.0.0.1 (or in network namespaces the test makes itself).

Every test takes its own block of 100 ports (tests/support/ports.py, ``port_block(k)``: 25000 +
100 k unless busy), never the PX4 defaults, so the tests neither clash with each other nor with a
running ``make swarm``. Every process a test starts goes through ``Procs`` (tests/support/
procs.py), whose ``stop_all`` the test calls in a ``finally``: SIGTERM to the process group (agents
first, so they hand their vehicles back, then vehicles and routers), a 5 s wait, then SIGKILL.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import threading
import time
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavformation.adapters.zenoh import wire  # noqa: E402
from mavformation.launch.swarm import vehicle_spec  # noqa: E402
from mavformation.scenario.schema import Scenario  # noqa: E402
from tests.support import offline_twin, run_dir  # noqa: E402
from tests.support import ports as support_ports  # noqa: E402
from tests.support import procs as support_procs  # noqa: E402
from tests.support.offline_twin import (  # noqa: E402, F401 (fixtures: pytest finds them here)
    PROFILE,
    offline_fig9b,
    offline_fig9b_exact,
)
from tests.support.ports import PortBlock  # noqa: E402
from tests.support.procs import PY, REPO, STOP_WAIT_S  # noqa: E402

PX4_OFFBOARD = 6  # PX4 main mode in HEARTBEAT.custom_mode >> 16
PX4_AUTO, PX4_LOITER = 4, 3  # AUTO.LOITER: the offboard-loss hold (COM_OBL_ACT = 0)
EXIT_VEHICLE = 3  # mavformation agent: vehicle lost or refused (agent_process.py)
# Profile, offline twins and the lockstep bounds: tests/support/offline_twin.py; reading run
# directories: tests/support/run_dir.py.

# --- commands ---------------------------------------------------------------------------------


def write_spec(
    scenario: Scenario, path: Path, mission_start_s: float, only: int | None = None
) -> Path:
    """The launcher's sim-vehicles spec (swarm.vehicle_spec); ``only``: that vehicle alone, as
    instance 0 (one vehicle per host)."""
    spec = vehicle_spec(scenario, mission_start_s)
    if only is not None:
        spec["vehicles"] = [dict(v, instance=0) for v in spec["vehicles"] if v["sysid"] == only]
    path.write_text(json.dumps(spec, indent=2) + "\n")
    return path


def vehicles_cmd(
    spec: Path, ports: PortBlock, *, lockstep: bool = False, extra: tuple[str, ...] = ()
) -> list[str]:
    cmd = [PY, "-m", "sim_vehicles.cli", "--spec", str(spec), "--in-air", *ports.vehicle_args()]
    if lockstep:
        cmd += ["--lockstep", "--lockstep-timeout", "2.0"]
    return cmd + list(extra)


def agent_cmd(
    scenario: Path,
    vehicle_id: int,
    api_port: int,
    swarm: str,
    out_dir: Path,
    mission_start_s: float,
    *,
    listen: tuple[str, ...] = (),
    connect: tuple[str, ...] = (),
    mode: str = "peer",
    lockstep: bool = False,
) -> list[str]:
    cmd = [
        PY, "-m", "mavformation.cli", "agent", str(scenario), "--vehicle-id", str(vehicle_id),
        "--api-port", str(api_port), "--swarm", swarm, "--out", str(out_dir),
        "--mission-start-s", str(mission_start_s), "--zenoh-mode", mode,
    ]  # fmt: skip
    for ep in listen:
        cmd += ["--zenoh-listen", ep]
    for ep in connect:
        cmd += ["--zenoh-connect", ep]
    if lockstep:
        cmd.append("--lockstep")
    return cmd


def swarm_cli_cmd(
    scenario: Path,
    out: Path,
    ports: PortBlock,
    swarm: str,
    *,
    lockstep: bool,
    sets: tuple[str, ...] = (),
    profile: str | None = PROFILE,
    plots: bool = False,
) -> tuple[list[str], str]:
    """``mavformation swarm`` on every port of this test's block, and a note on how it was run;
    ``profile``: ``--profile`` (None: the scenario file's vehicles); ``plots``: the report's PNG
    plots (off: ~1.3 s of CPU a run that no test but one looks at)."""
    cmd = [
        PY, "-m", "mavformation.cli", "swarm", str(scenario), "--out", str(out), "--quiet",
        "--swarm", swarm, "--api-port-base", str(ports.api_port_base),
        "--api-local-base", str(ports.api_local_base), "--gcs-port", str(ports.gcs_port),
        "--gcs-local-base", str(ports.gcs_local_base),
        "--zenoh-port-base", str(ports.zenoh_port_base),
        "--no-recording",  # the recording at collect: tests/view/test_swarm_recording.py
    ]  # fmt: skip
    if lockstep:
        cmd.append("--lockstep")
    if not plots:
        cmd.append("--no-plots")
    if profile is not None:
        cmd += ["--profile", profile]
    for item in sets:
        cmd += ["--set", item]
    return cmd, f"mavformation swarm CLI, every port of the test's block, profile {profile}"


def run_bounded(cmd: list[str], log: Path, timeout_s: float) -> tuple[int, float]:
    """Run a command (own process group) to completion; returns (status, wall seconds). On
    timeout the whole group is stopped (SIGTERM, 5 s, SIGKILL) and the test fails."""
    t0 = time.monotonic()
    with log.open("wb") as fh:
        p = subprocess.Popen(
            cmd,
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            cwd=REPO,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            start_new_session=True,
        )
        try:
            rc = p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            rc = None
        finally:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
                try:
                    p.wait(timeout=STOP_WAIT_S)
                except subprocess.TimeoutExpired:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(p.pid, signal.SIGKILL)
                    p.wait(timeout=STOP_WAIT_S)
    if rc is None:
        raise AssertionError(f"{cmd[:5]} did not finish within {timeout_s} s:\n{log.read_text()}")
    return rc, time.monotonic() - t0


def hover_toml(
    path: Path,
    *,
    spacing_m: float,
    d_m: float,
    duration_s: float,
    pull_m: float = 0.0,
    push_n: float = 0.0,
    push_s: tuple[float, float] = (0.0, 1.0),
    solver: str = "daqp",
) -> Path:
    """Three vehicles hovering in a line along y, starting at y = 0, s, 2 s, with D = [0, d, 0]
    both ways between 1-2 and 2-3. Vehicle 1's slot is ``pull_m`` closer to vehicle 2's than its
    start (so its rule holds it off its reference), and ``push_n`` pushes vehicles 1 and 3
    toward vehicle 2 during ``push_s`` (0: no disturbance). DAQP by default: with a collision row
    active OSQP needs ~1000 iterations (~7 ms, README "Known limits"), which a real-time test on
    a shared 2-core machine cannot afford three times per step."""
    rules = {1: (2,), 2: (1, 3), 3: (2,)}
    slot_y = {1: pull_m, 2: spacing_m, 3: 2 * spacing_m}
    t = [
        'name = "hover_line3"',
        f"duration_s = {duration_s}",
        "settle_time_s = 2.0",
        'start = "air"',
        "[controller]",
        f"solver = {json.dumps(solver)}",
        "[formation.trajectory]",
        "origin_enu_m = [0.0, 0.0, 2.0]",
        "speed_m_s = 0.0",
    ]
    for v in (1, 2, 3):
        t += ["[[formation.slots]]", f"vehicle_id = {v}", f"offset_m = [0.0, {slot_y[v]}, 0.0]"]
    for v in (1, 2, 3):
        y = (v - 1) * spacing_m
        t += ["[[vehicles]]", f"vehicle_id = {v}", f"start_enu_m = [0.0, {y}, 2.0]"]
        for nb in rules[v]:
            t += ["[[vehicles.collision]]", f"neighbour_id = {nb}", f"d_m = [0.0, {d_m}, 0.0]"]
    for v, sign in ((1, 1.0), (3, -1.0)) if push_n else ():
        t += [
            "[[disturbances]]",
            f"vehicle_id = {v}",
            'kind = "step"',
            f"force_enu_n = [0.0, {sign * push_n}, 0.0]",
            f"start_s = {push_s[0]}",
            f"end_s = {push_s[1]}",
        ]
    path.write_text("\n".join(t) + "\n")
    return path


# --- MAVLink: the GCS side --------------------------------------------------------------------


@dataclass(frozen=True)
class Heard:
    t_s: float  # monotonic arrival time
    sysid: int
    msg: Any


class GcsListener:
    """What a ground station on ``port`` hears: every vehicle's GCS link (docs/mavlink.md)."""

    KEEP = ("HEARTBEAT", "STATUSTEXT", "LOCAL_POSITION_NED")

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.1)
        self.mav = mavlink.MAVLink(None, srcSystem=255)
        self.mav.robust_parsing = True
        self.heard: list[Heard] = []
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="gcs-listener", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            now = time.monotonic()
            for m in self.mav.parse_buffer(data) or ():
                if m.get_type() in self.KEEP:
                    with self.lock:
                        self.heard.append(Heard(now, m.get_srcSystem(), m))

    def messages(self, sysid: int, kind: str, after_s: float = -math.inf) -> list[Heard]:
        with self.lock:
            return [
                h
                for h in self.heard
                if h.sysid == sysid and h.msg.get_type() == kind and h.t_s >= after_s
            ]

    def vehicle_time_s(self, sysid: int) -> float | None:
        """The newest LOCAL_POSITION_NED time_boot_ms of ``sysid`` [s]."""
        lp = self.messages(sysid, "LOCAL_POSITION_NED")
        return lp[-1].msg.time_boot_ms / 1000.0 if lp else None

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2)
        self.sock.close()


def px4_main_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


# --- Zenoh: a session of the test's own -------------------------------------------------------


class ZenohTap:
    """A peer session in the test process on a swarm's key space: records every state it hears
    (key, decoded state or None) and can put arbitrary payloads (an intruder)."""

    def __init__(self, swarm: str, connect: list[str]) -> None:
        import zenoh

        from mavformation.adapters.zenoh.config import build_zenoh_config

        self.swarm = swarm
        self.session = zenoh.open(build_zenoh_config("peer", [], connect))
        self.lock = threading.Lock()
        self.latest: dict[int, Any] = {}  # key id -> last valid state whose sender matches
        self.count = 0
        self.sub = self.session.declare_subscriber(
            wire.state_wildcard(swarm), self._on, allowed_origin=zenoh.Locality.REMOTE
        )

    def _on(self, sample: Any) -> None:
        key_id = wire.vehicle_id_from_key(str(sample.key_expr), self.swarm, "state")
        try:
            st = wire.decode_state(sample.payload.to_bytes())
        except wire.PayloadError:
            return
        if key_id is None or st.vehicle_id != key_id:
            return
        with self.lock:
            self.count += 1
            last = self.latest.get(key_id)
            if last is None or st.seq > last.seq:
                self.latest[key_id] = st

    def state(self, vehicle_id: int) -> Any:
        with self.lock:
            return self.latest.get(vehicle_id)

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)

    def close(self) -> None:
        def teardown() -> None:
            with contextlib.suppress(Exception):
                self.sub.undeclare()
            with contextlib.suppress(Exception):
                self.session.close()

        t = threading.Thread(target=teardown, name="zenoh-tap-close", daemon=True)
        t.start()
        t.join(3.0)  # bounded, as the bus's own close


@pytest.fixture(scope="session")
def sil() -> types.SimpleNamespace:
    """The helpers of this conftest as a namespace (test modules do not import conftest)."""
    names = (
        "PY", "PX4_OFFBOARD", "PX4_AUTO", "PX4_LOITER", "EXIT_VEHICLE",
        "write_spec", "vehicles_cmd", "agent_cmd", "swarm_cli_cmd", "run_bounded",
        "hover_toml", "GcsListener", "px4_main_mode", "ZenohTap",
    )  # fmt: skip
    twin = (
        "FIG9B", "SCENARIOS", "EXACT", "EXACT_EQUAL_M", "OSQP_EQUAL_M", "PROFILE", "PROFILE_SETS",
        "scenario_variant",
    )  # fmt: skip
    runs = ("read_rows", "read_tracks", "compare_runs", "read_agent_log")
    shared = {
        "PortBlock": support_ports.PortBlock, "port_block": support_ports.port_block,
        "bindable": support_ports.bindable, "Procs": support_procs.Procs,
        "wait_until": support_procs.wait_until, "wait_ready": support_procs.wait_ready,
        **{n: getattr(offline_twin, n) for n in twin}, **{n: getattr(run_dir, n) for n in runs},
    }  # fmt: skip
    g = globals()
    return types.SimpleNamespace(**shared, **{n: g[n] for n in names})
