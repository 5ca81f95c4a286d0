"""Lockstep timing: a real ``sim-vehicles --lockstep`` process, and a lockstep swarm.

The protocol is tested in tests/simulator/test_mavlink_lockstep.py; its timings live here:
- steps per second with an agent that answers each state at once (lockstep runs faster than
  real time: > 50 steps/s);
- the period at which a waiting vehicle re-sends its current state (100 ms);
- the delay from the last answer to the counted miss, against ``--lockstep-timeout``;
- ``--swarm``: the whole SIL swarm (``mavformation swarm --lockstep``: sim-vehicles, one
  ``mavformation agent`` per vehicle, Zenoh): its real-time factor while stepping (flown time
  over the wall time between the first step's state and the last's, from the vehicles' tlogs)
  and end to end, and the CPU each process kind spends per control step
  (tools/bench_lockstep_swarm.py).

    .venv/bin/python tools/bench_lockstep.py [--steps 500] [--timeout-s 0.5]
    .venv/bin/python tools/bench_lockstep.py --swarm [tools/scenarios/paper_fig9b.toml]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from mavformation.launch.loopback import free_port_block  # noqa: E402
from mavformation.launch.readiness import parse_ready  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MASK = 0b0000_0111  # attitude target: ignore body rates


def _recv(conn: Any, kind: str, timeout_s: float, **match: Any) -> Any:
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        m = conn.recv_match(type=kind, blocking=True, timeout=min(left, 0.2))
        if m is not None and all(getattr(m, k) == v for k, v in match.items()):
            return m
    return None


def lockstep_timing(steps: int = 500, timeout_s: float = 0.5) -> dict[str, float]:
    base = free_port_block(40, 31000)
    cmd = [
        sys.executable, "-m", "sim_vehicles.cli", "--lockstep", "--lockstep-timeout",
        str(timeout_s), "--api-port-base", str(base), "--api-local-base", str(base + 10),
        "--gcs-port", str(base + 20), "--gcs-local-base", str(base + 30), "--duration", "120",
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    conn: Any = None
    try:
        assert proc.stdout is not None
        while parse_ready(line := proc.stdout.readline()) is None:
            if not line:
                raise RuntimeError("sim-vehicles did not start")
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base}", source_system=250)
        # Waiting at step 0: the vehicle re-sends its state until answered.
        first = _recv(conn, "LOCAL_POSITION_NED", 3.0)
        if first is None or first.time_boot_ms != 0:
            raise RuntimeError(f"the first state is not step 0: {first}")
        t = []
        for _ in range(6):
            if _recv(conn, "LOCAL_POSITION_NED", 1.0, time_boot_ms=0) is not None:
                t.append(time.monotonic())
        resend_ms = 1e3 * (t[-1] - t[0]) / (len(t) - 1) if len(t) > 1 else float("nan")
        t_ms, t0 = 0, time.monotonic()
        for _ in range(steps):
            conn.mav.set_attitude_target_send(t_ms, 1, 1, MASK, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.0)
            if _recv(conn, "LOCAL_POSITION_NED", 2.0, time_boot_ms=t_ms + 20) is None:
                raise RuntimeError(f"no state for {t_ms + 20} ms")
            t_ms += 20
        steps_per_s = steps / (time.monotonic() - t0)
        t_stop = time.monotonic()
        miss_s = float("nan")
        while time.monotonic() - t_stop < 5.0:
            text = _recv(conn, "STATUSTEXT", 5.0)
            if text is not None and "Lockstep" in text.text:
                miss_s = time.monotonic() - t_stop
                break
    finally:
        if conn is not None:
            conn.close()
        proc.terminate()
        proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()
    return {
        "steps_per_s": round(steps_per_s, 1),
        "real_time_factor": round(steps_per_s * 0.02, 2),
        "resend_period_ms": round(resend_ms, 1),
        "miss_after_s": round(miss_s, 3),
        "lockstep_timeout_s": timeout_s,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--timeout-s", type=float, default=0.5)
    ap.add_argument(
        "--swarm",
        nargs="?",
        const=str(ROOT / "tools" / "scenarios" / "paper_fig9b.toml"),
        default=None,
        metavar="TOML",
        help="fly this scenario as a lockstep swarm instead (default Fig 9(b))",
    )
    ap.add_argument("--runs", type=int, default=1, help="--swarm: fly it this many times")
    ap.add_argument(
        "--trees",
        nargs="+",
        type=Path,
        default=[ROOT],
        metavar="DIR",
        help="--swarm: fly each run with each tree's code in turn (A/B)",
    )
    a = ap.parse_args()
    if a.swarm is not None:
        from bench_lockstep_swarm import swarm_lockstep

        for _ in range(a.runs):
            for tree in a.trees:
                r = swarm_lockstep(Path(a.swarm).resolve(), tree.resolve())
                print(json.dumps({"tree": str(tree), **r}), flush=True)
        return 0
    print(json.dumps(lockstep_timing(a.steps, a.timeout_s), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
