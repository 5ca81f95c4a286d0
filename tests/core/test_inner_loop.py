"""The inner loop in the model: lag and delay matrices, the paper's model at tau = 0, the observer,
the preset and its validation, and a lagged point mass flown with and without the model."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from mavformation.agent.control import AgentConfig, FormationAgent, StepReport
from mavformation.agent.ports import OwnState
from mavformation.core.formation import VirtualStructure
from mavformation.core.inner_loop import INNER_LOOP_PRESETS, InnerLoopObserver
from mavformation.core.model import (
    discretise,
    incremental_model,
    incremental_state,
    lagged_model,
    prediction_matrices,
)
from mavformation.core.mpc import FormationMpc, early_steps
from mavformation.core.params import MpcConfig
from mavformation.core.thrust import input_from_attitude
from mavformation.scenario.load import ConfigError, load_scenario, loads_scenario

TS = 0.02
ROOT = Path(__file__).resolve().parents[2]
FIG8 = ROOT / "tools" / "scenarios" / "paper_fig8.toml"


def _paper_prediction(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """G and Phi of (24)-(29) built as before the inner loop existed (9-state xi)."""
    Ad, Bd, Cd = discretise(TS)
    A = np.zeros((9, 9))
    A[:6, :6] = Ad
    A[6:, :6] = Cd @ Ad
    A[6:, 6:] = np.eye(3)
    B = np.vstack([Bd, Cd @ Bd])
    C = np.hstack([np.zeros((3, 6)), np.eye(3)])
    CA = [C]
    for _ in range(n):
        CA.append(CA[-1] @ A)
    G = np.zeros((3 * n, 3 * m))
    Phi = np.zeros((3 * n, 9))
    for i in range(1, n + 1):
        Phi[3 * (i - 1) : 3 * i] = CA[i]
        for j in range(1, min(i, m) + 1):
            G[3 * (i - 1) : 3 * i, 3 * (j - 1) : 3 * j] = CA[i - j] @ B
    return G, Phi


def test_no_lag_is_the_papers_model_bit_for_bit() -> None:
    for got, want in zip(lagged_model(TS), discretise(TS), strict=True):
        np.testing.assert_array_equal(got, want)
    G, Phi = prediction_matrices(TS, 80, 5, (0.0, 0.0, 0.0), 0)
    G0, Phi0 = _paper_prediction(80, 5)
    assert G.shape == (240, 15) and Phi.shape == (240, 9)
    np.testing.assert_array_equal(G, G0)
    np.testing.assert_array_equal(Phi, Phi0)
    mpc = FormationMpc(MpcConfig())  # the defaults are the paper's model
    np.testing.assert_array_equal(mpc.G, G0)
    np.testing.assert_array_equal(mpc.Phi, Phi0)
    assert InnerLoopObserver(TS, (0.0, 0.0, 0.0), 0).size == 0


@pytest.mark.parametrize("tau", [(0.26, 0.26, 0.05), (0.0, 0.14, 0.0), (1e-3, 0.5, 1.2)])
def test_lag_matches_the_matrix_exponential(tau: tuple[float, float, float]) -> None:
    """Ad, Bd of the lag (d = 0) equal expm([[A, B], [0, 0]] Ts) of the continuous plant."""
    Ad, Bd, Cd = lagged_model(TS, tau, 0)
    lagged = [a for a in range(3) if tau[a] > 0]
    nx = 6 + len(lagged)
    assert Ad.shape == (nx, nx) and Bd.shape == (nx, 3) and Cd.shape == (3, nx)
    A = np.zeros((nx, nx))
    B = np.zeros((nx, 3))
    for a in range(3):
        A[2 * a, 2 * a + 1] = 1.0  # r' = v
        if tau[a] > 0:
            i = 6 + lagged.index(a)
            A[2 * a + 1, i] = 1.0  # v' = a
            A[i, i], B[i, a] = -1.0 / tau[a], 1.0 / tau[a]  # a' = (u - a) / tau
        else:
            B[2 * a + 1, a] = 1.0  # v' = u (15)-(16)
    aug = np.zeros((nx + 3, nx + 3))
    aug[:nx, :nx], aug[:nx, nx:] = A, B
    E = scipy.linalg.expm(aug * TS)
    # expm is accurate to ~1e-15 relative; tau = 1 ms makes entries up to 1/tau (stiff), 1e-12.
    np.testing.assert_allclose(Ad, E[:nx, :nx], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Bd, E[:nx, nx:], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(Cd[:, :6], discretise(TS)[2])


class _LaggedPointMass:
    """A point mass whose acceleration follows w(k) = u(k - d) through a(t) = w + (a0 - w)
    e^(-t / tau) per axis: integrated in closed form within each step (no model.py code)."""

    def __init__(self, tau: tuple[float, float, float], delay: int | tuple[int, int, int]) -> None:
        d = (delay,) * 3 if isinstance(delay, int) else delay
        self.tau, self.buf = tau, [[0.0] * d[ax] for ax in range(3)]  # per axis
        self.r, self.v, self.a = np.zeros(3), np.zeros(3), np.zeros(3)

    def step(self, u: np.ndarray) -> None:
        w = np.empty(3)
        for ax in range(3):
            self.buf[ax].append(float(u[ax]))
            w[ax] = self.buf[ax].pop(0)
        for ax in range(3):
            t, tau, a0, wa = TS, self.tau[ax], self.a[ax], w[ax]
            if tau == 0.0:
                self.r[ax] += self.v[ax] * t + wa * t * t / 2
                self.v[ax] += wa * t
                continue
            e = math.exp(-t / tau)
            self.r[ax] += self.v[ax] * t + wa * t * t / 2 + (a0 - wa) * tau * (t - tau * (1 - e))
            self.v[ax] += wa * t + (a0 - wa) * tau * (1 - e)
            self.a[ax] = wa + (a0 - wa) * e


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    tau=st.sampled_from([(0.26, 0.26, 0.0), (0.14, 0.3, 0.05), (0.0, 0.0, 0.0)]),
    delay=st.sampled_from([0, 1, 3]),
)
def test_prediction_with_the_observer_matches_the_lagged_plant(
    seed: int, tau: tuple[float, float, float], delay: int
) -> None:
    """After a random command history, xi(k) from the measured r, v and the observer's state,
    propagated by Y = G dU + Phi xi (28)-(29), equals the plant driven by the same increments."""
    rng = np.random.default_rng(seed)
    n, m = 40, 5
    plant = _LaggedPointMass(tau, delay)
    obs = InnerLoopObserver(TS, tau, delay)
    u = np.zeros(3)
    prev = (plant.r.copy(), plant.v.copy())
    for _ in range(int(rng.integers(1, 30))):
        u = u + rng.normal(scale=0.3, size=3)
        prev = (plant.r.copy(), plant.v.copy())
        plant.step(u)
        obs.advance(u)
    lagged = [a for a in range(3) if tau[a] > 0]
    np.testing.assert_allclose(obs.state()[: len(lagged)], plant.a[lagged], atol=1e-12)
    xi = incremental_state(plant.r, plant.v, prev[0], prev[1], obs.increment())
    G, Phi = prediction_matrices(TS, n, m, tau, delay)
    dU = rng.normal(scale=0.3, size=3 * m)
    ys = []
    for i in range(n):
        if i < m:
            u = u + dU[3 * i : 3 * i + 3]
        plant.step(u)
        ys.append(plant.r.copy())
    # Round-off only (positions O(10) m, ~70 steps of float64 sums).
    np.testing.assert_allclose(G @ dU + Phi @ xi, np.concatenate(ys), rtol=1e-10, atol=1e-10)


def test_delay_holds_the_output_for_d_steps() -> None:
    """With a delay of d steps, y(k+1..k+d) do not depend on Delta U: G's first 3d rows are 0,
    and row d+1 is the first that moves (by Ts^2 / 2 per unit increment without a lag)."""
    d = 3
    G, _ = prediction_matrices(TS, 20, 5, (0.0, 0.0, 0.0), d)
    np.testing.assert_array_equal(G[: 3 * d], 0.0)
    np.testing.assert_allclose(G[3 * d : 3 * d + 3, :3], TS**2 / 2 * np.eye(3), atol=1e-15)
    A, _, _ = incremental_model(TS, (0.0, 0.0, 0.0), d)
    assert A.shape == (9 + 3 * d, 9 + 3 * d)


def test_observer_hold_equals_repeated_advance() -> None:
    a, b = InnerLoopObserver(TS, (0.26, 0.26, 0.0), 2), InnerLoopObserver(TS, (0.26, 0.26, 0.0), 2)
    u = np.array([0.5, -0.2, 0.1])
    a.hold(7, u)
    for _ in range(7):
        b.advance(u)
    np.testing.assert_array_equal(a.state(), b.state())
    np.testing.assert_array_equal(a.increment(), b.increment())
    # The buffer holds u(k-2), u(k-1): both u by now; the lag approaches u as 1 - alpha^7.
    np.testing.assert_array_equal(a.state()[2:], np.concatenate([u, u]))
    alpha = math.exp(-TS / 0.26)
    np.testing.assert_allclose(a.state()[:2], u[:2] * (1 - alpha**5), rtol=1e-12)


# --- configuration -------------------------------------------------------------------------------


def _load(*sets: str) -> MpcConfig:
    return load_scenario(FIG8, list(sets)).controller


MINIMAL = """
name = "m"
duration_s = 2.0
settle_time_s = 1.0
[controller]
{controller}
[formation.trajectory]
[[formation.slots]]
vehicle_id = 1
offset_m = [0.0, 0.0, 0.0]
[[vehicles]]
vehicle_id = 1
start_enu_m = [0.0, 2.0, 2.0]
"""


def test_preset_fills_its_settings_and_explicit_values_win() -> None:
    px4 = INNER_LOOP_PRESETS["px4"]
    c = loads_scenario(MINIMAL.format(controller='inner_loop = "px4"'), "m.toml").controller
    assert c.inner_loop_tau_s == px4.tau_s and c.inner_loop_delay_steps == px4.delay_steps(TS)
    assert c.rho == px4.rho and c.delta_u_max_m_s2 == px4.delta_u_max_m_s2
    assert c.disturbance_observer_tau_s == px4.disturbance_observer_tau_s > 0.0
    assert (
        MpcConfig()
        == loads_scenario(MINIMAL.format(controller='inner_loop = "ideal"'), "m").controller
    )
    # paper_fig8.toml sets rho = 0.01 itself: that stays.
    c = _load('controller.inner_loop="px4"')
    assert c.inner_loop_tau_s == px4.tau_s and c.rho == 0.01
    c = _load('controller.inner_loop="px4"', "controller.inner_loop_tau_s=0.1")
    assert c.inner_loop_tau_s == (0.1, 0.1, 0.1)  # a scalar is every axis
    c = _load('controller.inner_loop="arducopter"', "controller.inner_loop_delay_steps=2")
    assert c.inner_loop_tau_s == INNER_LOOP_PRESETS["arducopter"].tau_s
    assert c.inner_loop_delay_steps == 2
    assert _load('controller.inner_loop="ideal"') == _load()


@pytest.mark.parametrize(
    ("setting", "key", "rule"),
    [
        ('controller.inner_loop="betaflight"', "controller.inner_loop", "must be one of"),
        ("controller.inner_loop=3", "controller.inner_loop", "must be one of"),
        ("controller.inner_loop_tau_s=-0.1", "controller.inner_loop_tau_s", "in [0, "),
        ("controller.inner_loop_tau_s=[0.1, 2.0, 0.1]", "controller.inner_loop_tau_s", "1.6"),
        ("controller.inner_loop_tau_s=[0.1, 0.1]", "controller.inner_loop_tau_s", "3 numbers"),
        ('controller.inner_loop_tau_s="fast"', "controller.inner_loop_tau_s", "array"),
        ("controller.inner_loop_delay_steps=-1", "controller.inner_loop_delay_steps", "= 75)"),
        ("controller.inner_loop_delay_steps=0.5", "controller.inner_loop_delay_steps", "integer"),
    ],
)
def test_bad_inner_loop_settings_name_the_key(setting: str, key: str, rule: str) -> None:
    with pytest.raises(ConfigError) as err:
        _load(setting)
    assert err.value.key == key
    assert rule in err.value.rule


# --- behaviour on a lagged plant -----------------------------------------------------------------


def _fly_fig8_vehicle2(
    plant_tau: tuple[float, float, float],
    delay: int | tuple[int, int, int],
    cfg: MpcConfig,
    duration_s: float = 16.0,
) -> list[StepReport]:
    """Fig 8's vehicle 2 alone (1.5 m off its slot at t = 0) on the lagged point mass."""
    sc = load_scenario(FIG8)
    v = sc.vehicles[1]
    agent = FormationAgent(AgentConfig(v.vehicle_id, cfg, ()), VirtualStructure(sc.formation))
    plant = _LaggedPointMass(plant_tau, delay)
    plant.r = np.array(v.start_enu_m, dtype=float)
    out = []
    for k in range(int(round(duration_s / TS))):
        sp, rep = agent.step(OwnState(k * TS, plant.r.copy(), plant.v.copy(), k), {})
        plant.step(input_from_attitude(sp.thrust_n, sp.q_enu_flu, cfg.mass_kg, cfg.g_m_s2))
        out.append(rep)
    return out


def _after(reports: list[StepReport], t_s: float) -> list[StepReport]:
    return [r for r in reports if r.t_s >= t_s]


PX4 = INNER_LOOP_PRESETS["px4"]
PX4_CFG = dataclasses.replace(
    load_scenario(FIG8).controller,
    inner_loop_tau_s=PX4.tau_s,
    inner_loop_delay_steps=PX4.delay_steps(TS),
    rho=PX4.rho,
    delta_u_max_m_s2=PX4.delta_u_max_m_s2,
)


@pytest.mark.parametrize(
    ("plant_tau", "delay"),
    [
        (PX4.tau_s, PX4.delay_steps(TS)),  # the preset's own model
        ((0.26, 0.26, 0.0), 0),  # the same 0.26 s as a pure first-order lag (PX4's P loop)
        # The ends of the measured splits (docs/real_autopilots.md, "Inner loops measured"):
        # 0.15 s + 0.11 s, and
        # the earlier, mostly-delay 0.05 s + 11 steps; thrust 0.025-0.05 s + 0-5 steps.
        ((0.15, 0.15, 0.025), (5, 5, 0)),
        ((0.05, 0.05, 0.05), (11, 11, 5)),
    ],
)
def test_lag_unaware_mpc_limit_cycles_and_the_px4_preset_settles(
    plant_tau: tuple[float, float, float], delay: int | tuple[int, int, int]
) -> None:
    """PX4's measured command-to-acceleration lag (tau + d = 0.255 s, the split uncertain) on a
    point mass. The bounds are issue 10's targets for a settled vehicle, after 8 s: mean commanded
    tilt < 2 deg, sway < 5 cm peak to peak, error <= 8 cm, rescued QPs < 5 %; a limit cycle is a
    command that keeps reaching the tilt cap phi_max."""
    paper = load_scenario(FIG8).controller
    unaware = _after(_fly_fig8_vehicle2(plant_tau, delay, paper), 8.0)
    tilt = np.array([r.tilt_deg for r in unaware])
    assert tilt.max() >= paper.phi_max_deg - 1e-6  # at the cap, long after the start-up
    assert tilt.mean() >= 2.0
    aware = _after(_fly_fig8_vehicle2(plant_tau, delay, PX4_CFG), 8.0)
    err = np.array([r.pos_enu_m - r.ref_enu_m for r in aware])
    assert np.mean([r.tilt_deg for r in aware]) < 2.0
    assert (err.max(axis=0) - err.min(axis=0)).max() < 0.05
    assert np.linalg.norm(err, axis=1).max() <= 0.08
    assert sum(r.rescued for r in aware) < 0.05 * len(aware)
    assert not any(r.fallback for r in aware)


def test_early_window_has_its_own_slack_and_the_papers_qp_is_unchanged() -> None:
    """With tau or d, the soft rows of steps 1..K (K = d + ceil(tau/Ts)) use slacks 3..5 and the
    rest slacks 0..2; without, the QP has the paper's 3M + 3 variables (docs/mpc.md)."""
    n, m = MpcConfig().horizon_n, MpcConfig().control_horizon_m
    assert early_steps(MpcConfig()) == 0
    assert FormationMpc(MpcConfig()).n_variables == 3 * m + 3
    cfg = MpcConfig(inner_loop_tau_s=(0.26, 0.26, 0.0), inner_loop_delay_steps=2)
    k = early_steps(cfg)
    assert k == 2 + math.ceil(0.26 / TS)
    mpc = FormationMpc(cfg)
    assert mpc.n_variables == 3 * m + 6
    assert mpc.n_rows == FormationMpc(MpcConfig()).n_rows + 3
    A = mpc._A.toarray()  # noqa: SLF001 (the row layout is the point of this test)
    nu = 3 * m
    for rows in (slice(0, 3 * n), slice(3 * n, 6 * n)):  # output lower, upper
        slack = np.abs(A[rows, nu : nu + 6])
        early, late = slack[: 3 * k], slack[3 * k :]
        np.testing.assert_array_equal(early[:, :3], 0.0)
        np.testing.assert_array_equal(late[:, 3:], 0.0)
        np.testing.assert_array_equal(early[:, 3:], np.tile(np.eye(3), (k, 1)))
        np.testing.assert_array_equal(late[:, :3], np.tile(np.eye(3), (n - k, 1)))


def test_agent_observer_follows_the_plant_through_lost_states() -> None:
    """The agent's observer is the plant's own lag when the plant is the model, also after states
    were lost (the vehicle kept flying the last command; the observer replays it)."""
    tau, d = (0.26, 0.26, 0.1), 2
    cfg = dataclasses.replace(
        load_scenario(FIG8).controller, inner_loop_tau_s=tau, inner_loop_delay_steps=d
    )
    sc = load_scenario(FIG8)
    v = sc.vehicles[1]
    agent = FormationAgent(AgentConfig(v.vehicle_id, cfg, ()), VirtualStructure(sc.formation))
    plant = _LaggedPointMass(tau, d)
    plant.r = np.array(v.start_enu_m, dtype=float)
    u = np.zeros(3)
    for k in range(150):
        if not 60 <= k < 66:  # six states lost: no command, the vehicle holds u
            sp, _ = agent.step(OwnState(k * TS, plant.r.copy(), plant.v.copy(), k), {})
            u = input_from_attitude(sp.thrust_n, sp.q_enu_flu, cfg.mass_kg, cfg.g_m_s2)
        plant.step(u)
        if k in (59, 70, 149):
            # The vehicle's realised accelerations and its delayed commands, as the observer
            # has them after advancing with this step's command (round-off only).
            z = agent.inner_loop.state()
            np.testing.assert_allclose(z[:3], plant.a, atol=1e-9)
            np.testing.assert_allclose(z[3:6], [b[0] for b in plant.buf], atol=1e-9)
