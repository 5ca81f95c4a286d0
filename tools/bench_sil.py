"""SIL capacity and soak: real processes (sim-vehicles, one agent per vehicle, Zenoh) in real time.

    .venv/bin/python tools/bench_sil.py --sizes 3 6 10 15 20 --seconds 12   # capacity
    .venv/bin/python tools/bench_sil.py --soak 120 --sizes 10                 # soak + memory

For each size: a grid formation (tools/make_formation.py) flies in real time at 50 Hz; a control
step is missed when the agent never solved for that vehicle state (lost, or overtaken by a newer
one while solving: agents' own_missed). Capacity = the largest size with < 1 % missed steps.
Memory: every child's resident set sampled each second; the growth over the second half of the
run (after start-up) is reported per process.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))

from make_formation import scenario_text  # noqa: E402

from mavformation.config import loads_scenario  # noqa: E402
from mavformation.swarm import SwarmOptions, run_swarm  # noqa: E402


def _rss_mib(out_dir: Path) -> dict[int, float]:
    """Resident set (MiB) of every process whose command line names this run directory."""
    res = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            if str(out_dir) not in cmd:
                continue
            for line in (d / "status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    res[int(d.name)] = int(line.split()[1]) / 1024.0
        except OSError:
            continue
    return res


def fly(n: int, seconds: float, port: int, tmp: Path) -> dict[str, object]:
    ns = argparse.Namespace(
        shape="grid", count=n, spacing=2.5, d=1.0, radius=3.0, speed=0.3,
        straight_s=max(seconds - 2.0, 1.0), turn_deg=0.0, turn_s=1.0,
    )  # fmt: skip
    text = scenario_text(ns).replace("yaw_rate_rad_s = 0.000000", "yaw_rate_rad_s = 0.0")
    src = tmp / f"grid_{n}.toml"
    src.write_text(text)
    sc = loads_scenario(text, str(src))
    out = tmp / f"run_{n}"
    opts = SwarmOptions(
        out_dir=out, api_port_base=port, api_local_base=port + 200, gcs_port=port + 400,
        gcs_local_base=port + 500, zenoh_port_base=port + 700, progress=False,
    )  # fmt: skip
    samples: list[dict[int, float]] = []
    stop = threading.Event()

    def sample() -> None:
        while not stop.wait(1.0):
            samples.append(_rss_mib(out))

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    t0 = time.perf_counter()
    rc = run_swarm(sc, opts)
    wall = time.perf_counter() - t0
    stop.set()
    th.join(timeout=2)
    steps = missed = 0
    p50, p99 = [], []
    for log in sorted(out.glob("agent_*.log")):
        for line in log.read_text().splitlines():
            if '"done": true' in line:
                d = json.loads(line)
                steps += d["steps"]
                missed += d["own_missed"]
                if d["latency_ms"].get("n"):
                    p50.append(d["latency_ms"]["p50_ms"])
                    p99.append(d["latency_ms"]["p99_ms"])
    growth = {}
    full = max((len(x) for x in samples), default=0)
    flying = [x for x in samples if full and len(x) == full]  # every process up (not start/end)
    half = flying[len(flying) // 2 :]
    if len(half) >= 2:
        for pid in half[0]:
            if pid in half[-1]:
                growth[pid] = round(half[-1][pid] - half[0][pid], 2)
    return {
        "vehicles": n,
        "rc": rc,
        "wall_s": round(wall, 1),
        "steps": steps,
        "missed_pct": round(100.0 * missed / max(steps + missed, 1), 3),
        "latency_p50_ms": round(float(np.median(p50)), 2) if p50 else None,
        "latency_p99_ms": round(float(np.max(p99)), 2) if p99 else None,
        "rss_mib_max": round(max((max(s.values()) for s in samples if s), default=0.0), 1),
        "rss_growth_mib_second_half": growth,
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[3, 6, 10, 15, 20])
    ap.add_argument("--seconds", type=float, default=12.0, help="mission length per size")
    ap.add_argument("--soak", type=float, default=None, help="one long run of this many seconds")
    ap.add_argument("--port", type=int, default=31000)
    ap.add_argument("--out", default="bench_sil.json")
    args = ap.parse_args()
    seconds = args.soak if args.soak else args.seconds
    results = []
    with tempfile.TemporaryDirectory() as d:
        for k, n in enumerate(args.sizes):
            r = fly(n, seconds, args.port + 1000 * k, Path(d))
            results.append(r)
            growth = r["rss_growth_mib_second_half"]
            worst = max(growth.values(), default=None) if isinstance(growth, dict) else None
            print(
                f"{n:>3} vehicles: missed {r['missed_pct']} % of {r['steps']} steps, latency "
                f"p50 {r['latency_p50_ms']} ms p99 {r['latency_p99_ms']} ms, RSS max "
                f"{r['rss_mib_max']} MiB, worst growth {worst} MiB (rc {r['rc']})",
                flush=True,
            )
    ok = [r["vehicles"] for r in results if r["rc"] == 0 and float(str(r["missed_pct"])) < 1.0]
    print(f"capacity (< 1 % missed at 50 Hz): {max(ok) if ok else 0} vehicles")
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
