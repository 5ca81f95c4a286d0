"""The paper's Figs 8-11 on the offline runner: the numbers the paper reports, both sides.

Each constrained scenario is checked against its unconstrained twin, so that a constraint that
"holds" because nothing ever pushed the vehicle towards it cannot pass. Tolerances:
- Fig 8: every vehicle within 5 cm of its reference after settling (the issue's figure).
- Fig 9b: within 1.5 cm of its bound; Fig 10: within 4 cm. A step disturbance is unforeseen:
  the vehicle moves before its increments (bounded by delta_u_max) have turned the thrust, and in
  Fig 10 the push is 99 % of the vehicle's lateral authority, so it gains ground until vehicle 1
  has made room. Exact QP solutions give 0.6-0.9 cm (Fig 9b) and 2.6-2.8 cm (Fig 10)
  (README, "Reproducing the paper").
- Fig 11: every pair within 5 cm of D = 0.95 m. Vehicle 3 has no constraint and is pushed into
  vehicle 1 at up to ~0.3 m/s; vehicle 1's rows see vehicle 3 only where it was last measured, so
  it makes room one reaction time late (measured: 4.4 cm at worst, README).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "tools" / "scenarios"


@pytest.fixture(scope="session")
def run(paper_runs, docs_tables):  # type: ignore[no-untyped-def]
    """Scenario name -> per vehicle rows (t, x, y, z, ref_x, ref_y, ref_z), each scenario run
    once per session (tests/conftest.py: shared with tests/test_docs_tables.py)."""
    return lambda name: docs_tables.read_tracks(paper_runs(name))


def _after(tr: np.ndarray, t0: float) -> np.ndarray:
    return tr[tr[:, 0] >= t0]


def _y_sep(a: np.ndarray, b: np.ndarray, t0: float) -> float:
    """min |y_a - y_b| from t0 on (offline: both vehicles sampled at the same instants)."""
    a, b = _after(a, t0), _after(b, t0)
    assert np.array_equal(a[:, 0], b[:, 0])
    return float(np.min(np.abs(a[:, 2] - b[:, 2])))


def test_fig8_formation_converges_within_5cm(run) -> None:  # type: ignore[no-untyped-def]
    # Source: paper Fig 8 (no disturbance; the vehicles converge into the triangle).
    tracks = run("paper_fig8")
    settle = load_scenario(SCENARIOS / "paper_fig8.toml").settle_time_s
    for vid, tr in tracks.items():
        late = _after(tr, settle)
        err = np.linalg.norm(late[:, 1:4] - late[:, 4:7], axis=1).max()
        print(f"fig8 vehicle {vid}: max tracking error after {settle} s = {err * 100:.2f} cm")
        assert err <= 0.05
    # The start positions are not the slots: vehicles 2 and 3 really had to move 1.5 m in y.
    assert tracks[2][0, 2] == pytest.approx(2.0) and _after(tracks[2], settle)[
        -1, 2
    ] == pytest.approx(3.5, abs=0.01)


def test_fig9a_unconstrained_dips_below_345_and_recovers(run) -> None:  # type: ignore[no-untyped-def]
    # Source: paper Fig 9(a): vehicle 2 dips to ry = 3.40 m and recovers (integral action).
    tr = run("paper_fig9a")[2]
    y_min = float(_after(tr, 6.0)[:, 2].min())
    print(f"fig9a: vehicle 2 min y = {y_min:.4f} m (paper 3.40 m)")
    assert y_min < 3.45 - 0.015  # crosses the constrained twin's tolerance band
    assert abs(tr[-1, 2] - 3.5) < 0.005  # recovered: zero steady-state error


def test_fig9b_constrained_stays_at_or_above_345(run) -> None:  # type: ignore[no-untyped-def]
    # Source: paper Fig 9(b): with D = [0 1.45 0] vehicle 2 does not go below ry = 3.45 m.
    tr = run("paper_fig9b")[2]
    y_min = float(_after(tr, 6.0)[:, 2].min())
    print(f"fig9b: vehicle 2 min y = {y_min:.4f} m (bound 3.45 m)")
    assert y_min >= 3.45 - 0.015


def test_fig9b_with_the_papers_force(run) -> None:  # type: ignore[no-untyped-def]
    # The paper's 1.2 N: our plant rejects it within 3.1 cm, so the bound is not even reached.
    tr = run("paper_fig9b_paper_force")[2]
    y_min = float(_after(tr, 6.0)[:, 2].min())
    print(f"fig9b at the paper's 1.2 N: vehicle 2 min y = {y_min:.4f} m")
    assert 3.45 - 0.015 <= y_min < 3.5 - 0.01  # pushed visibly, constraint kept


def test_fig10_separation_holds_1m_and_the_free_twin_crosses(run) -> None:  # type: ignore[no-untyped-def]
    # Source: paper Fig 10: D = [0 1 0]; the 1-2 relative distance stays >= 1 m.
    on = run("paper_fig10")
    free = run("paper_fig10_free")
    t0 = 6.0  # the rules come on at 5 s, once vehicle 2 is on the +y side of vehicle 1
    sep_on, sep_free = _y_sep(on[1], on[2], t0), _y_sep(free[1], free[2], t0)
    print(f"fig10: 1-2 y separation constrained {sep_on:.4f} m, free {sep_free:.4f} m")
    assert sep_on >= 1.0 - 0.04
    assert sep_free < 1.0 - 0.2


def test_fig11_intruder_pushes_vehicle_1_and_every_pair_keeps_095(run) -> None:  # type: ignore[no-untyped-def]
    # Source: paper Fig 11: vehicle 3 (constraints off) pushed toward vehicle 1; vehicle 1
    # moves to keep 0.95 m and vehicle 2 makes room for vehicle 1 in turn; x stays common.
    on = run("paper_fig11")
    free = run("paper_fig11_free")
    seps = {p: _y_sep(on[p[0]], on[p[1]], 0.0) for p in ((1, 2), (1, 3), (2, 3))}
    free13 = _y_sep(free[1], free[3], 0.0)
    push1 = float(np.max(on[1][:, 2] - on[1][:, 5]))
    push2 = float(np.max(on[2][:, 2] - on[2][:, 5]))
    print(
        f"fig11: y separations {seps}, free 1-3 {free13:.4f}; vehicle 1 pushed {push1:.3f} m, "
        f"vehicle 2 {push2:.3f} m"
    )
    for pair, sep in seps.items():
        assert sep >= 0.95 - 0.05, pair
    assert free13 < 0.95 - 0.1  # the free twin crosses the tolerance band by twice its width
    assert push1 > 0.05 and push2 > 0.02  # both made room
    x_spread = max(float(np.ptp([on[v][k, 1] for v in (1, 2, 3)])) for k in range(len(on[1])))
    assert x_spread < 0.1  # "the coordinates of the longitudinal axis remain the same"


def test_offline_runs_are_deterministic(tmp_path: Path) -> None:
    text = (
        (SCENARIOS / "paper_fig9b.toml")
        .read_text()
        .replace("duration_s = 25.0", "duration_s = 10.0")
    )
    src = tmp_path / "short.toml"
    src.write_text(text)
    sc = load_scenario(src)
    a = run_scenario(sc, tmp_path / "a", record_timing=False, plots=False)
    b = run_scenario(sc, tmp_path / "b", record_timing=False, plots=False)
    assert (a.out_dir / "telemetry.csv").read_bytes() == (b.out_dir / "telemetry.csv").read_bytes()
    assert (a.out_dir / "summary.json").read_bytes() == (b.out_dir / "summary.json").read_bytes()
