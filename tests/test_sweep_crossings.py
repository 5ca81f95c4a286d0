"""The crossings generator of `mavformation sweep` (issue 15 item 5): spec errors name file, key
and rule; the same seed gives the same scenario, every one loads and makes some vehicles pass
each other; and one small case flown through the sweep gives its leg metrics and the table's
formation-changes rows."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from mavformation.core.legs import smoothstep
from mavformation.scenario.load import loads_scenario
from mavformation.sweep.crossings import (
    G_M_S2,
    PHI_MAX_DEG,
    CrossingFormations,
    crossing_scenario_doc,
    crossing_scenario_text,
)
from mavformation.sweep.run import run_sweep
from mavformation.sweep.spec import SweepSpecError, load_sweep_spec

ONE = """
name = "one_crossing"
set = ["controller.solver=daqp"]
[crossings]
seeds = [7, 7]
vehicles = [3, 3]
speeds_m_s = [0.0]
"""


def _spec(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "key", "rule"),
    [
        ("[crossings]\nseeds = [5, 1]\n", "crossings.seeds", "0 <= first <= last"),
        ("[crossings]\nbogus = 1\n", "crossings.bogus", "unknown key"),
        ("[crossings]\nspacing_m = [0.8, 2.0]\n", "crossings.spacing_m", "d_m (1) < low"),
        ("[crossings]\nspeeds_m_s = []\n", "crossings.speeds_m_s", "non-empty"),
        ("[crossings]\na_share = 1.5\n", "crossings.a_share", "in (0, 1]"),
        ("[crossings]\nvehicles = [3]\n", "crossings.vehicles", "must be a list like"),
    ],
)
def test_spec_errors_name_file_key_and_rule(tmp_path: Path, text: str, key: str, rule: str) -> None:
    path = _spec(tmp_path, text)
    with pytest.raises(SweepSpecError) as err:
        load_sweep_spec(path)
    msg = str(err.value)
    assert f"{path}: {key}: " in msg and rule in msg, msg


def test_generator_is_deterministic_valid_and_crosses() -> None:
    c = CrossingFormations()
    a_lat = G_M_S2 * math.tan(math.radians(PHI_MAX_DEG))
    for seed in range(1, 41):
        assert crossing_scenario_text(seed, c) == crossing_scenario_text(seed, c)
        sc = loads_scenario(crossing_scenario_text(seed, c), f"<seed {seed}>")
        assert 3 <= len(sc.vehicles) <= 10 and len(sc.legs) == 3
        # line abreast, then the same line in another order: some pair swaps sides
        y0 = {s.vehicle_id: s.offset_m[1] for s in sc.legs[0].slots}
        y1 = {s.vehicle_id: s.offset_m[1] for s in sc.legs[1].slots}
        assert sorted(y0.values()) == sorted(y1.values()) and y0 != y1
        assert any((y0[i] - y0[j]) * (y1[i] - y1[j]) < 0 for i in y0 for j in y0 if i < j), (
            "no pair crosses"
        )
        for k in (1, 2):  # the ramp's peak acceleration is a_share of the authority
            old = {s.vehicle_id: s.offset_m for s in sc.legs[k - 1].slots}
            move = max(math.dist(old[s.vehicle_id], s.offset_m) for s in sc.legs[k].slots)
            ramp = sc.legs[k].ramp_s
            assert ramp >= c.ramp_min_s - 1e-9
            assert 6 * move / ramp**2 <= c.a_share * a_lat * (1 + 1e-3)
        # every pair has the rule both ways
        for v in sc.vehicles:
            assert {r.neighbour_id for r in v.collision} == {u.vehicle_id for u in sc.vehicles} - {
                v.vehicle_id
            }
    assert crossing_scenario_doc(1, c) != crossing_scenario_doc(2, c)
    assert smoothstep(1.0) == 1.0


def test_one_crossing_through_the_sweep(tmp_path: Path) -> None:
    spec = load_sweep_spec(_spec(tmp_path, ONE))
    out = tmp_path / "out"
    out.mkdir()
    records = run_sweep(spec, out, workers=0, plots=False)
    (r,) = records
    assert r["error"] is None, r
    assert r["legs_total"] == 3 and r["legs_agreed"] is True
    assert r["legs_reached"] == 3, r
    assert r["rule_margin_m"] >= -0.05, r
    table = (out / "table.md").read_text()
    assert "| crossings | 100.0 % (1/1) | 100.0 % (3/3) | 100.0 % (1/1) |" in table, table
    assert json.loads((out / "results.jsonl").read_text().splitlines()[0])["case"] == (
        "crossings-000007"
    )
