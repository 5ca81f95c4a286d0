"""The half-space rows' exact penalty (docs/mpc.md, "Exact penalty of the half-space rows").

A soft row with an L1 slack is exact (the soft optimum is the hard one) while the slack's weight
exceeds the sum of the multipliers of the rows it relaxes. The multipliers are read from DAQP's
duals on the QP itself (core/separation_exact.py), at the configurations the derivation names:
a vehicle held at a neighbour's plane with its reference beyond it, alone and in a wedge.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from mavformation.core.params import MpcConfig
from mavformation.core.separation import WEDGE_COVER
from mavformation.core.separation_exact import around, blocked

HARD = MpcConfig(altitude_band_m=0.2, slack_weight_per_m=1e9)  # the hard problem's multipliers
ONE = [[1.0, 0.0, 2.0]]
PX4_TAU = (0.12, 0.12, 0.05)  # the px4 preset's lags
TWO_ETA_N = 2 * HARD.eta * HARD.horizon_n


@pytest.mark.parametrize("e_m", [2.0, 6.0, 18.0])
@pytest.mark.parametrize(
    "kw",
    [{}, {"rho": 0.3}, {"rho": 0.3, "inner_loop_tau_s": PX4_TAU, "inner_loop_delay_steps": 7}],
)
def test_one_blocking_neighbour_carries_at_most_2_eta_n_per_metre(
    e_m: float, kw: dict[str, object]
) -> None:
    """Held at the plane, the rows carry the cost's pull along their normal: at most 2 eta N e
    (a uniform shift of the plan would carry exactly that; the first outputs cannot move)."""
    b = blocked(replace(HARD, **kw), e_m, ONE, derived=False)  # type: ignore[arg-type]
    assert 0.8 * TWO_ETA_N * e_m < b.multiplier_per_neighbour[0] <= TWO_ETA_N * e_m
    assert b.slack_m[0] == pytest.approx(0.0, abs=1e-9)


def test_a_neighbour_behind_another_carries_nothing() -> None:
    b = blocked(HARD, 6.0, [[1.0, 0.0, 2.0], [2.0, 0.0, 2.0]], derived=False)
    assert b.multiplier_per_neighbour[1] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("theta_deg", [30.0, 60.0, 75.0])
def test_a_wedge_shares_the_pull_as_1_over_2_cos_theta(theta_deg: float) -> None:
    one = blocked(HARD, 5.0, ONE, derived=False).multiplier_per_neighbour[0]
    lam = blocked(HARD, 5.0, around(theta_deg), derived=False).multiplier_per_neighbour
    expect = one / (2 * math.cos(math.radians(theta_deg)))
    assert lam == pytest.approx([expect, expect], rel=1e-6)
    assert lam.max() < WEDGE_COVER * TWO_ETA_N * 5.0  # the cover holds to 75.5 deg


@pytest.mark.parametrize("nbs", [ONE, around(75.0)], ids=["alone", "wedge 75 deg"])
def test_the_derived_weight_keeps_the_rows_hard_where_1e3_gives_way(
    nbs: list[list[float]],
) -> None:
    """18 m: a crossing's largest slot move (10 vehicles, 2 m apart). With every row relaxed by
    sigma_j alike (exponent 0) the MPC's 1e3 lets the rows give way (by 1-30 cm in one solve;
    solve after solve the vehicle creeps in, as in the crossing sweep at 1e3); the derived
    weight keeps them exact, with either exponent."""
    for p in (0.0, 2.0):
        cfg = MpcConfig(altitude_band_m=0.2, separation_slack_exponent=p)
        derived = blocked(cfg, 18.0, nbs, derived=True)
        hard = blocked(replace(HARD, separation_slack_exponent=p), 18.0, nbs, derived=False)
        assert derived.weight_per_m == pytest.approx(WEDGE_COVER * TWO_ETA_N * 18.0)
        assert hard.slack_multiplier_per_neighbour.max() < derived.weight_per_m
        assert derived.slack_m.max() == pytest.approx(0.0, abs=1e-9)
    uniform = MpcConfig(altitude_band_m=0.2, separation_slack_exponent=0.0)
    default = blocked(uniform, 18.0, nbs, derived=False)
    assert default.weight_per_m == 1e3 and default.slack_m.max() > 0.005


def test_the_slack_carries_at_most_the_rows_multiplier_sum() -> None:
    """sigma_j relaxes the row at step k+s by c_s sigma_j with c_s = (s/N)^p <= 1: it carries
    sum_s c_s lambda_js <= Lambda_j, so the weight derived from Lambda_j's bound stays exact;
    with p = 0 the two are the same sum."""
    for p in (0.0, 1.0, 2.0):
        b = blocked(replace(HARD, separation_slack_exponent=p), 6.0, ONE, derived=False)
        assert 0.0 < b.slack_multiplier_per_neighbour[0] <= b.multiplier_per_neighbour[0] + 1e-9
        if p == 0.0:
            assert b.slack_multiplier_per_neighbour[0] == pytest.approx(
                b.multiplier_per_neighbour[0], rel=1e-9
            )


def test_a_small_error_keeps_the_configured_weight() -> None:
    """Below 1e3 / (4 eta N) = 3.1 m of tracking error the MPC's weight is the larger."""
    assert blocked(MpcConfig(), 2.0, ONE, derived=True).weight_per_m == 1e3


@pytest.mark.parametrize("p", [0.0, 1.0, 2.0])
@pytest.mark.parametrize(
    "nb", [[1.2, 0.3, 2.0], [1.0, 0.1, 2.0]], ids=["far rows unmet", "first row unmet"]
)
def test_the_slack_relaxes_row_s_by_c_s_sigma(p: float, nb: list[float]) -> None:
    """A neighbour ahead predicted to come on (constant velocity, 1 s) while the slot pulls the
    vehicle toward it: rows that cannot be met. Each row of the soft optimum is inside its
    half-space by at most c_s sigma_j, c_s = (s/N)^p, and the most violated one by exactly that
    (docs/mpc.md, "One slack per neighbour, growing with the lookahead"). With the first row
    unmet (the vehicle cannot get out in 4 steps) sigma_j is at least that row's gap / c_4, and
    the far rows are released by as much: the price."""
    from mavformation.core.separation import slack_coefficients, step_indices

    cfg = MpcConfig(altitude_band_m=0.2, separation_slack_exponent=p)
    v = [[-1.5 if nb[0] > 1.1 else -0.5, 0.0, 0.0]]
    b = blocked(cfg, 6.0, [nb], derived=True, neighbours_vel_enu_m_s=v)
    steps = step_indices(cfg.horizon_n, cfg.separation_rows_per_neighbour)
    relax = slack_coefficients(steps, cfg.horizon_n, p) * b.slack_m[0]
    assert b.slack_m[0] > 0.1  # some row cannot be met
    assert (b.row_gap_m[0] <= relax + 1e-6).all()
    assert (relax - b.row_gap_m[0]).min() == pytest.approx(0.0, abs=1e-6)
    if nb[0] < 1.1:  # the first row unmet: sigma_j >= its gap / c_4 releases the far rows
        assert b.row_gap_m[0, 0] > 0.01
