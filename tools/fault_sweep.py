"""Fig 10 in real time under the issue's faults, over seeds, for each neighbour prediction.

    make fault-sweep      (or: .venv/bin/python tools/fault_sweep.py [--seeds 1 2 3] [--out F])

Faults (issue 5): 20 % loss and 50 ms jitter on every agent's received neighbour states, 10 %
loss both ways on every MAVLink link. Prints the 1-2 y separation's minimum per run and writes
fault_sweep.json. Each run is a real SIL swarm (processes, UDP, Zenoh on 127.0.0.1), ~30 s.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from mavformation.launch.faults import FaultSpec
from mavformation.launch.loopback import free_swarm_ports
from mavformation.launch.swarm import SwarmOptions, run_swarm
from mavformation.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parent.parent
FIG10 = ROOT / "tools" / "scenarios" / "paper_fig10.toml"
MODES = ("hold", "constant_velocity")
T_FROM_S = 6.0  # the rules come on at 5 s


def min_y_separation(telemetry: Path, a: int = 1, b: int = 2) -> tuple[float, float]:
    """(min |y_a - y_b| after T_FROM_S, its time) from a run's telemetry.csv (b interpolated)."""
    rows: dict[int, list[list[float]]] = {}
    with telemetry.open() as fh:
        for r in csv.DictReader(fh):
            rows.setdefault(int(r["vehicle"]), []).append([float(r["t_s"]), float(r["y_m"])])
    ta, tb = np.array(rows[a]), np.array(rows[b])
    ta = ta[ta[:, 0] >= T_FROM_S]
    sep = np.abs(ta[:, 1] - np.interp(ta[:, 0], tb[:, 0], tb[:, 1]))
    i = int(np.argmin(sep))
    return float(sep[i]), float(ta[i, 0])


def fly(mode: str, seed: int, out: Path, faults: bool = True) -> dict[str, object]:
    sc = load_scenario(FIG10, [f"controller.neighbour_prediction={mode}"])
    n = len(sc.vehicles)
    opts = SwarmOptions(
        out_dir=out,
        swarm_name=f"sweep_{mode}_{seed}",
        **free_swarm_ports(n, 27000),
        progress=False,
        mavlink_faults=FaultSpec(loss=0.10) if faults else None,
        zenoh_faults=FaultSpec(loss=0.20, jitter_ms=50.0) if faults else None,
        fault_seed=seed,
    )
    rc = run_swarm(sc, opts)
    sep, t = min_y_separation(out / "telemetry.csv") if rc == 0 else (float("nan"), float("nan"))
    return {"mode": mode, "seed": seed, "faults": faults, "rc": rc, "min_sep_m": sep, "at_s": t}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    ap.add_argument("--out", default="fault_sweep.json")
    a = ap.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory(prefix="fault_sweep_") as tmp:
        for mode in a.modes:
            for seed in a.seeds:
                r = fly(mode, seed, Path(tmp) / f"{mode}_{seed}")
                runs.append(r)
                print(f"{mode:18s} seed {seed:3d}: rc {r['rc']}, min 1-2 separation "
                      f"{r['min_sep_m']:.3f} m at t = {r['at_s']:.2f} s", flush=True)  # fmt: skip
    print(
        "\nneighbour prediction   runs   min     median   max   (m, 1-2 y separation; paper: >= 1)"
    )
    for mode in a.modes:
        s = np.array([r["min_sep_m"] for r in runs if r["mode"] == mode], dtype=float)
        lo, med, hi = np.nanmin(s), np.nanmedian(s), np.nanmax(s)
        print(f"{mode:22s} {len(s):4d}   {lo:.3f}   {med:.3f}   {hi:.3f}")
    Path(a.out).write_text(json.dumps({"runs": runs}, indent=2) + "\n")
    print(f"written: {a.out}")
    return 0 if all(r["rc"] == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
