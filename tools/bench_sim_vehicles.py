"""CPU per control step of sim-vehicles' swarm, its airframes one by one against the runner's
batch (sim_vehicles/runner.py ``advance_all``: fleet.step_many from MIN_BATCH vehicles on), in
interleaved rounds in one process (real sockets: run inside ``unshare -n``); and whether both
ways leave every vehicle in the same state, bit for bit.

    .venv/bin/python tools/bench_sim_vehicles.py --vehicles 50 --ticks 100
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np

from sim_vehicles import cli
from sim_vehicles.runner import Runner
from sim_vehicles.vehicle import SimVehicle


def _fleet(n: int, base: int) -> list[SimVehicle]:
    a = cli.build_parser().parse_args([
        "--count", str(n), "--in-air", "--api-port-base", str(base),
        "--api-local-base", str(base + 200), "--gcs-port", str(base + 400),
        "--gcs-local-base", str(base + 500),
    ])  # fmt: skip
    return [SimVehicle(c, time.monotonic()) for c in cli.build_configs(a)]


def _same(x: SimVehicle, y: SimVehicle) -> bool:
    sx, sy = x.airframe.state, y.airframe.state
    return x.k == y.k and all(
        np.array_equal(np.asarray(getattr(sx, f.name)), np.asarray(getattr(sy, f.name)))
        for f in dataclasses.fields(sx)
    )


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, default=50)
    ap.add_argument("--ticks", type=int, default=100, help="control steps per round")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    n = args.vehicles
    alone, batched = _fleet(n, 31000), _fleet(n, 33000)
    runner = Runner(batched, lockstep=False, step_s=0.02)
    res: dict[str, list[float]] = {"one by one (advance)": [], "runner (advance_all)": []}
    try:
        for _ in range(args.rounds):
            t = time.process_time()
            for _ in range(args.ticks):
                for v in alone:
                    v.advance()
            res["one by one (advance)"].append((time.process_time() - t) / args.ticks)
            t = time.process_time()
            for _ in range(args.ticks):
                runner.advance_all()
            res["runner (advance_all)"].append((time.process_time() - t) / args.ticks)
        same = all(_same(x, y) for x, y in zip(alone, batched, strict=True))
    finally:
        runner.close()
        for v in alone:
            v.close()
    load = os.getloadavg()[0]
    for k, v in res.items():
        best, med = min(v), sorted(v)[len(v) // 2]
        print(f"{k}: CPU per tick of {n} vehicles: best {1e3 * best:.2f} ms, median "
              f"{1e3 * med:.2f} ms ({1e6 * best / n:.0f} us per vehicle-step, best)")  # fmt: skip
    print(f"states identical: {same}; load average {load:.1f}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
