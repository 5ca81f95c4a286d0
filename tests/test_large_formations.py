"""The large-formation scenarios (tools/make_formation.py) load, and a 10-vehicle one flies.

Tolerance: rule pairs stay at least D - 5 cm apart along their dominant axis (the same reaction
lag as Fig 11, now at 1 m/s); after the start (the vehicles start at rest under a structure
already at 1 m/s) the formation tracks within 15 cm through the 45 deg turn (measured 13 cm, in
the turn: a pair's dominant axis switches there, which moves its rows from one axis to the other).
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "tools" / "scenarios"


@pytest.mark.parametrize("shape", ["grid", "v", "ring"])
@pytest.mark.parametrize("count", [10, 30, 100])
def test_large_scenarios_load_with_bounded_neighbour_sets(shape: str, count: int) -> None:
    sc = load_scenario(SCENARIOS / f"{shape}_{count}.toml")
    assert len(sc.vehicles) == count
    # the radius rule bounds every vehicle's neighbour set whatever the formation's size
    assert max(len(v.collision) for v in sc.vehicles) <= 8
    assert sc.controller.collision_axes == "dominant"


def test_ring_10_flies_the_line_and_the_turn(tmp_path: Path) -> None:
    sc = load_scenario(SCENARIOS / "ring_10.toml")
    sc = dataclasses.replace(sc, duration_s=14.0)  # 8 s straight, 6 s of the turn
    run_scenario(sc, tmp_path, record_timing=False, plots=False)
    pos: dict[int, list[list[float]]] = {}
    err: list[float] = []
    with (tmp_path / "telemetry.csv").open() as fh:
        for r in csv.DictReader(fh):
            p = [float(r[k]) for k in ("x_m", "y_m", "z_m")]
            pos.setdefault(int(r["vehicle"]), []).append(p)
            if float(r["t_s"]) >= sc.settle_time_s:
                ref = [float(r[k]) for k in ("ref_x_m", "ref_y_m", "ref_z_m")]
                err.append(float(np.linalg.norm(np.subtract(p, ref))))
    arr = {k: np.array(v) for k, v in pos.items()}
    worst = np.inf
    for v in sc.vehicles:
        for rule in v.collision:
            rel = np.abs(arr[v.vehicle_id] - arr[rule.neighbour_id])
            d = np.asarray(rule.d_m)
            # margin on the best axis relative to D, per instant
            ratio = np.max(np.where(d > 0, rel / np.where(d > 0, d, 1.0), 0.0), axis=1)
            worst = min(worst, float(np.min(ratio)) * float(d.max()))
    print(f"ring_10: worst dominant-axis separation {worst:.3f} m, max error {max(err):.3f} m")
    assert worst >= 1.0 - 0.05
    assert max(err) <= 0.15
