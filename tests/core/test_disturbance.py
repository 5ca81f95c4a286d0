"""The disturbance observer of core/disturbance.py (offset-free MPC): where its poles are, that
it estimates a constant push on the model's own plant exactly as its linear error dynamics say,
that the increment (23) it builds carries the estimate over the horizon, and that the agent
then holds its slot against the push without letting the command leave the thrust cone."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavformation.agent.control import AgentConfig, FormationAgent
from mavformation.agent.ports import OwnState
from mavformation.core.disturbance import DisturbanceObserver, gains
from mavformation.core.formation import VirtualStructure
from mavformation.core.inner_loop import InnerLoopObserver
from mavformation.core.model import interleave, lagged_model
from mavformation.core.params import Formation, FormationSlot, MpcConfig, StructureTrajectory
from mavformation.core.thrust import input_from_attitude

TS = 0.02
TAU = (0.12, 0.12, 0.05)  # the px4 preset (core/inner_loop.py)
DELAY = 7
T_D = 0.1
PUSH = np.array([0.3, -0.2, 0.1])  # m/s^2, ENU: the size of EKF2's tilt error on SIH


def _error_matrix(lam: float, h: float) -> np.ndarray:
    """e(k) = M e(k-1) for e = [r, v, d]_hat - truth, one axis (the model's own plant)."""
    g, b, k = gains(lam)
    F = np.array([[1.0, h, h * h / 2.0], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    K = np.array([g, b / h, k / (h * h)])
    return (np.eye(3) - np.outer(K, [1.0, 0.0, 0.0])) @ F


def test_the_three_poles_are_at_exp_of_minus_ts_over_t() -> None:
    """A triple root computed in floating point moves by ~eps^(1/3) = 6e-6: 1e-4 allows it."""
    for t_s in (0.02, 0.05, 0.26):
        lam = math.exp(-TS / t_s)
        np.testing.assert_allclose(np.linalg.eigvals(_error_matrix(lam, TS)), lam, atol=1e-4)


def _fly(steps: int, u_of_k):
    """The lagged model as the plant with a constant push; the observer fed as the agent feeds
    it. Returns (d_hat per step, the observer, the inner-loop observer, last true x)."""
    Ad, Bd, _ = lagged_model(TS, TAU, DELAY)
    obs = DisturbanceObserver(TS, TAU, DELAY, T_D)
    inner = InnerLoopObserver(TS, TAU, DELAY)
    x = np.zeros(Ad.shape[0])
    u_prev = np.zeros(3)
    d_hat = []
    for k in range(steps):
        obs.update(x[[0, 2, 4]], x[[1, 3, 5]], inner.previous(), u_prev, TS if k else 0.0)
        d_hat.append(obs.estimate_m_s2())
        u = np.asarray(u_of_k(k), dtype=float)
        inner.advance(u)
        x = Ad @ x + Bd @ u
        x[[1, 3, 5]] += PUSH * TS
        x[[0, 2, 4]] += PUSH * TS**2 / 2
        u_prev = u
    return np.array(d_hat), obs, inner, x


def _steps(k: int) -> np.ndarray:
    return np.array([0.5, -0.3, 0.2]) * (1 if (k // 50) % 2 else -1)


def test_a_constant_push_is_estimated_as_the_error_dynamics_say() -> None:
    """Plant = model + a constant push c, r and v exact at the start, d_hat(0) = 0: the error is
    M^k [0, 0, -c] per axis whatever the commands (the model explains them). Rounding: the
    update divides the innovation by Ts^2 (2500 /s^2) on positions of a few metres, ~1e-12 a
    step; 1e-9 m/s^2 allows 1000 steps of it. After 10 s (100 T) the error is below 1e-9."""
    n = 500
    d_hat, *_ = _fly(n, _steps)
    M = _error_matrix(math.exp(-TS / T_D), TS)
    e = np.zeros((3, 3))  # per axis: [r, v, d] error
    e[:, 2] = -PUSH
    expect = []
    for _ in range(n):
        expect.append(PUSH + e[:, 2])
        e = e @ M.T
    np.testing.assert_allclose(d_hat, np.array(expect), atol=1e-9)
    np.testing.assert_allclose(d_hat[-1], PUSH, atol=1e-9)


def test_the_increment_carries_the_estimate_over_the_horizon() -> None:
    """x_v(k-1) is the state the model with d_hat maps onto x_hat(k) in one Ts, so the
    velocity form's Delta x(k+1) = Ad Delta x(k) + Bd Delta u(k) is the model driven by d_hat
    (d_hat mid-convergence here, 10 steps in)."""
    n = 10
    _, obs, inner, x = _fly(n, _steps)
    u_prev = _steps(n - 1)
    r_hat, v_hat = obs.update(x[[0, 2, 4]], x[[1, 3, 5]], inner.previous(), u_prev, TS)
    r_v, v_v = obs.virtual_previous(inner.previous(), u_prev)
    d = obs.estimate_m_s2()
    assert np.abs(d - PUSH).max() > 1e-2  # not yet converged: a real d_hat, not the truth
    Ad, Bd, _ = lagged_model(TS, TAU, DELAY)
    x_v = np.concatenate([interleave(np.array(r_v), np.array(v_v)), inner.previous()])
    nxt = Ad @ x_v + Bd @ u_prev
    nxt[:6] += interleave(TS**2 / 2 * d, TS * d)
    np.testing.assert_allclose(nxt[:6], interleave(r_hat, v_hat), atol=1e-12)
    np.testing.assert_allclose(nxt[6:], inner.state(), atol=1e-12)


def _agent(tau_d_s: float, phi_max_deg: float = 10.0) -> FormationAgent:
    cfg = MpcConfig(inner_loop_tau_s=TAU, inner_loop_delay_steps=DELAY, rho=0.3,
                    delta_u_max_m_s2=0.0, disturbance_observer_tau_s=tau_d_s,
                    phi_max_deg=phi_max_deg)  # fmt: skip
    form = Formation(
        StructureTrajectory(origin_enu_m=(0.0, 2.0, 2.0), speed_m_s=0.0),
        (FormationSlot(1, (0, 0, 0)),),
    )
    return FormationAgent(AgentConfig(1, cfg), VirtualStructure(form))


def _hold(agent: FormationAgent, push: np.ndarray, steps: int):
    """The agent on the model's own plant (lag, delay), pushed by ``push`` from t = 0."""
    cfg = agent.cfg.mpc
    Ad, Bd, _ = lagged_model(TS, TAU, DELAY)
    x = np.zeros(Ad.shape[0])
    x[[0, 2, 4]] = (0.0, 2.0, 2.0)
    errs, tilts, us = [], [], []
    for k in range(steps):
        own = OwnState(k * TS, x[[0, 2, 4]].copy(), x[[1, 3, 5]].copy(), k)
        sp, rep = agent.step(own, {})
        u = input_from_attitude(sp.thrust_n, sp.q_enu_flu, cfg.mass_kg, cfg.g_m_s2)
        x = Ad @ x + Bd @ u
        x[[1, 3, 5]] += push * TS
        x[[0, 2, 4]] += push * TS**2 / 2
        errs.append(x[[0, 2, 4]] - (0.0, 2.0, 2.0))
        tilts.append(rep.tilt_deg)
        us.append(u)
    return np.array(errs), np.array(tilts), np.array(us)


def test_the_agent_holds_its_slot_against_a_constant_push() -> None:
    """Offset-free: after 15 s the position error and u + c are what OSQP's 1e-4 stopping rule
    leaves (measured < 1e-4 m); 1 mm and 1e-2 m/s^2 bound them."""
    errs, _, us = _hold(_agent(T_D), PUSH, 1000)
    assert np.abs(errs[:100]).max() > 5e-3  # the push did move it
    assert np.abs(errs[750:]).max() < 1e-3
    np.testing.assert_allclose(us[-1] + PUSH, 0.0, atol=1e-2)


def test_a_push_beyond_the_authority_does_not_lift_the_command_out_of_the_cone() -> None:
    """2.5 m/s^2 east against g tan(10 deg) = 1.73 m/s^2: the estimate asks for more than the
    cone has; the rows act on the command, so the commanded tilt stays at phi_max (1e-6 deg
    of rounding) and the vehicle is pushed away."""
    errs, tilts, _ = _hold(_agent(T_D), np.array([2.5, 0.0, 0.0]), 400)
    assert tilts.max() <= 10.0 + 1e-6
    assert tilts[200:].min() > 9.0  # at the cap, not giving up
    assert errs[-1, 0] > 0.5


def test_bad_bandwidths_are_refused_by_name() -> None:
    for bad in (-0.1, 1.6, math.nan):  # 1.6 s = horizon_n ts_s: d_hat would not settle in it
        with pytest.raises(ValueError, match="disturbance_observer_tau_s"):
            MpcConfig(disturbance_observer_tau_s=bad)
