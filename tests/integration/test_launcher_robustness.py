"""The launcher's run directory survives kill -9.

Real processes on loopback: `mavformation swarm` (sim-vehicles, agents, a Zenoh router). That a
signed + secured (mTLS) swarm flies the offline run: test_agent_host.py (K2-signed-secure).
"""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.support.ports import PortBlock, port_block
from tests.support.procs import wait_until

ROOT = Path(__file__).resolve().parents[2]
FIG9B = ROOT / "tools" / "scenarios" / "paper_fig9b.toml"
pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


def _swarm(out: Path, ports: PortBlock, *extra: str) -> list[str]:
    """``mavformation swarm`` on every port of the test's block."""
    return [
        sys.executable, "-m", "mavformation.cli", "swarm", str(FIG9B), "--out", str(out),
        "--api-port-base", str(ports.api_port_base), "--api-local-base", str(ports.api_local_base),
        "--gcs-port", str(ports.gcs_port), "--gcs-local-base", str(ports.gcs_local_base),
        "--zenoh-port-base", str(ports.zenoh_port_base), "--quiet", *extra,
    ]  # fmt: skip


def _last_t_s(csv_path: Path) -> float:
    """The mission time of the last complete row of an agent's CSV (-1 if none yet)."""
    if not csv_path.is_file():
        return -1.0
    lines = csv_path.read_text().splitlines()
    for line in reversed(lines[1:]):
        try:
            return float(line.split(",")[0])
        except ValueError:
            continue
    return -1.0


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
    cmd = _swarm(out, port_block(18))
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        csv1 = out / "agents" / "agent_1.csv"
        # fly until 4.5 s of mission are on disk (rows flushed once a second)
        wait_until(lambda: _last_t_s(csv1) >= 4.5, 90, "4.5 s of mission in agent_1.csv")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        # every child notices its parent is gone, hands back and exits by itself
        wait_until(lambda: not _children_of(out), 20, "every child to end by itself", 0.2)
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
