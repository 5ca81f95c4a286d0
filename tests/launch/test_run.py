"""run_swarm's failure paths on real processes: whatever fails to start, every child started is
stopped, every log closed, and the launcher exits 1 (run these inside ``unshare -n``)."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pytest

from mavformation.launch.faults import FaultSpec
from mavformation.launch.readiness import parse_ready
from mavformation.launch.run import run_swarm
from mavformation.scenario.load import load_scenario
from tests.support.ports import random_block

REPO = Path(__file__).resolve().parents[2]
FIG9B = REPO / "tools" / "scenarios" / "paper_fig9b.toml"

pytestmark = pytest.mark.integration


def held_open(out: Path) -> list[str]:
    """Files under ``out`` this process still holds open."""
    held = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith(str(out)):
            held.append(target)
    return held


def running_with(arg: str) -> list[int]:
    """Processes (other than this one) with ``arg`` on their command line."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if arg.encode() in argv:
            pids.append(int(d.name))
    return pids


def stopped_relay(log: Path) -> bool:
    """A relay that became ready and then was stopped by SIGTERM prints its counters last."""
    lines = log.read_text().splitlines()
    return any(parse_ready(ln) for ln in lines) and "relay" in json.loads(lines[-1])


def test_a_relay_that_cannot_bind(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ports = random_block()
    out = tmp_path / "run"
    opts = ports.swarm_options(out, "relayfail", mavlink_faults=FaultSpec(loss=0.1), progress=False)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", opts.relay_base + 1))  # vehicle 2's relay port
        rc = run_swarm(load_scenario(FIG9B), opts)
    err = capsys.readouterr().err
    assert rc == 1
    assert "the MAVLink fault relays did not start: relay_2 exited before it was ready" in err
    assert "cannot bind" in (out / "relay_2.log").read_text()
    # The other relays were stopped (maybe before they were ready): none is left running.
    for i in range(3):
        assert running_with(f"127.0.0.1:{opts.relay_base + i}") == []
    assert not (out / "sim-vehicles.log").exists()
    assert not (out / "telemetry.csv").exists() and not (out / "faults.json").exists()
    assert held_open(out) == []


def test_vehicles_that_fail_to_start(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ports = random_block()
    out = tmp_path / "run"
    opts = ports.swarm_options(
        out, "vehfail", mavlink_faults=FaultSpec(loss=0.1), progress=False,
        extra_vehicle_args=("--no-such-flag",),
    )  # fmt: skip
    rc = run_swarm(load_scenario(FIG9B), opts)
    err = capsys.readouterr().err
    assert rc == 1 and "sim-vehicles failed to start: sim-vehicles exited before" in err
    assert "--no-such-flag" in (out / "sim-vehicles.log").read_text()
    assert all(stopped_relay(out / f"relay_{v}.log") for v in (1, 2, 3))  # ready, then stopped
    assert running_with(str(out / "vehicles.json")) == []
    assert not list(out.glob("agent*.log"))
    assert held_open(out) == []


def test_bad_options_start_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    ground = load_scenario(FIG9B, ['start="ground"'])
    opts = random_block().swarm_options(out, "bad", lockstep=True, progress=False)
    assert run_swarm(ground, opts) == 2
    assert "a ground start needs real time" in capsys.readouterr().err
    assert not out.exists()
    key = random_block().swarm_options(out, "bad", signing_key=str(tmp_path / "none.key"))
    assert run_swarm(load_scenario(FIG9B), key) == 2
    assert "error: --signing-key:" in capsys.readouterr().err
    assert not list(out.glob("*.log"))
