"""SIL capacity and soak: real processes (sim-vehicles, one agent per vehicle, Zenoh) in real time.

    .venv/bin/python tools/bench_sil.py --sizes 3 6 10 15 20 --seconds 12   # capacity
    .venv/bin/python tools/bench_sil.py --sizes 10 20 -k 1 5 10               # agents per process
    .venv/bin/python tools/bench_sil.py --soak 120 --sizes 10                 # soak + memory

For each size: a grid formation (tools/make_formation.py) flies in real time at 50 Hz; a control
step is missed when the agent never solved for that vehicle state (lost, or overtaken by a newer
one while solving: agents' own_missed). Capacity = the largest size with < 1 % missed steps.
Memory: every child's resident set sampled each second; the growth over the second half of the
run (after start-up) is reported per process. CPU: every child's user + system time over the
mission (vehicle time 0 to the end, from the agents' status lines), as cores busy, by kind
(sim-vehicles, agent processes) and the machine's own busy cores (/proc/stat, all processes:
other work on a shared machine shows up there). ``-k``: agents per process
(``--vehicles-per-process``, docs/agent_host.md).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))

from bench_lockstep_swarm import sample_threads  # noqa: E402
from make_formation import scenario_text  # noqa: E402

from mavformation.launch.procstat import newest_mission_t, rss_mib  # noqa: E402
from mavformation.launch.swarm import SwarmOptions, run_swarm  # noqa: E402
from mavformation.scenario.load import loads_scenario  # noqa: E402


def _cpu_s(out_dir: Path) -> dict[str, float]:
    """CPU seconds (user + system) so far of every process naming this run directory, by kind,
    and of the whole machine ("machine": busy, all cores; "wall": its clock)."""
    tick = float(os.sysconf("SC_CLK_TCK"))
    res = {"sim-vehicles": 0.0, "agents": 0.0}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            if str(out_dir) not in cmd:
                continue
            f = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        kind = "sim-vehicles" if "sim_vehicles" in cmd else "agents"
        res[kind] += (int(f[11]) + int(f[12])) / tick
    cpu = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    ticks = [int(x) for x in cpu]
    res["machine"] = (sum(ticks) - ticks[3] - ticks[4]) / tick  # all but idle and iowait
    res["wall"] = time.monotonic()
    return res


def _qp_stats(agent_dir: Path) -> dict[str, float]:
    """Mean QP iterations and solve time (wall, so preemption included) over every step."""
    import csv

    its, us = [], []
    for f in agent_dir.glob("agent_*.csv"):
        with f.open(newline="") as fh:
            for row in csv.DictReader(fh):
                its.append(float(row["qp_iterations"]))
                us.append(float(row["qp_solve_us"]))
    if not its:
        return {}
    return {
        "iterations_mean": round(float(np.mean(its)), 1),
        "iterations_p50": float(np.median(its)),
        "solve_ms_mean": round(float(np.mean(us)) / 1e3, 3),
    }


STEP_S = 0.02  # the control step at 50 Hz
# A run whose mission advances at less than half of real time over its first 20 s of flight is
# stopped (the vehicles drop ticks: it is not a real-time run, and would take minutes).
ABORT_AFTER_S = 20.0
ABORT_BELOW_RTF = 0.5


def _sim_summary(log: Path) -> dict[str, object]:
    """sim-vehicles' exit line (ticks, overruns: ticks dropped after a lag of > 5 steps, CPU
    and wall s), or {} when it did not print one (killed)."""
    try:
        lines = log.read_text().splitlines()
    except OSError:
        return {}
    for line in reversed(lines):
        if line.startswith("SUMMARY "):
            d = json.loads(line[len("SUMMARY ") :])
            return {k: d[k] for k in ("ticks", "overruns", "cpu_s", "wall_s") if k in d}
    return {}


def _flight_rtf(tlog: Path) -> float | None:
    """The vehicles' real-time factor over the flight (one vehicle's tlog, from its first
    SET_ATTITUDE_TARGET to its last state): vehicle time (time_boot_ms) over wall time (the
    tlog's stamps). Below 1: the vehicles' loop dropped ticks (a starved sim-vehicles)."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog))
    first = last = None
    flying = False
    try:
        while (msg := m.recv_match(type=["SET_ATTITUDE_TARGET", "LOCAL_POSITION_NED"])) is not None:
            if msg.get_type() == "SET_ATTITUDE_TARGET":
                flying = True
            elif flying:
                last = (msg._timestamp, msg.time_boot_ms / 1e3)
                first = first or last
    finally:
        m.close()
    if first is None or last is None or last[0] <= first[0]:
        return None
    return round((last[1] - first[1]) / (last[0] - first[0]), 3)


def _thread_cpu(
    a: tuple[float, float, dict[str, dict[str, float]]],
    b: tuple[float, float, dict[str, dict[str, float]]],
    n: int,
) -> dict[str, object]:
    """CPU between two samples (wall s, newest mission t, per-thread CPU s of every process), by
    kind of process and thread: as cores busy, and as us per vehicle-step flown in between (n
    vehicles; the mission times are the agents' 1 s status lines, so the window is +-1 s)."""
    (w0, t0, c0), (w1, t1, c1) = a, b
    if w1 <= w0 or t1 <= t0:
        return {}
    steps = n * (t1 - t0) / STEP_S
    by: dict[str, dict[str, float]] = {}
    for proc, threads in c1.items():
        if proc not in c0:  # started or ended inside the window
            continue
        kind = proc.split()[0]
        for name, cpu in threads.items():
            k = by.setdefault(kind, {})
            k[name] = k.get(name, 0.0) + cpu - c0[proc].get(name, 0.0)
    return {
        "window_wall_s": round(w1 - w0, 1),
        "window_mission_s": round(t1 - t0, 1),
        "cores": {k: round(sum(v.values()) / (w1 - w0), 2) for k, v in by.items()},
        "us_per_vehicle_step": {
            k: {th: round(1e6 * c / steps, 1) for th, c in sorted(v.items(), key=lambda x: -x[1])}
            for k, v in by.items()
        },
    }


def fly(
    n: int,
    seconds: float,
    port: int,
    tmp: Path,
    per_process: int = 1,
    drive: str = "loop",
    solver: str | None = None,
) -> dict[str, object]:
    ns = argparse.Namespace(
        shape="grid", count=n, spacing=2.5, d=1.0, radius=3.0, speed=0.3,
        straight_s=max(seconds - 2.0, 1.0), turn_deg=0.0, turn_s=1.0,
    )  # fmt: skip
    text = scenario_text(ns).replace("yaw_rate_rad_s = 0.000000", "yaw_rate_rad_s = 0.0")
    if solver is not None:
        text = text.replace("[controller]\n", f'[controller]\nsolver = "{solver}"\n', 1)
    src = tmp / f"grid_{n}.toml"
    src.write_text(text)
    sc = loads_scenario(text, str(src))
    out = tmp / f"run_{n}_k{per_process}_{drive}"
    opts = SwarmOptions(
        out_dir=out, api_port_base=port, api_local_base=port + 200, gcs_port=port + 400,
        gcs_local_base=port + 500, zenoh_port_base=port + 700, progress=False,
        vehicles_per_process=per_process, host_drive=drive,
    )  # fmt: skip
    samples: list[dict[int, float]] = []
    cpu: list[dict[str, float]] = []  # at mission t >= 1 s, and the last before the end
    threads: list[tuple[float, float, dict[str, dict[str, float]]]] = []  # the same two
    stop = threading.Event()
    flight: list[tuple[float, float]] = []  # (wall s, mission t) at the first status of t >= 0
    aborted: list[float] = []

    def sample() -> None:
        while not stop.wait(1.0):
            samples.append(rss_mib(str(out)))
            t = newest_mission_t(out)
            if t >= 0.0 and not flight:
                flight.append((time.monotonic(), t))
            if flight and not aborted and t < seconds - 0.5:
                wall_s = time.monotonic() - flight[0][0]
                if wall_s > ABORT_AFTER_S and (t - flight[0][1]) < ABORT_BELOW_RTF * wall_s:
                    # not real time: stop it as Ctrl-C does (agents hand back, then vehicles)
                    aborted.append(round((t - flight[0][1]) / wall_s, 3))
                    os.kill(os.getpid(), signal.SIGINT)
            if 1.0 <= t < seconds - 0.5:
                c = _cpu_s(out)
                th_cpu = (time.monotonic(), t, sample_threads(out))
                if aborted or (threads and len(th_cpu[2]) < len(threads[0][2])):
                    continue  # stopping, or a process gone: the window ends at the last full one
                if cpu and len(cpu) == 2:
                    cpu[1] = c
                    threads[1] = th_cpu
                else:
                    cpu.append(c)
                    threads.append(th_cpu)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    t0 = time.perf_counter()
    rc = run_swarm(sc, opts)
    wall = time.perf_counter() - t0
    stop.set()
    th.join(timeout=2)
    steps = missed = flown = 0
    p50, p99 = [], []
    for log in sorted(out.glob("agent*.log")):  # agent_<id>.log, agents_<a>-<b>.log (hosts)
        for line in log.read_text().splitlines():
            if '"done": true' in line:
                d = json.loads(line)
                flown += 1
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
    busy: dict[str, float] = {}
    # (only with every agent flying: an agent process that exits takes its CPU time with it)
    if len(cpu) == 2 and cpu[1]["wall"] > cpu[0]["wall"] and flown == n:
        dt = cpu[1]["wall"] - cpu[0]["wall"]
        busy = {
            k: round((cpu[1][k] - cpu[0][k]) / dt, 2) for k in ("sim-vehicles", "agents", "machine")
        }
        if steps:  # agents' CPU per solved step, over the mission's steady part
            busy["agent_ms_per_step"] = round(1e3 * busy["agents"] * seconds / steps, 2)
    return {
        "vehicles": n,
        "per_process": per_process,
        "drive": drive,
        "solver": solver or "osqp",
        "processes": -(-n // per_process),
        "rc": rc,
        "wall_s": round(wall, 1),
        "agents_done": flown,  # agents that flew to the end (a done line): all n, or a failure
        "steps": steps,
        "missed_pct": round(100.0 * missed / max(steps + missed, 1), 3),
        "latency_p50_ms": round(float(np.median(p50)), 2) if p50 else None,
        "latency_p99_ms": round(float(np.max(p99)), 2) if p99 else None,
        "rss_mib_max": round(max((max(s.values()) for s in samples if s), default=0.0), 1),
        "rss_growth_mib_second_half": growth,
        "cpu_cores_busy": busy,
        "qp": _qp_stats(out / "agents"),
        "threads": _thread_cpu(threads[0], threads[1], n) if len(threads) == 2 else {},
        "sim_vehicles": _sim_summary(out / "sim-vehicles.log"),
        "flight_real_time_factor": _flight_rtf(out / "tlog" / "vehicle_1.tlog"),
        "load_avg_1min": round(os.getloadavg()[0], 1),
        "aborted_at_real_time_factor": aborted[0] if aborted else None,
        # vehicles that failed safe (setpoint stream lost > COM_OF_LOSS_T, 1 s): a missed
        # deadline the agents' own counters cannot see (the vehicle's STATUSTEXT, in its tlog)
        "failsafe_vehicles": sum(
            b"Failsafe" in f.read_bytes() for f in (out / "tlog").glob("*.tlog")
        ),
    }


def real_time_ok(r: dict[str, object]) -> bool:
    """The target's run: ended well, < 1 % of control steps missed, no vehicle failed safe, and
    the vehicles kept real time (at most 1 % of their time dropped by a lagging loop)."""
    rtf = r.get("flight_real_time_factor")
    return (
        r["rc"] == 0
        and float(str(r["missed_pct"])) < 1.0
        and not r.get("failsafe_vehicles")
        and rtf is not None
        and float(str(rtf)) >= 0.99
    )


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[3, 6, 10, 15, 20])
    ap.add_argument("--seconds", type=float, default=12.0, help="mission length per size")
    ap.add_argument("--soak", type=float, default=None, help="one long run of this many seconds")
    ap.add_argument(
        "-k",
        "--vehicles-per-process",
        type=int,
        nargs="+",
        default=[1],
        help="agents per process (each value flies every size)",
    )
    ap.add_argument("--host-drive", choices=("loop", "threads"), default="loop")
    ap.add_argument("--solver", choices=("osqp", "daqp"), help="the QP solver (default: osqp)")
    ap.add_argument("--repeat", type=int, default=1, help="fly every point this many times")
    ap.add_argument("--port", type=int, default=30000)
    ap.add_argument("--out", default="bench_sil.json")
    ap.add_argument("--keep", help="keep every run directory under this directory")
    args = ap.parse_args()
    seconds = args.soak if args.soak else args.seconds
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        d = args.keep or tmp
        Path(d).mkdir(parents=True, exist_ok=True)
        points = [
            (n, kp)
            for n in args.sizes
            for kp in args.vehicles_per_process
            for _ in range(args.repeat)
        ]
        for i, (n, kp) in enumerate(points):
            # Two blocks in turn (a run's ports are free again once its processes are gone),
            # below the kernel's ephemeral range (32768-): a busy port there is often some
            # process's outgoing connection (seen: a host's Zenoh listen port taken).
            port = args.port + 1000 * (i % 2)
            r = fly(n, seconds, port, Path(d), kp, args.host_drive, args.solver)
            results.append(r)
            growth = r["rss_growth_mib_second_half"]
            worst = max(growth.values(), default=None) if isinstance(growth, dict) else None
            print(
                f"{n:>3} vehicles, {kp:>2} per process ({r['processes']} agent processes): "
                f"{r['agents_done']}/{n} flew, {r['failsafe_vehicles']} failed safe, "
                f"missed {r['missed_pct']} % of {r['steps']} steps, "
                f"latency p50 {r['latency_p50_ms']} ms p99 {r['latency_p99_ms']} ms, RSS max "
                f"{r['rss_mib_max']} MiB, worst growth {worst} MiB, cores busy "
                f"{r['cpu_cores_busy']}, qp {r['qp']}, vehicles' real-time factor "
                f"{r['flight_real_time_factor']}, sim-vehicles {r['sim_vehicles']}, CPU "
                f"{r['threads']} (rc {r['rc']}, load {r['load_avg_1min']})",
                flush=True,
            )
    for kp in args.vehicles_per_process:
        ok = [r["vehicles"] for r in results if r["per_process"] == kp and real_time_ok(r)]
        print(f"capacity at {kp} per process (< 1 % missed at 50 Hz): {max(ok) if ok else 0}")
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
