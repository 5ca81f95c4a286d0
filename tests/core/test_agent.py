"""FormationAgent on an ideal double-integrator plant: tracking, integral action, avoidance,
neighbour bookkeeping, the failure policy, no NaN."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavformation.agent.control import HARD_TOL_N, AgentConfig, FormationAgent, StepReport
from mavformation.agent.ports import NeighbourState, OwnState
from mavformation.core.formation import VirtualStructure
from mavformation.core.model import discretise, interleave
from mavformation.core.mpc import MpcStep, SolveStatus
from mavformation.core.params import (
    CollisionRule,
    Formation,
    FormationSlot,
    MpcConfig,
    StructureTrajectory,
)
from mavformation.core.thrust import input_from_attitude, thrust_vector_n

CFG = MpcConfig()
TS = CFG.ts_s
AD, BD, _ = discretise(TS)
PHI_MAX = math.radians(CFG.phi_max_deg)


def _agent(
    target: tuple[float, float, float],
    collision: tuple[CollisionRule, ...] = (),
    cfg: MpcConfig = CFG,
    speed: float = 0.0,
) -> FormationAgent:
    form = Formation(
        StructureTrajectory(origin_enu_m=target, speed_m_s=speed), (FormationSlot(1, (0, 0, 0)),)
    )
    return FormationAgent(AgentConfig(1, cfg, collision), VirtualStructure(form))


def _fly(
    agent: FormationAgent,
    start: tuple[float, float, float],
    steps: int,
    disturbance: Callable[[int], np.ndarray] | None = None,
    neighbours: Callable[[int], Mapping[int, NeighbourState]] | None = None,
) -> tuple[np.ndarray, list[StepReport]]:
    """x(k+1) = Ad x + Bd (u + d): the plant is the controller's own model (19), and u is what the
    vehicle would do with the setpoint, input_from_attitude(|f|, q) of (36)-(38) inverted."""
    x = interleave(np.asarray(start, dtype=float), np.zeros(3))
    traj, reports = [], []
    for k in range(steps):
        own = OwnState(k * TS, x[0::2].copy(), x[1::2].copy(), k)
        sp, rep = agent.step(own, neighbours(k) if neighbours else {})
        u = input_from_attitude(sp.thrust_n, sp.q_enu_flu, CFG.mass_kg, CFG.g_m_s2)
        d = disturbance(k) if disturbance else np.zeros(3)
        x = AD @ x + BD @ (u + d)
        traj.append(x[0::2].copy())
        reports.append(rep)
    return np.array(traj), reports


def _tilt(u: np.ndarray) -> float:
    f = thrust_vector_n(u, CFG.mass_kg, CFG.g_m_s2)
    return math.acos(f[2] / np.linalg.norm(f))


# ------------------------------------------------------------------------------ tracking


def test_tracks_a_static_reference_with_zero_steady_state_error() -> None:
    target = np.array([1.0, 2.0, 3.0])
    traj, reps = _fly(_agent(tuple(target)), (0.0, 1.5, 2.5), 600)
    err = np.abs(traj[-100:] - target).max()
    # The plant is the model: the closed loop converges geometrically and the last 2 s sit at
    # 3e-10 m (measured); 1e-6 m leaves room for OSQP's 1e-4 stopping rule.
    assert err <= 1e-6
    assert not any(r.fallback for r in reps)
    assert all(r.tilt_deg <= CFG.phi_max_deg + 1e-6 for r in reps)
    np.testing.assert_array_equal(reps[-1].ref_enu_m, target)


def test_constant_disturbance_is_rejected_by_the_incremental_form() -> None:
    """Paper Sec IV: the incremental-input form gives integral action: zero steady-state error
    under a constant unknown disturbance (here 0.5 m/s^2 on y from t = 2 s)."""
    target = np.array([0.0, 2.0, 2.0])
    d = np.array([0.0, 0.5, 0.0])
    traj, reps = _fly(_agent(tuple(target)), tuple(target), 900, lambda k: d if k >= 100 else 0 * d)
    dip = np.abs(traj[100:, 1] - target[1]).max()
    assert dip > 1e-4  # the disturbance did push the vehicle (measured 1.8 mm)
    # No steady-state offset: over t = 16-18 s the error is 1e-5 m at most (measured 2e-8 m).
    # Not zero: warm-started solves stop at OSQP's 1e-4 rule after ~5 iterations, leaving
    # micrometre transients that decay (7e-7 m at 12 s, 5e-11 m at 20 s).
    err = np.abs(traj[-100:] - target).max()
    assert err <= 1e-5
    # the command has absorbed the disturbance: u_y -> -0.5 (measured within 2e-6 at 14 s)
    assert reps[-1].u_enu_m_s2[1] == pytest.approx(-0.5, abs=1e-4)


def test_tracks_the_moving_structure() -> None:
    agent = _agent((0.0, 2.0, 2.0), speed=0.5)
    traj, _ = _fly(agent, (0.0, 2.0, 2.0), 500)
    t = TS * np.arange(1, 501)
    # with reference preview the ramp is followed with no lag (measured 4e-10 m at the end)
    np.testing.assert_allclose(traj[-100:, 0], 0.5 * t[-100:], atol=1e-4)


# ------------------------------------------------------------------------------ neighbours


def _nb(t: float, pos: tuple[float, float, float], vid: int = 2) -> NeighbourState:
    return NeighbourState(vid, t, np.array(pos, dtype=float), np.zeros(3), 0)


RULE_Y = CollisionRule(neighbour_id=2, d_m=(0.0, 1.0, 0.0))  # Source: paper Fig 10, D = [0 1 0]


def test_a_neighbour_is_never_approached_closer_than_d() -> None:
    """Neighbour held at y = 0, the vehicle starts at y = 1.5 and its reference is at y = -1.5,
    on the other side: it must stop at y >= 0 + 1."""
    agent = _agent((0.0, -1.5, 2.0), (RULE_Y,))
    traj, reps = _fly(agent, (0.0, 1.5, 2.0), 300, neighbours=lambda k: {2: _nb(k * TS, (0, 0, 2))})
    # 1 mm: the soft row is held to the accuracy of OSQP's iterates (some solves on the way stop
    # at MAX_ITER); measured overshoot 0.1 mm
    assert traj[:, 1].min() >= 1.0 - 1e-3
    # it does ride the bound (5 mm: measured within 0.2 mm of it from t = 3 s on)
    assert np.abs(traj[150:, 1] - 1.0).max() <= 5e-3
    assert all(r.constrained_by == (2,) for r in reps)
    assert all(r.stale == () and r.missing == () for r in reps)


def test_a_stale_neighbour_is_still_avoided_and_reported() -> None:
    agent = _agent((0.0, -1.5, 2.0), (RULE_Y,))
    # heard once at t = 0, never again
    traj, reps = _fly(agent, (0.0, 1.5, 2.0), 300, neighbours=lambda k: {2: _nb(0.0, (0, 0, 2))})
    assert traj[:, 1].min() >= 1.0 - 1e-3  # as above
    stale_after = agent.cfg.neighbour_stale_after_s
    for r in reps:
        assert r.constrained_by == (2,)
        assert r.stale == ((2,) if r.t_s > stale_after else ())


def test_a_missing_neighbour_is_reported() -> None:
    rules = (RULE_Y, CollisionRule(neighbour_id=3, d_m=(0.0, 1.0, 0.0)))
    agent = _agent((0.0, -1.5, 2.0), rules)
    _, reps = _fly(agent, (0.0, 1.5, 2.0), 5, neighbours=lambda k: {2: _nb(k * TS, (0, 0, 2))})
    for r in reps:
        assert r.missing == (3,)
        assert r.constrained_by == (2,)


def test_disabled_and_not_yet_active_rules() -> None:
    rules = (
        CollisionRule(neighbour_id=2, d_m=(0.0, 1.0, 0.0), enabled=False),
        CollisionRule(neighbour_id=3, d_m=(0.0, 1.0, 0.0), active_from_s=0.05),
    )
    agent = _agent((0.0, -1.5, 2.0), rules)
    nbs = {2: _nb(0.0, (0, 0, 2), 2), 3: _nb(0.0, (0, 0, 2), 3)}
    _, reps = _fly(agent, (0.0, 1.5, 2.0), 5, neighbours=lambda k: nbs)
    assert [r.constrained_by for r in reps] == [(), (), (), (3,), (3,)]  # t = 0, .02, .04, .06..


# ------------------------------------------------------------------------------ failure policy


def _failed(step: MpcStep) -> MpcStep:
    return MpcStep(
        u_enu_m_s2=np.full(3, np.nan),
        delta_u=np.full_like(step.delta_u, np.nan),
        status=SolveStatus.FAILED,
        iterations=0,
        solve_time_us=0.0,
        max_violation_m=0.0,
        rescued=False,
        hard_violation_n=0.0,
        delta_u_violation_m_s2=0.0,
        predicted_y_enu_m=step.predicted_y_enu_m,
    )


def test_fallback_when_the_solver_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    agent = _agent((3.0, 3.0, 4.0))
    real_solve = agent.mpc.solve
    plans: list[np.ndarray] = []

    def recording(*args: np.ndarray) -> MpcStep:
        step = real_solve(*args)
        plans.append(step.delta_u.copy())
        return step

    monkeypatch.setattr(agent.mpc, "solve", recording)
    _, reps = _fly(agent, (0.0, 0.0, 2.0), 10)
    assert not any(r.fallback for r in reps)
    u_prev = reps[-1].u_enu_m_s2
    monkeypatch.setattr(agent.mpc, "solve", lambda *a: _failed(real_solve(*a)))
    own = OwnState(10 * TS, np.array([0.05, 0.05, 2.05]), np.array([0.3, 0.3, 0.3]), 10)
    for j in range(1, CFG.control_horizon_m + 2):
        sp, rep = agent.step(own, {})
        assert rep.fallback and rep.status is SolveStatus.FAILED
        assert np.all(np.isfinite(rep.u_enu_m_s2))
        assert np.all(np.isfinite(sp.q_enu_flu)) and math.isfinite(sp.thrust_n)
        assert _tilt(rep.u_enu_m_s2) <= PHI_MAX + 1e-9
        assert CFG.f_min_n - 1e-9 <= sp.thrust_n <= CFG.f_max_n + 1e-9
        # the previous plan's next increment, then hold once the plan is used up
        step_du = plans[-1][3 * j : 3 * j + 3] if j < CFG.control_horizon_m else np.zeros(3)
        np.testing.assert_allclose(rep.u_enu_m_s2, u_prev + step_du, atol=1e-12)
        u_prev = rep.u_enu_m_s2
        assert agent.failures == j


def test_fallback_on_the_first_step_holds_hover(monkeypatch: pytest.MonkeyPatch) -> None:
    agent = _agent((0.0, 0.0, 2.0))
    real_solve = agent.mpc.solve
    monkeypatch.setattr(agent.mpc, "solve", lambda *a: _failed(real_solve(*a)))
    sp, rep = agent.step(OwnState(0.0, np.array([0.0, 0.0, 2.0]), np.zeros(3), 0), {})
    assert rep.fallback
    np.testing.assert_array_equal(rep.u_enu_m_s2, np.zeros(3))
    assert sp.thrust_n == pytest.approx(CFG.mass_kg * CFG.g_m_s2)


def test_fallback_when_the_hard_rows_are_broken(monkeypatch: pytest.MonkeyPatch) -> None:
    agent = _agent((0.0, 0.0, 2.0))
    real_solve = agent.mpc.solve

    def broken(*a: np.ndarray) -> MpcStep:
        s = real_solve(*a)
        return MpcStep(
            s.u_enu_m_s2 + 5.0, s.delta_u + 5.0, SolveStatus.SOLVED, s.iterations,
            s.solve_time_us, s.max_violation_m, False, 2 * HARD_TOL_N, 0.0, s.predicted_y_enu_m,
        )  # fmt: skip

    monkeypatch.setattr(agent.mpc, "solve", broken)
    _, rep = agent.step(OwnState(0.0, np.array([0.0, 0.0, 2.0]), np.zeros(3), 0), {})
    assert rep.fallback and rep.status is SolveStatus.SOLVED
    np.testing.assert_array_equal(rep.u_enu_m_s2, np.zeros(3))


def test_an_accepted_command_keeps_the_delta_u_rows() -> None:
    agent = _agent((0.0, 0.0, 5.0))
    own = OwnState(0.0, np.array([-2.0, -2.0, 5.0]), np.array([0.0, 0.0, -0.5]), 0)
    _, rep = agent.step(own, {})
    # u(k-1) = 0 (hover) before the first step, so u*(k) is the increment itself
    assert rep.fallback or np.max(np.abs(rep.u_enu_m_s2)) <= CFG.delta_u_max_m_s2 + 1e-3


# ------------------------------------------------------------------------------ no NaN, ever

_coord = st.floats(-50.0, 50.0)
_vel = st.floats(-20.0, 20.0)


@settings(max_examples=30, deadline=None)
@given(
    pos=st.tuples(_coord, _coord, st.floats(-5.0, 50.0)),
    vel=st.tuples(_vel, _vel, _vel),
    nb_pos=st.lists(st.tuples(_coord, _coord, st.floats(-5.0, 50.0)), max_size=3),
    same_as_own=st.booleans(),
    target=st.tuples(_coord, _coord, st.floats(0.5, 30.0)),
)
def test_no_nan_ever(
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    nb_pos: list[tuple[float, float, float]],
    same_as_own: bool,
    target: tuple[float, float, float],
) -> None:
    if same_as_own:  # a neighbour exactly on top of us (the tie of the sign rule)
        nb_pos = [pos, *nb_pos]
    rules = tuple(CollisionRule(i + 2, (1.0, 1.0, 0.5)) for i in range(len(nb_pos)))
    agent = _agent(target, rules)
    nbs = {i + 2: _nb(0.0, p, i + 2) for i, p in enumerate(nb_pos)}
    p, v = np.array(pos), np.array(vel)
    for k in range(3):
        sp, rep = agent.step(OwnState(k * TS, p, v, k), nbs)
        assert math.isfinite(sp.thrust_n)
        assert np.all(np.isfinite(sp.q_enu_flu))
        assert np.linalg.norm(sp.q_enu_flu) == pytest.approx(1.0, abs=1e-12)
        assert np.all(np.isfinite(rep.u_enu_m_s2))
        # the last-line saturation keeps the true limits whatever the solver did
        assert rep.tilt_deg <= CFG.phi_max_deg + 1e-6
        assert CFG.f_min_n - 1e-9 <= sp.thrust_n <= CFG.f_max_n + 1e-9
        p = p + v * TS


def test_dominant_axis_keeps_d_only_on_the_axis_with_most_margin() -> None:
    from mavformation.agent.control import dominant_axis

    d = np.array([1.0, 2.0, 0.0])
    # 3 m apart in x (3 D_x), 4 m in y (2 D_y): x has the most margin
    np.testing.assert_array_equal(dominant_axis(np.array([3.0, -4.0, 9.0]), d), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(dominant_axis(np.array([0.5, 4.0, 0.0]), d), [0.0, 2.0, 0.0])
    # z is never chosen while d_z = 0, however far apart
    np.testing.assert_array_equal(dominant_axis(np.array([0.0, 0.1, 50.0]), d), [0.0, 2.0, 0.0])
    np.testing.assert_array_equal(dominant_axis(np.ones(3), np.zeros(3)), np.zeros(3))


def test_a_lost_state_does_not_corrupt_the_incremental_state() -> None:
    """Hovering on target with states 0..9, then state 10 lost: the step at 11 must see the
    same one-step increment (zero) and command the same hover, not a two-step difference."""
    agent = _agent((0.0, 0.0, 2.0))
    here = np.array([0.0, 0.0, 2.0])
    for k in range(10):
        agent.step(OwnState(k * CFG.ts_s, here, np.zeros(3), k), {})
    _, before = agent.step(OwnState(10 * CFG.ts_s, here, np.zeros(3), 10), {})
    agent2 = _agent((0.0, 0.0, 2.0))
    for k in range(10):
        agent2.step(OwnState(k * CFG.ts_s, here, np.zeros(3), k), {})
    _, after_gap = agent2.step(OwnState(11 * CFG.ts_s, here, np.zeros(3), 11), {})
    np.testing.assert_allclose(after_gap.u_enu_m_s2, before.u_enu_m_s2, atol=1e-9)


def test_a_stale_neighbours_distance_grows_with_its_silence() -> None:
    """D of a silent neighbour grows by |v| t + a t^2 / 2 past the stale threshold, capped."""
    agent = FormationAgent(
        AgentConfig(1, CFG, (CollisionRule(2, (0.0, 1.0, 0.0)),)),
        VirtualStructure(Formation(slots=(FormationSlot(1, (0.0, 0.0, 0.0)),))),
    )
    own = OwnState(10.0, np.array([0.0, 2.0, 2.0]), np.zeros(3), 500)
    v = np.array([0.0, 0.4, 0.0])

    def bound(t_nb: float) -> float:
        nb = NeighbourState(2, t_nb, np.array([0.0, 0.0, 2.0]), v, 1)
        lo, _, _, stale, _ = agent._collision_rows(own, {2: nb})
        return float(lo[1])

    assert bound(10.0) == pytest.approx(1.0)  # current: the paper's D from r_j(k)
    assert bound(9.8) == pytest.approx(0.4 * 0.2 + 1.0)  # late: r_j dead-reckoned for 0.2 s
    a = CFG.g_m_s2 * math.tan(math.radians(CFG.phi_max_deg))
    t = 1.0 - 0.5  # 1 s old, 0.5 s past the threshold: dead-reckoned for 0.5 s, D grows after
    assert bound(9.0) == pytest.approx(0.4 * 0.5 + 1.0 + 0.4 * t + 0.5 * a * t * t)
    assert bound(0.0) == pytest.approx(0.4 * 0.5 + 1.0 + 1.0)  # capped at stale_margin_max_m
