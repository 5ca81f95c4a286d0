"""The launcher's run directory survives kill -9, and a signed + secured swarm still flies.

Real processes on loopback: `mavformation swarm` (sim-vehicles, agents, a Zenoh router).
"""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mavformation.config import load_scenario
from mavformation.scenario import run_scenario

ROOT = Path(__file__).resolve().parents[2]
FIG9B = ROOT / "tools" / "scenarios" / "paper_fig9b.toml"
EXACT = "controller.solver=daqp"
pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


def _swarm(out: Path, base: int, *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "mavformation.cli", "swarm", str(FIG9B), "--out", str(out),
        "--api-port-base", str(base), "--gcs-port", str(base + 10),
        "--zenoh-port-base", str(base + 3000), "--quiet", *extra,
    ]  # fmt: skip


def _rows(path: Path) -> dict[tuple[float, int], np.ndarray]:
    out = {}
    with path.open() as fh:
        for r in csv.DictReader(fh):
            out[(round(float(r["t_s"]), 3), int(r["vehicle"]))] = np.array(
                [float(r[k]) for k in ("x_m", "y_m", "z_m")]
            )
    return out


def _children_of(run_dir: Path) -> list[int]:
    """PIDs of processes whose command line names this run directory."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if str(run_dir) in cmd:
                pids.append(int(d.name))
    return pids


def test_kill_9_of_the_launcher_leaves_a_readable_run_and_no_process(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen(_swarm(out, 25840), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        csv1 = out / "agents" / "agent_1.csv"
        # fly until at least 3 s of mission are on disk (rows flushed once a second)
        while time.monotonic() < deadline:
            if csv1.is_file() and len(csv1.read_text().splitlines()) > 150:
                break
            time.sleep(0.2)
        else:
            pytest.fail("the swarm never wrote telemetry")
        time.sleep(2.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        # every child notices its parent is gone, hands back and exits by itself
        deadline = time.monotonic() + 20
        while _children_of(out) and time.monotonic() < deadline:
            time.sleep(0.2)
        left = _children_of(out)
        assert not left, f"processes outlived the launcher: {left}"
    finally:
        for pid in _children_of(out):
            os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
    # `mavformation report` rebuilds telemetry.csv, summary.json and the plots from what is left
    r = subprocess.run(
        [sys.executable, "-m", "mavformation.cli", "report", str(out), "--no-plots"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert (out / "summary.json").is_file()
    rows = _rows(out / "telemetry.csv")
    last = max(t for t, _ in rows)
    print(f"kill -9 after ~{last:.1f} s of mission: {len(rows)} rows recovered")
    assert last >= 4.0  # up to the last second flown before the kill (rows flushed each second)


def test_signed_and_secured_lockstep_swarm_equals_offline(tmp_path: Path) -> None:
    out = tmp_path / "sec"
    r = subprocess.run(
        _swarm(out, 25940, "--lockstep", "--secure", "--signing-key", "generate", "--set", EXACT),
        capture_output=True, text=True, timeout=200,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    offline = tmp_path / "offline"
    run_scenario(load_scenario(FIG9B, [EXACT]), offline, record_timing=False, plots=False)
    a, b = _rows(offline / "telemetry.csv"), _rows(out / "telemetry.csv")
    assert set(a) == set(b)
    diff = max(float(np.abs(a[k] - b[k]).max()) for k in a)
    print(f"signed + mTLS lockstep vs offline (DAQP): max {diff * 1000:.4f} mm")
    assert diff <= 1e-6  # the exact solver: the same run (integration/conftest.py, EXACT)
    assert (out / "zenoh" / "ca.pem").is_file() and (
        out / "signing.key"
    ).stat().st_mode & 0o077 == 0
