"""The inner-loop fit (mavformation/agent/identify_fit.py) on synthetic records: pure logic, no I/O.

The data are the model itself (first-order lag + pure delay, gain, offset) plus white noise, so
the truth is known exactly; each 95 % interval must contain it (up to one grid step, the grid's
own resolution), and every bad record must end in a FitError naming the rule it broke.
"""

from __future__ import annotations

import numpy as np
import pytest

from mavformation.agent.identify import IdentifyConfig
from mavformation.agent.identify_fit import FitBounds, FitError, fit_axis, simulate_velocity

TS = 0.02
T = np.arange(0.0, 9.0, TS)


def doublets(amp: float = 0.5) -> np.ndarray:
    u = np.zeros_like(T)
    for start, end, val in ((1, 2, amp), (2, 3, -amp), (4.5, 5.5, -amp), (5.5, 6.5, amp)):
        u[(T >= start) & (T < end)] = val
    return u


def noisy(tau: float, d: float, seed: int, sigma: float = 0.004, **kw: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return simulate_velocity(T, doublets(), T, tau, d, **kw) + rng.normal(0, sigma, T.size)


def within(ci: tuple[float, float], x: float, slack: float) -> bool:
    return ci[0] - slack <= x <= ci[1] + slack


@pytest.mark.parametrize(
    ("tau", "d", "seed"), [(0.03, 0.01, 1), (0.15, 0.10, 2), (0.30, 0.04, 3), (0.0, 0.0, 4)]
)
def test_recovers_lag_and_delay_within_its_interval(tau: float, d: float, seed: int) -> None:
    v = noisy(tau, d, seed, gain=0.97, offset_m_s2=0.05, v0_m_s=0.1)
    f = fit_axis(T, doublets(), T, v)
    step = FitBounds().grid_step_s
    assert within(f.tau_ci_s, tau, step), f
    assert within(f.delay_ci_s, d, step), f
    assert within(f.lag_sum_ci_s, tau + d, step), f
    assert f.gain == pytest.approx(0.97, abs=0.02)
    assert f.offset_m_s2 == pytest.approx(0.05, abs=0.01)
    assert f.explained > 0.99


def test_correlated_noise_widens_the_interval() -> None:
    """A random-walk-like (lag-1 correlated) noise must give fewer effective samples."""
    rng = np.random.default_rng(5)
    e = np.zeros(T.size)
    for i in range(1, T.size):
        e[i] = 0.9 * e[i - 1] + rng.normal(0, 0.002)
    white = fit_axis(T, doublets(), T, noisy(0.1, 0.05, 6, sigma=float(np.std(e))))
    red = fit_axis(T, doublets(), T, simulate_velocity(T, doublets(), T, 0.1, 0.05) + e)
    assert red.n_eff < 0.3 * white.n_eff


def test_constant_command_is_not_an_excitation() -> None:
    with pytest.raises(FitError, match="never changed"):
        fit_axis(T, np.full(T.size, 0.2), T, noisy(0.1, 0.05, 7))


def test_a_vehicle_that_does_not_follow_is_not_excited() -> None:
    v = np.random.default_rng(8).normal(0, 0.05, T.size)
    with pytest.raises(FitError, match="explain only"):
        fit_axis(T, doublets(), T, v)


def test_delay_beyond_the_grid_does_not_converge() -> None:
    v = simulate_velocity(T, doublets(), T, 0.05, 0.35)
    with pytest.raises(FitError, match="delay does not converge"):
        fit_axis(T, doublets(), T, v, FitBounds(delay_max_s=0.2))


def test_lag_beyond_the_grid_does_not_converge() -> None:
    v = simulate_velocity(T, doublets(), T, 0.7, 0.0)
    with pytest.raises(FitError, match="lag does not converge"):
        fit_axis(T, doublets(), T, v, FitBounds(tau_max_s=0.3))


def test_implausible_gain_is_refused() -> None:
    v = simulate_velocity(T, doublets(), T, 0.05, 0.02, gain=2.0)
    with pytest.raises(FitError, match="gain K"):
        fit_axis(T, doublets(), T, v)


def test_too_few_samples() -> None:
    with pytest.raises(FitError, match="too few"):
        fit_axis(T[:5], doublets()[:5], T[:5], T[:5])


@pytest.mark.parametrize(
    ("field", "value", "rule"),
    [
        ("tilt_step_deg", 10.0, r"\[0.5, 5\]"),
        ("step_s", 5.0, r"\[0.3, 2\]"),
        ("repeats", 0, "integer"),
    ],
)
def test_config_bounds_the_excitation(field: str, value: float, rule: str) -> None:
    with pytest.raises(ValueError, match=f"{field}: must be .*{rule}"):
        IdentifyConfig(**{field: value})  # type: ignore[arg-type]


def test_schedule_steps_each_axis_and_returns_to_zero() -> None:
    cfg = IdentifyConfig()
    segs = cfg.schedule(9.81)
    for axis in (0, 1, 2):
        amps = [a for ax, a, _ in segs if ax == axis]
        assert max(amps) > 0 > min(amps) and amps[-1] == 0.0
        assert sum(a * d for ax, a, d in segs if ax == axis) == pytest.approx(0.0)  # no net dv
    assert max(abs(a) for ax, a, _ in segs if ax < 2) == pytest.approx(9.81 * np.tan(np.radians(3)))


def test_recovers_linear_drag() -> None:
    """PX4 SIH's quad has drag SIH_KDV / SIH_MASS = 1 /s: the fit must take it out of K."""
    rng = np.random.default_rng(9)
    v = simulate_velocity(T, doublets(), T, 0.05, 0.2, drag_1_s=1.0) + rng.normal(0, 0.004, T.size)
    f = fit_axis(T, doublets(), T, v)
    step = FitBounds().grid_step_s
    assert f.drag_1_s == pytest.approx(1.0, abs=0.05)
    assert within(f.lag_sum_ci_s, 0.25, step), f
    assert f.gain == pytest.approx(1.0, abs=0.03)
