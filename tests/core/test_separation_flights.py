"""The half-space rule in offline flights (6-DOF vehicles, exact solver: deterministic)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavformation.scenario.load import load_scenario, loads_scenario
from mavformation.scenario.offline import run_scenario
from mavformation.scenario.report import read_tracks

REPO = Path(__file__).resolve().parents[2]

DIAGONAL = """
name = "diagonal_pair"
duration_s = 8.0
settle_time_s = 4.0
start = "air"
protection_radius_m = 0.3
[controller]
solver = "daqp"
collision_axes = "dominant"
neighbour_prediction = "constant_velocity"
[formation.trajectory]
origin_enu_m = [0.0, 0.0, 2.0]
speed_m_s = 0.5
heading0_enu_rad = 0.7853981633974483
[[formation.slots]]
vehicle_id = 1
offset_m = [0.65, 0.0, 0.0]
[[formation.slots]]
vehicle_id = 2
offset_m = [-0.65, 0.0, 0.0]
[[vehicles]]
vehicle_id = 1
start_enu_m = [0.459619, 0.459619, 2.0]
[[vehicles.collision]]
neighbour_id = 2
d_m = [1.0, 1.0, 0.0]
active_from_s = 1.0
[[vehicles]]
vehicle_id = 2
start_enu_m = [-0.459619, -0.459619, 2.0]
[[vehicles.collision]]
neighbour_id = 1
d_m = [1.0, 1.0, 0.0]
active_from_s = 1.0
"""


def _late_error(tmp: Path, sets: list[str]) -> tuple[float, float]:
    """Worst tracking error after 4 s, and the closest horizontal distance of the pair."""
    sc = loads_scenario(DIAGONAL, "<diagonal>", sets)
    run_scenario(sc, tmp, plots=False, record_timing=False)
    tr = read_tracks(tmp / "telemetry.csv")
    late = tr[1].t_s >= 4.0
    err = max(float(np.linalg.norm(t.pos - t.ref, axis=1)[late].max()) for t in tr.values())
    dist = float(np.linalg.norm(tr[1].pos[:, :2] - tr[2].pos[:, :2], axis=1).min())
    return err, dist


def test_a_pair_on_a_diagonal_sits_in_its_slots_only_under_the_halfspace_rule(
    tmp_path: Path,
) -> None:
    """Slots 1.3 m apart on a 45 deg line with D = [1, 1, 0]: 0.92 m per axis, inside the
    paper's box (either axis), outside the 1 m cylinder. The paper's rule pushes the pair
    apart; the half-space rule leaves it in its slots and keeps the 1 m. (Both against the
    neighbour's constant-velocity motion: a held neighbour would make the rule bind ahead of a
    pair flying along the line between them.)"""
    paper_err, _ = _late_error(tmp_path / "paper", [])
    hs_err, hs_dist = _late_error(tmp_path / "hs", ["controller.separation_rule=halfspace"])
    assert paper_err > 0.03, paper_err
    assert hs_err < 0.005, hs_err  # nothing binds: the paper's tracking (Fig 8: < 5 cm)
    assert hs_dist >= 1.0, hs_dist


def test_fig10_halfspace_keeps_1m_and_vehicle_2_its_height(tmp_path: Path) -> None:
    """Issue 15's targets for Fig 10 with the half-space rule + altitude first: the 1-2 y
    separation >= 1 m and vehicle 2 within 0.2 m of its reference height (after the rules come
    on at 5 s; before, the triangle forms)."""
    sc = load_scenario(REPO / "tools/scenarios/paper_fig10_halfspace.toml", ["duration_s=15.0"])
    run_scenario(sc, tmp_path, plots=False, record_timing=False)
    tr = read_tracks(tmp_path / "telemetry.csv")
    on = tr[1].t_s >= 6.0
    sep = float(np.min(np.abs(tr[1].pos[on, 1] - tr[2].pos[on, 1])))
    dz = float(np.max(np.abs(tr[2].pos[on, 2] - tr[2].ref[on, 2])))
    assert sep >= 1.0, sep
    assert dz <= 0.2, dz


def test_the_deadlock_rule_gets_a_vehicle_out_of_a_concave_trap(tmp_path: Path) -> None:
    """tools/scenarios/halfspace_wedge.toml: without the rule vehicle 2 stays at the apex of two
    neighbours' half-spaces, over 3 m from its slot; with it, it goes round and is in its slot
    by 14 s, never closer to either than the rule's 1 m less the rule tolerance of the sweeps
    (5 cm, docs/sweeps.md)."""
    path = REPO / "tools/scenarios/halfspace_wedge.toml"
    out = {}
    runs = (
        ("rule", ["duration_s=16.0", "settle_time_s=14.0"]),
        ("off", ["duration_s=12.0", "settle_time_s=10.0", "controller.deadlock_after_s=1000"]),
    )
    for name, sets in runs:
        run_scenario(load_scenario(path, sets), tmp_path / name, plots=False, record_timing=False)
        out[name] = read_tracks(tmp_path / name / "telemetry.csv")
    v2 = out["off"][2]
    assert float(np.linalg.norm(v2.pos[-1] - v2.ref[-1])) > 3.0
    v2 = out["rule"][2]
    late = v2.t_s >= 14.0
    assert float(np.linalg.norm(v2.pos - v2.ref, axis=1)[late].max()) < 0.05
    for j in (1, 3):
        dist = np.linalg.norm(v2.pos[:, :2] - out["rule"][j].pos[:, :2], axis=1)
        assert float(dist.min()) >= 1.0 - 0.05
