"""Benchmarks: figures measured in one run, printed as a table and written to bench.json.

    make bench            (or: .venv/bin/python tools/bench.py [--quick])

Timing lives here, never in tests: this machine is shared and noisy, so read ratios measured in
the same run rather than absolute numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from mavformation.agent import AgentConfig, FormationAgent
from mavformation.config import load_scenario
from mavformation.core.formation import VirtualStructure
from mavformation.core.params import CollisionRule, Formation, FormationSlot, MpcConfig
from mavformation.ports import NeighbourState, OwnState
from mavformation.scenario import run_scenario

ROOT = Path(__file__).resolve().parent.parent


def _pct(samples_us: list[float]) -> dict[str, float]:
    a = np.asarray(samples_us)
    return {
        "p50": round(float(np.percentile(a, 50)), 1),
        "p99": round(float(np.percentile(a, 99)), 1),
        "max": round(float(a.max()), 1),
    }


def mpc_step(n_neighbours: int, solver: str, steps: int) -> dict[str, float]:
    """Agent step (bounds update + solve + thrust/attitude) at the paper's settings, flying a
    straight line past neighbours that sit 2 m to the side with D = [0, 1, 0] (rows active)."""
    cfg = MpcConfig(solver=solver)  # type: ignore[arg-type]
    slots = (FormationSlot(1, (0.0, 0.0, 0.0)),)
    structure = VirtualStructure(Formation(slots=slots))
    rules = tuple(CollisionRule(j + 2, (0.0, 1.0, 0.0)) for j in range(n_neighbours))
    agent = FormationAgent(AgentConfig(1, cfg, rules), structure)
    pos = np.array([0.0, 2.0, 2.0])
    vel = np.array([0.5, 0.0, 0.0])
    times = []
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
        agent.step(own, nbs)
        times.append((time.perf_counter() - t0) * 1e6)
    return _pct(times[20:])


def offline_rtf(name: str, solver: str) -> float:
    sc = load_scenario(ROOT / "tools" / "scenarios" / f"{name}.toml")
    sc = dataclasses.replace(sc, controller=dataclasses.replace(sc.controller, solver=solver))
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run_scenario(sc, Path(d), plots=False)
        wall = time.perf_counter() - t0
    return round(sc.duration_s / wall, 2)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer steps (a smoke run)")
    ap.add_argument("--out", default="bench.json")
    args = ap.parse_args()
    steps = 300 if args.quick else 2000
    out: dict[str, object] = {
        "machine": f"{platform.machine()}, {platform.processor() or '?'}, "
        f"python {platform.python_version()}",
        "mpc_step_us": {},
        "offline_real_time_factor": {},
    }
    print("MPC step (us), paper settings, collision rows active")
    print(f"{'neighbours':>10} {'solver':>6} {'p50':>8} {'p99':>8} {'max':>8}")
    for solver in ("osqp", "daqp"):
        for n in (0, 2, 6, 12):
            r = mpc_step(n, solver, steps)
            out["mpc_step_us"][f"{solver}/{n}"] = r  # type: ignore[index]
            print(f"{n:>10} {solver:>6} {r['p50']:>8} {r['p99']:>8} {r['max']:>8}")
    print("\nOffline runner, real-time factor (simulated s / wall s)")
    for name in ("paper_fig8", "paper_fig11"):
        for solver in ("osqp", "daqp"):
            rtf = offline_rtf(name, solver)
            out["offline_real_time_factor"][f"{name}/{solver}"] = rtf  # type: ignore[index]
            print(f"{name:>14} {solver:>6} {rtf:>8}x")
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"\nwritten: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
