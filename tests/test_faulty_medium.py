"""The offline medium through a faulty network (mavformation/scenario/faulty_medium.py): delivery at
the first step at or after send time + delay, losses at the spec's rate, per-receiver draws,
out-of-order states dropped; and an offline flight under 20 % loss + 50 ms jitter differs from the
clean one while the clean path stays the fault-free medium."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavformation.agent.ports import NeighbourState
from mavformation.launch.faults import FaultSpec
from mavformation.scenario.faulty_medium import FaultyMediumBus
from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario

REPO = Path(__file__).resolve().parent.parent
TS = 0.02


def _state(vid: int, k: int) -> NeighbourState:
    return NeighbourState(vid, k * TS, np.zeros(3), np.zeros(3), k)


def test_delay_delivers_at_the_first_step_after_it() -> None:
    medium: dict[int, NeighbourState] = {}
    now = [0.0]
    bus = FaultyMediumBus(1, medium, FaultSpec(delay_ms=30.0), 0, lambda: now[0])
    seen = []
    for k in range(6):
        now[0] = k * TS
        medium[2] = _state(2, k)
        got = bus.neighbours().get(2)
        seen.append(None if got is None else got.seq)
    # sent at k * 20 ms, delivered at the first step >= k * 20 + 30 ms: step k + 2
    assert seen == [None, None, 0, 1, 2, 3]


def test_loss_rate_and_independent_receivers() -> None:
    medium: dict[int, NeighbourState] = {}
    now = [0.0]
    spec = FaultSpec(loss=0.2)
    a = FaultyMediumBus(1, medium, spec, 11, lambda: now[0])
    b = FaultyMediumBus(3, medium, spec, 12, lambda: now[0])
    got_a, got_b = [], []
    n = 5000
    for k in range(n):
        now[0] = k * TS
        medium[2] = _state(2, k)
        got_a.append(a.neighbours()[2].seq == k if 2 in a.neighbours() else False)
        got_b.append(b.neighbours()[2].seq == k if 2 in b.neighbours() else False)
    # Binomial(5000, 0.8): sd = sqrt(5000 * 0.16) = 28 states; 5 sd = 141.
    assert abs(sum(got_a) - 0.8 * n) < 141 and abs(sum(got_b) - 0.8 * n) < 141
    assert got_a != got_b  # each receiver draws its own losses
    assert a.counters()["dropped"] == n - sum(got_a)


def test_a_late_state_never_replaces_a_newer_one() -> None:
    medium: dict[int, NeighbourState] = {}
    now = [0.0]
    bus = FaultyMediumBus(1, medium, FaultSpec(jitter_ms=100.0), 5, lambda: now[0])
    last = -1
    for k in range(500):
        now[0] = k * TS
        medium[2] = _state(2, k)
        st = bus.neighbours().get(2)
        if st is not None:
            assert st.seq >= last and st.t_s <= now[0] + 1e-9
            last = st.seq
    assert last > 490


def test_offline_flight_under_medium_faults(tmp_path: Path) -> None:
    sc = load_scenario(REPO / "tools/scenarios/paper_fig10.toml", ["duration_s=9.0"])
    clean = run_scenario(sc, tmp_path / "clean", plots=False, record_timing=False)
    inactive = run_scenario(
        sc, tmp_path / "inactive", plots=False, record_timing=False, medium_faults=FaultSpec()
    )
    faulty = run_scenario(
        sc, tmp_path / "faulty", plots=False, record_timing=False,
        medium_faults=FaultSpec(loss=0.2, jitter_ms=50.0), fault_seed=3,
    )  # fmt: skip
    csv = "telemetry.csv"
    assert (clean.out_dir / csv).read_bytes() == (inactive.out_dir / csv).read_bytes()
    assert (clean.out_dir / csv).read_bytes() != (faulty.out_dir / csv).read_bytes()
    assert faulty.summary["qp_failures"] == 0
