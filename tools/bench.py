"""Benchmarks: figures measured in one run, printed as a table and written to bench.json
(``make bench``, or ``.venv/bin/python tools/bench.py [--quick]``).

Timing lives here, never in tests: this machine is shared and noisy, so read ratios measured in
the same run rather than absolute numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mavformation.agent.control import AgentConfig, FormationAgent
from mavformation.agent.ports import NeighbourState, OwnState
from mavformation.core.formation import VirtualStructure
from mavformation.core.params import CollisionRule, Formation, FormationSlot, MpcConfig
from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_targets import bench_big, bench_e2e, targets_table  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SECTIONS = (
    "step", "instr", "qp", "offline", "batch", "e2e", "big", "zenoh", "lockstep", "sil", "view",
)  # fmt: skip


def _pct(samples_us: list[float]) -> dict[str, float]:
    a = np.asarray(samples_us)
    return {
        "p50": round(float(np.percentile(a, 50)), 1),
        "p99": round(float(np.percentile(a, 99)), 1),
        "max": round(float(a.max()), 1),
    }


def cpu_model() -> str:
    """/proc/cpuinfo's model name (platform.processor() is empty on Linux), or "?"."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "?"


def mpc_step(n_neighbours: int, solver: str, steps: int) -> dict[str, float]:
    """Agent step (bounds update + solve + thrust/attitude) at the paper's settings, flying a
    straight line past neighbours that sit 2 m to the side with D = [0, 1, 0]: their rows are
    in the QP; ``solver_steps_pct`` says on how many steps one bound and the solver ran (on the
    others the unconstrained optimum kept every row)."""
    cfg = MpcConfig(solver=solver)  # type: ignore[arg-type]
    slots = (FormationSlot(1, (0.0, 0.0, 0.0)),)
    structure = VirtualStructure(Formation(slots=slots))
    rules = tuple(CollisionRule(j + 2, (0.0, 1.0, 0.0)) for j in range(n_neighbours))
    agent = FormationAgent(AgentConfig(1, cfg, rules), structure)
    pos = np.array([0.0, 2.0, 2.0])
    vel = np.array([0.5, 0.0, 0.0])
    times = []
    solver_steps = 0  # steps whose QP needed the solver (else the unconstrained optimum kept it)
    for k in range(steps):
        t = k * cfg.ts_s
        side = 1.0 if k % 2 else -1.0
        nbs = {
            j + 2: NeighbourState(
                j + 2, t, np.array([t * 0.5 + j, 2.0 + side * (1.2 + 0.05 * j), 2.0]), vel, k
            )
            for j in range(n_neighbours)
        }
        own = OwnState(t, pos + np.array([0.5 * t, 0.002 * np.sin(k / 7), 0.0]), vel, k)
        t0 = time.perf_counter()
        _, report = agent.step(own, nbs)
        times.append((time.perf_counter() - t0) * 1e6)
        solver_steps += report.iterations > 0
    return {**_pct(times[20:]), "solver_steps_pct": round(100.0 * solver_steps / steps, 1)}


def qp_instances(limit: int) -> list[tuple[np.ndarray, ...]]:
    """The QPs vehicle 2 really solves in paper_fig9b (its collision rule on from 5 s), recorded
    from an offline run (the runner solves its agents' QPs in one MpcBatch): (xi, u_prev, ref,
    lo, hi)."""
    from mavformation.core import mpc_batch

    seen: list[tuple[np.ndarray, ...]] = []
    orig = mpc_batch.MpcBatch.solve

    def record(self, xi, u_prev, ref, lo, hi, separation=None):  # type: ignore[no-untyped-def]
        for b in range(xi.shape[0]):
            if np.isfinite(np.asarray(lo[b])).any() and len(seen) < limit:
                seen.append(tuple(np.array(a[b], dtype=float) for a in (xi, u_prev, ref, lo, hi)))
        return orig(self, xi, u_prev, ref, lo, hi, separation)

    mpc_batch.MpcBatch.solve = record  # type: ignore[method-assign]
    try:
        sc = load_scenario(ROOT / "tools" / "scenarios" / "paper_fig9b.toml")
        with tempfile.TemporaryDirectory() as d:
            run_scenario(sc, Path(d), plots=False)
    finally:
        mpc_batch.MpcBatch.solve = orig  # type: ignore[method-assign]
    if not seen:
        raise RuntimeError("qp_instances: no QP with a collision row was recorded")
    return seen


def ours_on(instances: list[tuple[np.ndarray, ...]], solver: str, rescue: str) -> dict[str, float]:
    from mavformation.core.mpc import FormationMpc

    mpc = FormationMpc(MpcConfig(solver=solver, rescue_solver=rescue))  # type: ignore[arg-type]
    times = []
    for inst in instances:
        t0 = time.perf_counter()
        mpc.solve(*inst)
        times.append((time.perf_counter() - t0) * 1e6)
    return _pct(times[5:])


def zenoh_latency(n: int) -> dict[str, float]:
    """Round trip of a neighbour state between two Zenoh peer buses on loopback, at 50 Hz."""
    sys.path.insert(0, str(ROOT / "tools"))
    from bench_plans import peer_pair, round_trip_ms

    a, b = peer_pair()
    try:
        v = np.zeros(3)
        rtt = []
        for k in range(n + 20):
            ms = round_trip_ms(a, b, k, NeighbourState(1, k * 0.02, v, v, k),
                               NeighbourState(2, k * 0.02, v, v, k))  # fmt: skip
            if ms is not None and k >= 20:
                rtt.append(ms)
    finally:
        a.close()
        b.close()
    r = np.asarray(rtt)
    return {"n": int(r.size), "rtt_p50_ms": round(float(np.percentile(r, 50)), 3),
            "rtt_p99_ms": round(float(np.percentile(r, 99)), 3)}  # fmt: skip


def offline_wall_s(name: str, solver: str, duration_s: float | None = None) -> float:
    """Wall time of ``name`` flown offline (``duration_s`` of it), no plots; and its flown s."""
    sc = load_scenario(ROOT / "tools" / "scenarios" / f"{name}.toml")
    sc = dataclasses.replace(sc, controller=dataclasses.replace(sc.controller, solver=solver))
    if duration_s is not None:
        sc = dataclasses.replace(
            sc, duration_s=duration_s, settle_time_s=min(sc.settle_time_s, duration_s / 2)
        )
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run_scenario(sc, Path(d), plots=False)
        return time.perf_counter() - t0


def offline_rtf(name: str, solver: str, duration_s: float | None = None) -> float:
    flown = (
        duration_s
        if duration_s is not None
        else load_scenario(ROOT / "tools" / "scenarios" / f"{name}.toml").duration_s
    )
    return round(flown / offline_wall_s(name, solver, duration_s), 2)


def batch_ab(name: str, solver: str, duration_s: float, rounds: int) -> dict[str, float]:
    """The offline runner with the agents' QPs solved together (scenario/batch_step.py) against
    every agent stepping alone, interleaved in this process: the ratio of this process's CPU
    times (alone / batched, the median of ``rounds`` pairs; CPU time, because on a shared
    machine the wall time is mostly the scheduler's) and each side's best real-time factor."""
    from mavformation.scenario import batch_step

    batched_act = batch_step.SwarmStep.act

    def alone(self: batch_step.SwarmStep) -> list[object]:
        return [loop.act() for loop in self.loops]

    cpu: dict[str, list[float]] = {"batched": [], "alone": []}
    walls: dict[str, list[float]] = {"batched": [], "alone": []}
    try:
        for _ in range(rounds):
            for side, act in (("batched", batched_act), ("alone", alone)):
                batch_step.SwarmStep.act = act  # type: ignore[method-assign,assignment]
                c0 = time.process_time()
                walls[side].append(offline_wall_s(name, solver, duration_s))
                cpu[side].append(time.process_time() - c0)
    finally:
        batch_step.SwarmStep.act = batched_act  # type: ignore[method-assign]
    ratios = sorted(a / b for a, b in zip(cpu["alone"], cpu["batched"], strict=True))
    return {
        "alone_over_batched_cpu": round(ratios[len(ratios) // 2], 2),
        "batched_rtf": round(duration_s / min(walls["batched"]), 3),
        "alone_rtf": round(duration_s / min(walls["alone"]), 3),
        "rounds": rounds,
    }


def bench_batch_ab(out: dict[str, object], quick: bool) -> None:
    print("\nOffline: agents' QPs solved together vs one by one (interleaved, same process)")
    runs = [("paper_fig9b", "osqp", 25.0), ("grid_100", "daqp", 2.0)]
    if quick:
        runs = [("paper_fig9b", "osqp", 10.0), ("grid_30", "daqp", 1.0)]
    res = {}
    for name, solver, dur in runs:
        res[f"{name}/{solver}"] = r = batch_ab(name, solver, dur, 1 if quick else 3)
        print(f"{name:>14} {solver:>6} {r}")
    out["offline_batch_ab"] = res


def main() -> int:
    ap = argparse.ArgumentParser(description="benchmarks: a table on stdout, bench.json")
    ap.add_argument("--quick", action="store_true", help="fewer steps (a smoke run)")
    ap.add_argument("--out", default="bench.json")
    ap.add_argument(
        "--only",
        nargs="+",
        choices=SECTIONS,
        default=SECTIONS,
        help="run only these sections (default: all)",
    )
    ap.add_argument(
        "--keep-from",
        type=Path,
        help="copy the sections not run (--only) from this earlier bench.json, marked as kept",
    )
    ap.add_argument(
        "--instr-base",
        type=Path,
        help="instr: also count another tree of the project (tools/bench_instr.py --base)",
    )
    args = ap.parse_args()
    steps = 300 if args.quick else 2000
    out: dict[str, object] = {
        "machine": f"{platform.machine()}, {cpu_model()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}",
        "load_avg_1min_start": round(os.getloadavg()[0], 1),
        "mpc_step_us": {},
        "offline_real_time_factor": {},
    }
    if "step" in args.only:
        bench_steps(out, steps)
    if "instr" in args.only:  # instructions per step (callgrind; robust under load)
        from bench_instr import bench_instr

        print("\nAgent step, instructions per step (callgrind), 6 neighbours")
        out["step_instructions"] = ins = bench_instr(args.instr_base)
        print(f"  {ins}")
    if "qp" in args.only:
        bench_qp(out, args.quick)
    if "offline" in args.only:
        bench_offline(out, args.quick)
    if "batch" in args.only:
        bench_batch_ab(out, args.quick)
    if "e2e" in args.only:
        bench_e2e(out, args.quick)
    if "big" in args.only:
        bench_big(out, args.quick)
    if "zenoh" in args.only:
        print("\nZenoh neighbour state, round trip between two peers at 50 Hz")
        z = zenoh_latency(100 if args.quick else 500)
        out["zenoh_round_trip"] = z
        print(f"  {z}")
    if "lockstep" in args.only:
        sys.path.insert(0, str(ROOT / "tools"))
        from bench_lockstep import lockstep_timing

        print("\nLockstep: one sim-vehicles --lockstep process, an agent answering at once")
        out["lockstep"] = lk = lockstep_timing(200 if args.quick else 500)
        print(f"  {lk}")
        from bench_lockstep_swarm import bench_lockstep_swarm

        bench_lockstep_swarm(out, args.quick)
    if "sil" in args.only:
        bench_sil_capacity(out, args.quick)
    if "view" in args.only:  # the view's cost to the control step (tools/bench_view.py)
        sys.path.insert(0, str(ROOT / "tools"))
        from bench_view import bench_view

        print("\nThe view (docs/view.md): Fig 11 offline, one control step of 3 vehicles (us)")
        out["view_step_us"] = vw = bench_view(args.quick)
        print(f"  {vw}")
    out["load_avg_1min_end"] = round(os.getloadavg()[0], 1)
    if args.keep_from is not None:
        keep_sections(out, json.loads(args.keep_from.read_text()))
    print("\nAgainst issue 12's targets\n" + targets_table(out))
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"\nwritten: {args.out}")
    return 0


SECTION_KEYS = {
    "step": ("mpc_step_us",), "instr": ("step_instructions",), "qp": ("qp_solve_us",),
    "offline": ("offline_real_time_factor",),
    "batch": ("offline_batch_ab",), "e2e": ("end_to_end",), "big": ("big_swarm",),
    "zenoh": ("zenoh_round_trip",), "sil": ("sil_capacity",),
    "lockstep": ("lockstep", "lockstep_swarm", "mavlink_codec_us_per_step"),
    "view": ("view_step_us",),
}  # fmt: skip


def keep_sections(out: dict[str, object], earlier: dict[str, object]) -> None:
    """The sections of ``earlier`` that this run did not measure, copied under their keys and
    listed in ``kept`` with that run's load (the table says which figures are not this run's)."""
    kept = []
    for keys in SECTION_KEYS.values():
        for key in keys:
            if key in earlier and (key not in out or out[key] == {}):
                out[key] = earlier[key]
                kept.append(key)
    if kept:
        start, end = earlier.get("load_avg_1min_start"), earlier.get("load_avg_1min_end")
        out["kept"] = {"sections": kept, "load_avg_1min_start": start, "load_avg_1min_end": end}


def bench_sil_capacity(out: dict[str, object], quick: bool) -> None:
    """The real-time SIL swarm at growing sizes, the largest meeting bench_sil.real_time_ok;
    then 50 vehicles in two agent hosts (25 agents each, DAQP) against one process per agent."""
    sys.path.insert(0, str(ROOT / "tools"))
    from bench_sil import fly, real_time_ok

    points = [(3, 1, None), (10, 1, None)] if quick else [
        (10, 1, None), (20, 1, None), (30, 1, None), (50, 1, None), (50, 25, "daqp"),
    ]  # fmt: skip
    print("\nSIL capacity: real time, 50 Hz, grid, 12 s (agents per process, solver)")
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_sil_") as tmp:
        for i, (n, k, solver) in enumerate(points):
            port = 30000 + 1000 * (i % 2)  # two blocks in turn (bench_sil.main)
            r = fly(n, 6.0 if quick else 12.0, port, Path(tmp), k, solver=solver)
            runs.append(r)
            print(f"  {n:3d} vehicles, {k} per process, {r['solver']}: missed {r['missed_pct']} % "
                  f"of {r['steps']} steps, failed safe {r.get('failsafe_vehicles')}, vehicles at "
                  f"{r['flight_real_time_factor']}x real time, sim-vehicles {r['sim_vehicles']}, "
                  f"CPU {r['threads']}, rc {r['rc']}, load {r['load_avg_1min']}")  # fmt: skip
    ok = [int(str(r["vehicles"])) for r in runs if real_time_ok(r)]
    cap = max(ok, default=0)
    print(f"  capacity (largest size tried that met every condition): {cap}")
    out["sil_capacity"] = {"vehicles": cap, "runs": runs}


def bench_steps(out: dict[str, object], steps: int) -> None:
    print("MPC step (us), paper settings, collision rows active")
    print(f"{'neighbours':>10} {'solver':>6} {'p50':>8} {'p99':>8} {'max':>8} {'QP solver %':>12}")
    for solver in ("osqp", "daqp"):
        for n in (0, 2, 6, 12):
            r = mpc_step(n, solver, steps)
            out["mpc_step_us"][f"{solver}/{n}"] = r  # type: ignore[index]
            print(
                f"{n:>10} {solver:>6} {r['p50']:>8} {r['p99']:>8} {r['max']:>8} "
                f"{r['solver_steps_pct']:>12}"
            )


def bench_qp(out: dict[str, object], quick: bool) -> None:
    print("\nThe QPs of paper_fig9b's vehicle 2 with its rule on (recorded), solve only (us)")
    inst = qp_instances(300 if quick else 1000)
    qp: dict[str, object] = {
        "instances": len(inst),
        "osqp+daqp_rescue": ours_on(inst, "osqp", "daqp"),
        "osqp_only": ours_on(inst, "osqp", "none"),
        "daqp": ours_on(inst, "daqp", "daqp"),
    }
    try:
        sys.path.insert(0, str(ROOT / "tools"))
        from bench_cvxpy import time_cvxpy, time_cvxpy_rebuilt

        qp["cvxpy_osqp"] = time_cvxpy(MpcConfig(), inst)
        ratio = qp["cvxpy_osqp"]["p50"] / qp["osqp_only"]["p50"]  # type: ignore[index]
        qp["cvxpy_over_osqp_p50"] = round(ratio, 1)
        qp["cvxpy_rebuilt_each_step"] = time_cvxpy_rebuilt(MpcConfig(), inst)
        ratio = qp["cvxpy_rebuilt_each_step"]["p50"] / qp["osqp_only"]["p50"]  # type: ignore[index]
        qp["cvxpy_rebuilt_over_osqp_p50"] = round(ratio, 1)
    except ImportError:
        qp["cvxpy_osqp"] = "cvxpy not installed (pip install .[bench])"
    for k, v in qp.items():
        print(f"{k:>20} {v}")
    out["qp_solve_us"] = qp


def bench_offline(out: dict[str, object], quick: bool) -> None:
    print("\nOffline runner, real-time factor (simulated s / wall s)")
    runs = [("paper_fig8", None), ("paper_fig11", None), ("grid_10", None)]
    if not quick:
        runs += [("grid_30", 6.0), ("grid_100", 3.0)]
    for name, dur in runs:
        for solver in ("osqp", "daqp"):
            rtf = offline_rtf(name, solver, dur)
            out["offline_real_time_factor"][f"{name}/{solver}"] = rtf  # type: ignore[index]
            print(f"{name:>14} {solver:>6} {rtf:>8}x" + (f"  ({dur} s flown)" if dur else ""))


if __name__ == "__main__":
    raise SystemExit(main())
