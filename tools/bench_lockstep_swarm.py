"""The lockstep SIL swarm's speed: real-time factor and CPU per control step, by process and thread.

``mavformation swarm SCENARIO --lockstep`` (sim-vehicles, one ``mavformation agent`` per vehicle,
Zenoh peers on 127.0.0.1) in a fresh process on a free port block. While it runs, every process
of the run (its command line names the run directory) is sampled every 50 ms: the CPU time
(user + system, /proc/<pid>/task/<tid>/stat) of each of its threads. The stepping window is read
from the vehicles' tlogs (wall times of the first stepping LOCAL_POSITION_NED and of the
mission's last, over all vehicles): the real-time factor is the flown time over that window;
the CPU per step is each process's CPU over the window (interpolated between samples) divided by
the steps flown in it. Threads are named by their OS name (Zenoh's runtime threads have their
own; Python's are "main" and "python threads").

    .venv/bin/python tools/bench_lockstep.py --swarm tools/scenarios/paper_fig9b.toml
"""

from __future__ import annotations

import bisect
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from mavformation.launch.procstat import processes

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "tools" / "scenarios" / "paper_fig9b.toml"
TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
SAMPLE_S = 0.05
STEP_S = 0.02  # the control step (the tlog window counts steps of 20 ms)


def _kind(cmd: str) -> str:
    if "sim_vehicles.cli" in cmd:
        return "sim-vehicles"
    if " agent " in cmd:
        return "agent"
    return "launcher" if " swarm " in cmd else "other"


def _threads(pid: int) -> dict[str, float]:
    """CPU seconds of each thread of ``pid``, keyed "main" / the OS thread name."""
    out: dict[str, float] = {}
    for t in Path(f"/proc/{pid}/task").iterdir():
        stat = (t / "stat").read_text()
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        f = stat.rsplit(")", 1)[1].split()
        key = "main" if t.name == str(pid) else ("python threads" if "python" in name else name)
        key = "".join(c for c in key if not c.isdigit()).strip("-_ ") or key
        out[key] = out.get(key, 0.0) + (int(f[11]) + int(f[12])) * TICK_S
    return out


def sample_threads(run_dir: Path) -> dict[str, dict[str, float]]:
    """{"<kind> <pid>": {thread: CPU s}} of every process naming ``run_dir``."""
    res = {}
    for pid, cmd in processes(str(run_dir)).items():
        try:
            res[f"{_kind(cmd)} {pid}"] = _threads(pid)
        except (OSError, ValueError):  # the process ended meanwhile
            continue
    return res


def _tlog_window(tlog_dir: Path, flown_s: float) -> tuple[float, float, int]:
    """Wall times of the first stepping state (after t = 0) and of the mission's last state over
    every vehicle's tlog, and the number of vehicle steps in between."""
    from pymavlink import mavutil

    firsts, lasts, steps = [], [], 0
    end_ms = round(flown_s * 1000)
    for tlog in sorted(tlog_dir.glob("vehicle_*.tlog")):
        m = mavutil.mavlink_connection(str(tlog))
        first = last = None
        n = 0
        while (msg := m.recv_match(type="LOCAL_POSITION_NED")) is not None:
            if msg.time_boot_ms == 0:
                continue
            if first is None:
                first, t_first = msg._timestamp, msg.time_boot_ms
            if msg.time_boot_ms >= end_ms:
                last, n = msg._timestamp, (msg.time_boot_ms - t_first) // round(STEP_S * 1000)
                break
        m.close()
        if first is None or last is None:
            raise RuntimeError(f"{tlog}: no stepping states up to {flown_s} s")
        firsts.append(first)
        lasts.append(last)
        steps += n
    return min(firsts), max(lasts), steps


def _at(samples: list[tuple[float, dict[str, dict[str, float]]]], t: float) -> dict[str, Any]:
    """Every process's per-thread CPU at wall time ``t``: linear between its two samples around
    ``t``; a process that had ended by then, its last sample (its CPU time at exit, to within a
    sample); one not yet started, nothing."""
    series: dict[str, list[tuple[float, dict[str, float]]]] = {}
    for ts, s in samples:
        for proc, threads in s.items():
            series.setdefault(proc, []).append((ts, threads))
    out: dict[str, dict[str, float]] = {}
    for proc, ser in series.items():
        times = [x[0] for x in ser]
        i = bisect.bisect_left(times, t)
        if i == 0:
            if t < times[0]:
                continue
            out[proc] = dict(ser[0][1])
        elif i >= len(ser):
            out[proc] = dict(ser[-1][1])
        else:
            (t0, a), (t1, b) = ser[i - 1], ser[i]
            w = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
            out[proc] = {k: (1 - w) * a.get(k, 0.0) + w * b.get(k, a.get(k, 0.0))
                         for k in set(a) | set(b)}  # fmt: skip
    return out


def swarm_lockstep(scenario: Path, tree: Path = ROOT) -> dict[str, Any]:
    """Fly ``scenario`` in lockstep once with the code of ``tree`` (a checkout: its processes
    run from there); its real-time factor and CPU per control step."""
    from mavformation.launch.loopback import free_port_block
    from mavformation.scenario.load import load_scenario

    flown_s = load_scenario(scenario).duration_s
    base = free_port_block(800, 24000)
    with tempfile.TemporaryDirectory(prefix="bench_lockstep_") as tmp:
        out = Path(tmp) / "run"
        cmd = [
            sys.executable, "-m", "mavformation.cli", "swarm", str(scenario), "--out", str(out),
            "--quiet", "--lockstep", "--no-recording", "--swarm", f"bench-lockstep-{base}",
            "--api-port-base", str(base),
            "--api-local-base", str(base + 200), "--gcs-port", str(base + 400),
            "--gcs-local-base", str(base + 500), "--zenoh-port-base", str(base + 700),
        ]  # fmt: skip
        samples: list[tuple[float, dict[str, dict[str, float]]]] = []
        stop = threading.Event()

        def sample() -> None:
            while not stop.wait(SAMPLE_S):
                s = sample_threads(out)
                if s:
                    samples.append((time.time(), s))

        th = threading.Thread(target=sample, daemon=True)
        t0 = time.perf_counter()
        th.start()
        res = subprocess.run(cmd, cwd=tree, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        stop.set()
        th.join()
        if res.returncode != 0:
            raise RuntimeError(f"swarm exited {res.returncode}:\n{res.stdout}\n{res.stderr}")
        w0, w1, steps = _tlog_window(out / "tlog", flown_s)
        vehicles = len(list((out / "tlog").glob("vehicle_*.tlog")))
    c0, c1 = _at(samples, w0), _at(samples, w1)
    per_kind: dict[str, float] = {}
    threads: dict[str, dict[str, float]] = {}
    for proc in c1:
        kind = proc.split()[0]
        for th_name, cpu in c1[proc].items():
            d = cpu - c0.get(proc, {}).get(th_name, 0.0)
            per_kind[kind] = per_kind.get(kind, 0.0) + d
            threads.setdefault(kind, {})
            threads[kind][th_name] = threads[kind].get(th_name, 0.0) + d
    per_step = steps / vehicles  # control steps of one vehicle in the window

    def ms(x: float, n: int = 1) -> float:
        return round(1e3 * x / per_step / n, 3)

    return {
        "scenario": scenario.name,
        "vehicles": vehicles,
        "flown_s": flown_s,
        "wall_s": round(wall, 2),
        "stepping_wall_s": round(w1 - w0, 2),
        "real_time_factor": round(per_step * STEP_S / (w1 - w0), 2),
        "end_to_end_factor": round(flown_s / wall, 2),
        # CPU per control step: one agent process's (mean over the agents), the sim-vehicles
        # process's for all its vehicles, and the whole run's (every process, the launcher too)
        "cpu_ms_per_step": {
            "agent": ms(per_kind.get("agent", 0.0), vehicles),
            "sim_vehicles": ms(per_kind.get("sim-vehicles", 0.0)),
            "launcher": ms(per_kind.get("launcher", 0.0)),
            "all": ms(sum(per_kind.values())),
        },
        "agent_threads_ms_per_step": {
            k: ms(v, vehicles)
            for k, v in sorted(threads.get("agent", {}).items(), key=lambda kv: -kv[1])
        },
        "sim_vehicles_threads_ms_per_step": {
            k: ms(v)
            for k, v in sorted(threads.get("sim-vehicles", {}).items(), key=lambda kv: -kv[1])
        },
        "load_avg_1min": round(os.getloadavg()[0], 1),
    }


def bench_lockstep_swarm(out: dict[str, Any], quick: bool) -> None:
    """`make bench`'s lockstep swarm: Fig 9(b) (3 vehicles) flown once (twice unless quick, the
    faster kept: other work on the machine only slows a run down)."""
    print("\nLockstep swarm: mavformation swarm --lockstep, paper_fig9b.toml (3 vehicles)")
    runs = [swarm_lockstep(SCENARIO) for _ in range(1 if quick else 2)]
    for r in runs:
        print(f"  {r['real_time_factor']}x while stepping ({r['stepping_wall_s']} s for "
              f"{r['flown_s']} s), {r['end_to_end_factor']}x end to end; CPU ms per step "
              f"{r['cpu_ms_per_step']}; load {r['load_avg_1min']}")  # fmt: skip
    out["lockstep_swarm"] = max(runs, key=lambda r: float(r["real_time_factor"]))
    from bench_mavlink_codec import codec_us_per_step

    print("\nMAVLink framing per lockstep step (CPU us), pymavlink against frame_codec")
    out["mavlink_codec_us_per_step"] = c = codec_us_per_step(500 if quick else 2000)
    print(f"  {c}")
