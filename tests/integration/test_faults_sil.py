"""Issue 5's figure: paper Fig 10 in real time through the SIL swarm under network faults.

20 % loss and 50 ms jitter on every agent's received neighbour states (Zenoh side), 10 % loss
in both directions between each vehicle and its agent (MAVLink side, one UDP relay each).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from mavformation.launch.faults import FaultSpec
from mavformation.launch.loopback import free_swarm_ports
from mavformation.launch.swarm import SwarmOptions, run_swarm
from mavformation.scenario.load import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "tools" / "scenarios"

# The agent's setting for a lossy network: neighbour_prediction = "constant_velocity" (docs/mpc.md).
# With the paper's hold rule the neighbour pushed into vehicle 1 keeps coming at ~0.15-0.2 m/s
# (the push is 99 % of its lateral authority, so it cannot stop) while vehicle 1 holds it still
# in its plan and lags it by ~v tau; `make fault-sweep` measures both (README, reliability).
NETWORKED = ("controller.neighbour_prediction=constant_velocity",)
# Source: offline exact run of paper_fig10.toml with NETWORKED: 1.029 m (hold: 0.972 m). What the
# faults can take, bounded from the geometry: vehicle 1 makes room at vehicle 2's speed, <= 0.2
# m/s, planned from neighbour states up to ~150 ms old (20 % loss: runs of 4 lost states are
# likely over the ~700 of the constrained phase, 80 ms, plus 50 ms of jitter and one period of
# skew; extrapolated with the state's velocity, so only the velocity's change over that age
# counts, ~0.1 m/s^2 * 0.15 s * 0.15 s ~ 0.2 cm) and own states 10 % lost (the vehicle keeps the
# previous setpoint 20 ms more: ~1 cm), plus real time's solve latency and inner-loop lag (~2
# cm): ~3 cm below the offline 1.029 m. The bound: the paper's 1 m with a 3 cm tolerance.
# Measured (2 shared cores, load 6-8): 1.018, 1.030, 1.031 m; `make fault-sweep`: 1.015-1.039 m
# over 4 seeds, and 0.832-0.981 m with the paper's hold rule.
TOL_M = 0.03
T_FROM_S = 6.0  # as offline: the rules come on at 5 s
# Flown to 15 s of the figure's 20: the push on vehicle 2 ends at 14 s, and the separation it
# pressed is at its least then (offline: 1.026 m at 14.02 s); once released it recovers (offline
# >= 1.105 m from 14.5 s, >= 1.25 m from 15 s, 1.49 m by 16 s), 0.28 m clear of the bound at the
# end, which no later second nears.
DURATION_S = 15.0


def _tracks(path: Path) -> dict[int, np.ndarray]:
    rows: dict[int, list[list[float]]] = {}
    with path.open() as fh:
        for r in csv.DictReader(fh):
            rows.setdefault(int(r["vehicle"]), []).append([float(r["t_s"]), float(r["y_m"])])
    return {k: np.array(v) for k, v in rows.items()}


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_fig10_real_time_under_zenoh_and_mavlink_faults(tmp_path: Path) -> None:
    sc = load_scenario(SCENARIOS / "paper_fig10.toml", (*NETWORKED, f"duration_s={DURATION_S}"))
    n = len(sc.vehicles)
    opts = SwarmOptions(
        out_dir=tmp_path / "run",
        swarm_name="faults_sil",
        **free_swarm_ports(n, 26000),
        progress=False,
        mavlink_faults=FaultSpec(loss=0.10),
        zenoh_faults=FaultSpec(loss=0.20, jitter_ms=50.0),
        fault_seed=5,
        plots=False,
    )
    rc = run_swarm(sc, opts)  # stops every child it started, on failure too
    out = opts.out_dir
    faults = json.loads((out / "faults.json").read_text())
    print("relays (vehicle -> agent = forward, agent -> vehicle = reverse):")
    for vid, c in faults["relays"].items():
        print(f"  vehicle {vid}: {c}")
    for name, a in faults["agents"].items():
        bus = {k: v for k, v in (a["bus"] or {}).items() if v}
        print(f"  {name}: steps {a['steps']}, own states missed {a['own_missed']}, "
              f"steps with a stale neighbour {a['stale_steps']}; bus {bus}")  # fmt: skip
    assert rc == 0, f"swarm failed: see {out}"
    tr = _tracks(out / "telemetry.csv")
    a, b = tr[1], tr[2]
    a = a[a[:, 0] >= T_FROM_S]
    y2 = np.interp(a[:, 0], b[:, 0], b[:, 1])  # real time: own sample instants differ
    sep = np.abs(a[:, 1] - y2)
    i = int(np.argmin(sep))
    print(f"fig10 real time, faults: min 1-2 y separation after {T_FROM_S} s = {sep[i]:.4f} m "
          f"at t = {a[i, 0]:.2f} s (offline exact 1.029 m; bound {1.0 - TOL_M:.2f} m)")  # fmt: skip
    assert a[-1, 0] >= sc.duration_s - 0.5, "the mission did not run to its end"
    for vid in faults["relays"]:
        fwd = faults["relays"][vid]["forward"]
        assert fwd["dropped"] > 0.05 * fwd["packets"], "the MAVLink faults were not applied"
    for a_ in faults["agents"].values():
        assert a_["bus"]["fault_dropped"] > 0.1 * (a_["bus"]["fault_delayed"] or 1)
    assert sep[i] >= 1.0 - TOL_M, f"1-2 separation {sep[i]:.3f} m < {1.0 - TOL_M:.2f} m"
