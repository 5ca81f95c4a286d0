"""The position observer of core/state_filter.py and the agent's use of the vehicle's own
sample interval: what a wandering, jittered estimator stream (PX4 EKF2 on SIH) does to the
incremental state (23), on the model's own plant."""

from __future__ import annotations

import math

import numpy as np

from mavformation.agent.control import AgentConfig, FormationAgent
from mavformation.agent.ports import OwnState
from mavformation.core.formation import VirtualStructure
from mavformation.core.inner_loop import InnerLoopObserver
from mavformation.core.model import lagged_model
from mavformation.core.params import Formation, FormationSlot, MpcConfig, StructureTrajectory
from mavformation.core.state_filter import PositionObserver
from mavformation.core.thrust import input_from_attitude

TS = 0.02
TAU = (0.12, 0.12, 0.05)
DELAY = 7
T_F = 0.26


def _run(obs_tau_s: float, steps: int, u_of_k, pos_noise_m: float = 0.0,
         vel_error_m_s=None, accel_m_s2=None):  # fmt: skip
    """The lagged model (tau, delay) as the plant; the position reported with white noise, the
    velocity with ``vel_error_m_s(k)`` added (an estimator's wander); the observer fed as the
    agent feeds it. Returns (true r, true v, r_hat, v_hat, reported v) per step."""
    rng = np.random.default_rng(1)
    Ad, Bd, _ = lagged_model(TS, TAU, DELAY)
    obs = PositionObserver(TS, TAU, DELAY, obs_tau_s)
    inner = InnerLoopObserver(TS, TAU, DELAY)
    x = np.zeros(Ad.shape[0])
    extra = np.zeros(3) if accel_m_s2 is None else np.asarray(accel_m_s2)
    rows: list[list[np.ndarray]] = [[], [], [], [], []]
    u_prev = np.zeros(3)
    for k in range(steps):
        r_true, v_true = x[[0, 2, 4]].copy(), x[[1, 3, 5]].copy()
        r_meas = r_true + pos_noise_m * rng.standard_normal(3)
        v_meas = v_true + (0.0 if vel_error_m_s is None else vel_error_m_s(k))
        r_hat, v_hat = obs.update(r_meas, v_meas, inner.previous(), u_prev, TS if k else 0.0)
        for row, val in zip(rows, (r_true, v_true, r_hat, v_hat, v_meas), strict=True):
            row.append(val)
        u = np.asarray(u_of_k(k), dtype=float)
        inner.advance(u)
        x = Ad @ x + Bd @ u
        x[[1, 3, 5]] += extra * TS  # an acceleration the model does not know (drag, wind)
        x[[0, 2, 4]] += extra * TS**2 / 2
        u_prev = u
    return tuple(np.array(r) for r in rows)


def _steps(k: int) -> np.ndarray:
    return np.array([0.5, -0.3, 0.2]) * (1 if (k // 50) % 2 else -1)


def _wander(k: int) -> np.ndarray:  # EKF2-like: 0.2 m/s at 0.5-1.3 Hz
    t = k * TS
    return 0.2 * np.array([math.sin(3.1 * t), math.sin(8.0 * t + 1.0), 0.5 * math.sin(5.0 * t)])


def test_off_is_the_reported_state() -> None:
    r, _, r_hat, v_hat, v_meas = _run(0.0, 200, _steps, pos_noise_m=0.01, vel_error_m_s=_wander)
    assert not np.array_equal(r_hat, r)  # the noise is there, and passed on as reported
    np.testing.assert_array_equal(v_hat, v_meas)


def test_what_the_model_explains_passes_without_lag() -> None:
    """Noise-free, plant = model: the prediction is exact, so r_hat, v_hat are the truth,
    whatever the reported velocity says."""
    r, v, r_hat, v_hat, _ = _run(T_F, 400, _steps, vel_error_m_s=lambda k: np.zeros(3))
    assert np.abs(v).max() > 0.05  # the commands did move the vehicle
    np.testing.assert_allclose(v_hat, v, atol=1e-12)
    np.testing.assert_allclose(r_hat, r, atol=1e-12)


def test_a_wandering_reported_velocity_does_not_reach_delta_v() -> None:
    """The reported velocity off by 0.2 m/s at ~1 Hz (EKF2 on SIH): Delta v / Ts would carry
    up to 0.2 * 8 = 1.6 m/s^2 of accelerations the vehicle does not make; v_hat carries none
    once the first step's (v_hat(0) is the reported v(0)) has decayed: as 2 k lambda^k, 1e-5
    after 300 steps."""
    _, v, _, v_hat, v_meas = _run(T_F, 1000, _steps, vel_error_m_s=_wander)
    assert np.abs(np.diff(v_meas - v, axis=0) / TS).max() > 1.0
    np.testing.assert_allclose(v_hat[300:], v[300:], atol=1e-5)


def test_position_noise_in_delta_v() -> None:
    """White noise sigma_r on the position: the raw increments (r(k) - r(k-1)) / Ts carry
    sigma_r sqrt 2 / Ts of velocity noise; the observer's v_hat changes by b / Ts (r - r_p) per
    step, about b sigma_r / Ts, which is (1 - lambda)^2 / sqrt 2 = 0.004 of the raw's at
    T = 0.26 s. 5000 samples estimate a std to ~1 %; the bound allows 0.01."""
    r, _, _, v_hat, _ = _run(T_F, 5000, lambda k: np.zeros(3), pos_noise_m=1e-3)
    rng = np.random.default_rng(1)
    raw = np.diff(1e-3 * rng.standard_normal((5000, 3)), axis=0) / TS
    ratio = np.std(np.diff(v_hat, axis=0)) / np.std(raw)
    assert ratio < 0.01


def test_an_unexplained_acceleration_still_reaches_delta_v() -> None:
    """A constant acceleration the model does not know (c, e.g. SIH's drag at 0.5 m/s):
    Delta v_hat converges to c Ts (the integral action of (23) still sees it), and r_hat stays
    behind: in steady state the innovation is c Ts^2 / b and r - r_hat = (1 - a) c Ts^2 / b =
    lambda^2 c Ts^2 / b (3.1 cm for c = 0.5 m/s^2 at T = 0.26 s: why y(k) of (23) stays the
    reported position)."""
    c = np.array([0.5, 0.0, -0.2])
    r, _, r_hat, v_hat, _ = _run(T_F, 1500, lambda k: np.zeros(3), accel_m_s2=c)
    np.testing.assert_allclose(np.diff(v_hat, axis=0)[-1], c * TS, rtol=1e-3, atol=1e-12)
    b = (1.0 - math.exp(-TS / T_F)) ** 2
    lam2 = math.exp(-2 * TS / T_F)
    np.testing.assert_allclose(r[-1] - r_hat[-1], lam2 * c * TS**2 / b, rtol=1e-3, atol=1e-9)


def _agent(cfg: MpcConfig) -> FormationAgent:
    form = Formation(
        StructureTrajectory(origin_enu_m=(0.0, 2.0, 2.0), speed_m_s=0.5),
        (FormationSlot(1, (0, 0, 0)),),
    )
    return FormationAgent(AgentConfig(1, cfg), VirtualStructure(form))


def test_jittered_samples_of_a_vehicle_on_its_path_need_no_correction() -> None:
    """A vehicle exactly on its 0.5 m/s path, sampled every 16 or 24 ms (PX4 SIH's stream, in
    its own time stamps): with the increments taken over the vehicle's interval the agent sees
    a steady flight and commands hover. Taken as 20 ms steps, the same samples would read as
    0.4 / 0.6 m/s alternating."""
    cfg = MpcConfig(inner_loop_tau_s=TAU, inner_loop_delay_steps=DELAY, rho=0.3,
                    delta_u_max_m_s2=0.0)  # fmt: skip
    agent = _agent(cfg)
    t = 0.0
    tilt = []
    for k in range(300):
        pos = np.array([0.5 * t, 2.0, 2.0])
        sp, rep = agent.step(OwnState(t, pos, np.array([0.5, 0.0, 0.0]), k), {})
        u = input_from_attitude(sp.thrust_n, sp.q_enu_flu, cfg.mass_kg, cfg.g_m_s2)
        tilt.append(float(np.abs(u[:2]).max()))
        t = round(t + (0.016 if k % 2 else 0.024), 3)
    # The first step takes x(k-1) from the velocity; from then on nothing to correct: OSQP's
    # 1e-4 stopping rule leaves micro-commands (measured < 1e-3 m/s^2 without jitter).
    assert max(tilt[5:]) < 1e-2
