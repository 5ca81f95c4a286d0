"""Issue 12's benchmark table: every figure of one `make bench` run beside its target and peers.

``bench.py`` measures; this module adds the end-to-end and large-swarm sections and renders the
table (printed by ``make bench``, and README's ``bench`` section through tools/docs_tables.py from
the committed docs/bench.json). Peers' figures are as published by the peers (issue 12), on their
machines: read them as ratios, not as a race on equal hardware.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
MAVFORMATION = [sys.executable, "-m", "mavformation.cli"]

# Published figures of comparable simulators (quoted by issue 12; not measured here).
PEERS = {
    "step": "an 18-variable dense QP: about 10 us compiled",
    "offline_100": "FastSwarmSim 4x at 100; gym-pybullet-drones 2.2x at 10; "
    "Crazyswarm2 sim 0.05x at 16",
    "offline_1000": "—",
    "e2e": "—",
    "sil": "FastSwarmSim 30x at 10 vehicles (trimmed PX4)",
    "lockstep": "FastSwarmSim 30x at 10 vehicles",
}


def compile_bytecode(tree: Path = ROOT) -> None:
    """The tree's modules compiled to __pycache__ (as Python does on a user's first run; this
    machine's environment may set PYTHONDONTWRITEBYTECODE, which would make every timed run
    compile them from source again, about 0.1 s)."""
    pkgs = [str(tree / p) for p in ("mavformation", "sim_vehicles", "mavlink_common")]
    subprocess.run([sys.executable, "-m", "compileall", "-q", *pkgs], check=True)


def end_to_end(scenario: str, plots: bool, runs: int = 3) -> dict[str, float]:
    """Wall time of `mavformation scenario run` as a user types it (a fresh process: imports,
    flight, summary and, with ``plots``, the three PNGs), the best and the median of ``runs``;
    the tree's bytecode compiled first (``compile_bytecode``)."""
    compile_bytecode()
    walls = []
    with tempfile.TemporaryDirectory(prefix="bench_e2e_") as tmp:
        for k in range(runs):
            cmd = [*MAVFORMATION, "scenario", "run", str(ROOT / "tools" / "scenarios" / scenario)]
            cmd += ["--out", str(Path(tmp) / f"r{k}"), "--quiet"]
            if not plots:
                cmd.append("--no-plots")
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            walls.append(time.perf_counter() - t0)
    walls.sort()
    return {"best_s": round(walls[0], 3), "median_s": round(walls[len(walls) // 2], 3)}


def import_time(module: str = "mavformation.scenario.offline") -> float:
    """Wall time of a fresh interpreter importing ``module`` (the CLI's fixed cost), s; after
    ``compile_bytecode``."""
    compile_bytecode()
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", f"import {module}"], check=True)
    return round(time.perf_counter() - t0, 3)


_BIG = """
import dataclasses, json, resource, sys, tempfile, time
from pathlib import Path
from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario
name, solver, dur = sys.argv[1], sys.argv[2], float(sys.argv[3])
sc = load_scenario(Path(sys.argv[4]) / f"{name}.toml")
c = dataclasses.replace(sc.controller, solver=solver)
sc = dataclasses.replace(sc, duration_s=dur, settle_time_s=min(sc.settle_time_s, dur / 2),
                         controller=c)
import mavformation.scenario.offline as offline
report_s = []
build_report = offline.build_report
def timed_report(*a, **k):  # the summary after the flight (its pairs grow as V^2)
    t = time.perf_counter()
    try:
        return build_report(*a, **k)
    finally:
        report_s.append(time.perf_counter() - t)
offline.build_report = timed_report
with tempfile.TemporaryDirectory() as d:
    t0, c0 = time.perf_counter(), time.process_time()
    run_scenario(sc, Path(d), plots=False, record_timing=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
flight = wall - sum(report_s)
print(json.dumps({"rtf": round(dur / wall, 3), "wall_s": round(wall, 1), "flown_s": dur,
                  "cpu_s": round(cpu, 1), "report_s": round(sum(report_s), 1),
                  "flight_rtf": round(dur / flight, 3), "max_rss_mib": round(rss)}))
"""


def big_swarm(name: str, solver: str, flown_s: float) -> dict[str, Any]:
    """Real-time factor and peak memory (max RSS) of ``name`` flown ``flown_s`` offline, in a
    fresh process so that the memory is this run's alone."""
    scen = str(ROOT / "tools" / "scenarios")
    cmd = [sys.executable, "-c", _BIG, name, solver, str(flown_s), scen]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    result: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    return result


def _get(d: dict[str, Any], *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _met(ok: bool | None) -> str:
    return "not measured" if ok is None else ("met" if ok else "not met")


def _big_figure(key: str, v: dict[str, Any]) -> str:
    """One large swarm's figures: the whole run's real-time factor (and the flight's alone,
    without the summary, where measured), its peak memory."""
    flight = f" (flight alone {v['flight_rtf']}x)" if "flight_rtf" in v else ""
    return f"{key} {v['rtf']}x{flight}, {v['max_rss_mib']} MiB ({v['flown_s']} s flown)"


def _lockstep_cells(b: dict[str, Any]) -> tuple[str, str]:
    """The lockstep row's figure and verdict: the swarm's (tools/bench_lockstep_swarm.py:
    ``mavformation swarm --lockstep`` of Fig 9(b), MPC agents over MAVLink and Zenoh), beside
    the vehicle side alone (an instant answerer: an upper bound on the swarm's factor)."""
    lk, sw = _get(b, "lockstep"), _get(b, "lockstep_swarm")
    alone = None if not isinstance(lk, dict) else lk.get("real_time_factor")
    side = "" if alone is None else f"vehicle side alone (instant answers) {alone}x"
    if not isinstance(sw, dict) or "real_time_factor" not in sw:
        return (f"{side}; swarm not run" if side else "—"), _met(None)
    cpu = sw.get("cpu_ms_per_step", {})
    ours = (
        f"swarm (Fig 9(b), 3 agents): {sw['real_time_factor']}x while stepping, "
        f"{sw['end_to_end_factor']}x end to end; CPU per 20 ms step: agent {cpu.get('agent')} ms, "
        f"sim-vehicles {cpu.get('sim_vehicles')} ms (3 vehicles); {side}"
    )
    return ours, _met(sw["real_time_factor"] >= 10.0)


def targets_table(b: dict[str, Any]) -> str:
    """Markdown: the issue's table with this run's figures (``b``: bench.json's content)."""
    rows = []
    for solver in ("osqp", "daqp"):
        s = _get(b, "mpc_step_us", f"{solver}/6")
        ours = "—" if s is None else f"{solver.upper()}: p50 {s['p50']} us, p99 {s['p99']} us"
        ok = None if s is None else s["p50"] <= 50 and s["p99"] <= 300
        rows.append(("agent step, 6 neighbours, paper settings", "p50 <= 50 us, p99 <= 300 us",
                     ours, PEERS["step"], _met(ok)))  # fmt: skip
    rtf = _get(b, "offline_real_time_factor") or {}
    r100 = {k: v for k, v in rtf.items() if k.startswith(("grid_100/", "v_100/", "ring_100/"))}
    ours = ", ".join(f"{k} {v}x" for k, v in r100.items()) or "—"
    ok = None if not r100 else max(r100.values()) >= 5.0
    rows.append(("100 vehicles offline", ">= 5x real time", ours, PEERS["offline_100"], _met(ok)))
    big = _get(b, "big_swarm") or {}
    ours = ", ".join(_big_figure(k, v) for k, v in big.items()) or "—"
    big1000 = {k: v for k, v in big.items() if k.startswith("grid_1000/")}
    ok = (
        None
        if not big1000
        else any(v["rtf"] >= 0.5 and v["max_rss_mib"] < 4096 for v in big1000.values())
    )
    rows.append(("1000 vehicles offline",
                 ">= 0.5x real time, memory < 4 GiB", ours,
                 PEERS["offline_1000"], _met(ok)))  # fmt: skip
    e2e = _get(b, "end_to_end") or {}
    p, n = e2e.get("plots"), e2e.get("no_plots")
    ours = "—" if p is None else (
        f"{p['best_s']} s (median {p['median_s']} s); --no-plots {n['best_s']} s; "
        f"imports {e2e.get('import_s')} s"
    )  # fmt: skip
    ok = None if p is None else p["best_s"] < 1.5
    rows.append(("paper Fig 9(b), `scenario run` end to end, plots included", "< 1.5 s", ours,
                 PEERS["e2e"], _met(ok)))  # fmt: skip
    sil = _get(b, "sil_capacity")
    ours = "—" if sil is None else (f"largest with < 1 % missed, none failed safe, vehicles in "
                                    f"real time: {sil['vehicles']} vehicles")  # fmt: skip
    ok = None if sil is None else sil["vehicles"] >= 50
    rows.append(("real-time SIL", "50 vehicles < 1 % missed steps, none failed safe", ours,
                 PEERS["sil"], _met(ok)))  # fmt: skip
    ours, verdict = _lockstep_cells(b)
    rows.append(("lockstep SIL, 3 vehicles", ">= 10x real time", ours, PEERS["lockstep"], verdict))
    lines = [
        "| what | target | ours (this run) | peers (published) | |",
        "| --- | --- | --- | --- | --- |",
    ]
    lines += [f"| {a} | {t} | {o} | {p} | {m} |" for a, t, o, p, m in rows]
    start, end = b.get("load_avg_1min_start"), b.get("load_avg_1min_end")
    load = f"load average {start} at the start, {end} at the end"
    kept = b.get("kept")
    if isinstance(kept, dict):
        load += (
            f"; {', '.join(kept['sections'])} kept from an earlier run (load "
            f"{kept['load_avg_1min_start']} to {kept['load_avg_1min_end']})"
        )
    ab = b.get("offline_batch_ab")
    if isinstance(ab, dict) and ab:
        pairs = ", ".join(
            f"{k} {v.get('alone_over_batched_cpu', '?')}x CPU time "
            f"({v['alone_rtf']}x -> {v['batched_rtf']}x real time)"
            for k, v in ab.items()
        )
        load += (
            f".\n\nOffline, the agents' QPs solved together against one by one (interleaved in "
            f"this run, median of the CPU-time ratios alone / together): {pairs}"
        )
    return "\n".join(lines) + f"\n\nMachine: {b.get('machine', '?')}; {load}.\n"


def _sil_rows(sil: Any) -> list[str]:
    """The real-time SIL runs (tools/bench_sil.py): the target's three conditions, and the CPU
    per vehicle-step of the vehicles' process (its whole run) and of the agents' threads (the
    mission's steady part): Python ("main": the missions' loop; "python threads": MAVLink
    receive, Zenoh callbacks) and Zenoh's runtime (rx, tx, net, acc)."""
    if not isinstance(sil, dict) or not sil.get("runs"):
        return []
    out = ["", "| real-time SIL (tools/bench_sil.py, grid, 50 Hz) | agents per process | solver "
           "| missed steps | failed safe | vehicles' real-time factor | sim-vehicles CPU us per "
           "vehicle-step | agents' CPU us per vehicle-step: main, Python threads, Zenoh | load |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for r in sil["runs"]:
        sv, th = r.get("sim_vehicles") or {}, (r.get("threads") or {}).get("us_per_vehicle_step")
        sim = "—" if not sv.get("ticks") else round(1e6 * sv["cpu_s"] / sv["ticks"] / r["vehicles"])
        ag = (th or {}).get("agent", {})
        zen = sum(v for k, v in ag.items() if k not in ("main", "python threads"))
        cpu = "—" if not ag else (f"{ag.get('main', 0):.0f}, {ag.get('python threads', 0):.0f}, "
                                  f"{zen:.0f}")  # fmt: skip
        stop = r.get("aborted_at_real_time_factor")
        rtf = f"{r.get('flight_real_time_factor')}x" + ("" if stop is None else " (stopped)")
        out.append(f"| {r['vehicles']} vehicles | {r['per_process']} | {r.get('solver') or 'osqp'} "
                   f"| {r['missed_pct']} % | {r.get('failsafe_vehicles')} | {rtf} | {sim} | {cpu} "
                   f"| {r.get('load_avg_1min', '—')} |")  # fmt: skip
    return out


def speed_table(b: dict[str, Any]) -> str:
    """Markdown for docs/speed.md: the step's figures, its instruction count and the large swarms
    of one bench.json, with the run's load (``make docs-tables`` writes it)."""
    lines = ["| agent step (paper settings) | p50 us | p99 us | steps that needed the solver |",
             "| --- | --- | --- | --- |"]  # fmt: skip
    for key, v in (_get(b, "mpc_step_us") or {}).items():
        solver, n = key.split("/")
        lines.append(f"| {solver.upper()}, {n} neighbours | {v['p50']} | {v['p99']} | "
                     f"{v['solver_steps_pct']} % |")  # fmt: skip
    ins = _get(b, "step_instructions") or {}
    if "this_tree" in ins:
        lines += ["", "| instructions per step (callgrind), 6 neighbours | OSQP | DAQP |",
                  "| --- | --- | --- |"]  # fmt: skip
        for label, name in (("base", "before this work"), ("this_tree", "this tree")):
            if label in ins:
                r = ins[label]
                cells = [f"{r[k]:,}" if k in r else "—" for k in ("osqp/6", "daqp/6")]
                lines.append(f"| {name} | {' | '.join(cells)} |")
    big = _get(b, "big_swarm") or {}
    if big:
        lines += ["", "| large swarm offline (DAQP) | flown s | real-time factor | flight alone "
                  "| summary s | CPU s | flown s / CPU s | peak memory MiB |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
        for k, v in big.items():
            cpu = v.get("cpu_s")
            per_cpu = "—" if not cpu else f"{v['flown_s'] / cpu:.3f}"
            lines.append(f"| {k.split('/')[0]} | {v['flown_s']} | {v['rtf']}x | "
                         f"{v.get('flight_rtf', '—')}x | {v.get('report_s', '—')} | "
                         f"{cpu or '—'} | {per_cpu} | {v['max_rss_mib']} |")  # fmt: skip
    lines += _lockstep_swarm_rows(_get(b, "lockstep_swarm"))
    lines += _sil_rows(_get(b, "sil_capacity"))
    c = _get(b, "mavlink_codec_us_per_step")
    if isinstance(c, dict):
        lines += ["", "| MAVLink framing per step, CPU us (tools/bench_mavlink_codec.py) "
                  "| pymavlink | mavlink_common/frame_codec.py | ratio |",
                  "| --- | --- | --- | --- |"]  # fmt: skip
        for side, what in (
            ("agent", "agent: parse the step's API datagrams, pack the answer"),
            ("vehicle", "vehicle: pack the step's API streams, parse the answer"),
        ):
            lines.append(f"| {what} | {c[side + '/pymavlink']} | {c[side + '/frame_codec']} | "
                         f"{c[side + '/ratio']}x |")  # fmt: skip
    start, end = b.get("load_avg_1min_start"), b.get("load_avg_1min_end")
    kept = b.get("kept")
    note = f"load average {start} at the start, {end} at the end"
    if isinstance(kept, dict):
        note += f" ({', '.join(kept['sections'])} kept from an earlier run)"
    return "\n".join(lines) + f"\n\nMachine: {b.get('machine', '?')}; {note}.\n"


def _lockstep_swarm_rows(sw: Any) -> list[str]:
    """docs/speed.md: the lockstep swarm's factor and its CPU per control step by thread."""
    if not isinstance(sw, dict) or "cpu_ms_per_step" not in sw:
        return []
    cpu, th = sw["cpu_ms_per_step"], sw.get("agent_threads_ms_per_step", {})
    zenoh = round(sum(v for k, v in th.items() if k not in ("main", "python threads")), 3)
    return ["", "| lockstep swarm, Fig 9(b), 3 vehicles | while stepping | end to end | CPU ms "
            "per step: one agent (main thread, Python threads, Zenoh's threads) | sim-vehicles "
            "(3 vehicles) | load |", "| --- | --- | --- | --- | --- | --- |",
            f"| `tools/bench_lockstep.py --swarm` | {sw['real_time_factor']}x | "
            f"{sw['end_to_end_factor']}x | {cpu['agent']} ({th.get('main', '—')}, "
            f"{th.get('python threads', '—')}, {zenoh}) | {cpu['sim_vehicles']} | "
            f"{sw.get('load_avg_1min', '—')} |"]  # fmt: skip


def bench_e2e(out: dict[str, Any], quick: bool) -> None:
    print("\nEnd to end: `mavformation scenario run paper_fig9b.toml` in a fresh process (s)")
    runs = 1 if quick else 3
    e2e = {
        "plots": end_to_end("paper_fig9b.toml", True, runs),
        "no_plots": end_to_end("paper_fig9b.toml", False, runs),
        "import_s": import_time(),
    }
    out["end_to_end"] = e2e
    print(f"  {e2e}")


def bench_big(out: dict[str, Any], quick: bool) -> None:
    flown = 0.2 if quick else 1.0
    out["big_swarm"] = res = {}
    for name in ("grid_250", "grid_1000"):
        print(f"\nLarge swarm offline: {name}, {flown} s flown, fresh process")
        res[f"{name}/daqp"] = r = big_swarm(name, "daqp", flown)
        print(f"  {r}")


if __name__ == "__main__":
    path = Path(sys.argv[1] if len(sys.argv) > 1 else "bench.json")
    print(targets_table(json.loads(path.read_text())))
