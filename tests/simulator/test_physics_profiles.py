"""Vehicle profiles (sim_vehicles/physics/profiles.py, inner_loops.py): each inner loop's step
response against the figures its structure implies, rate limits, thrust priority under saturation,
and the ideal profile's identity with today's airframe."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sim_vehicles.physics.airframe import Airframe
from sim_vehicles.physics.attitude_control import AttitudeThrustCmd, RatesThrustCmd
from sim_vehicles.physics.fleet import profile_airframe
from sim_vehicles.physics.inner_loops import (
    ARDU_MIX_ROLL,
    PX4_MIX_ROLL,
    ArduCopterInnerLoop,
    Px4InnerLoop,
    ardu_mix,
    ardu_throttle_boosted,
    px4_allocate,
    px4_attitude_rate_setpoint,
    px4_reference_step,
)
from sim_vehicles.physics.params import VehicleParams
from sim_vehicles.physics.profiles import (
    PROFILE_NAMES,
    ArduCopterGains,
    Px4Gains,
    advertised_hover_thrust,
    get_profile,
)
from sim_vehicles.physics.step_response import (
    SETPOINT_PERIOD_S,
    attitude_step,
    figures,
    roll_deg,
    thrust_step,
)

PX4 = get_profile("px4")
ARDU = get_profile("arducopter")


def _px4_airframe(gains: Px4Gains) -> Airframe:
    """PX4's control law alone: the profile's estimator tilt error (px4_estimator) off."""
    law = _without_estimator_error(gains)
    return Airframe(
        PX4.airframe,
        (0.0, 0.0, -10.0),
        ground_z_ned_m=None,
        inner_loop=Px4InnerLoop(law),
        angular_damping_n_m_s=PX4.angular_damping_n_m_s,
    )


# ------------------------------------------------------------------------------ ideal


def test_ideal_profile_is_todays_airframe_bit_for_bit() -> None:
    p = VehicleParams()
    assert get_profile("ideal").airframe == p and get_profile("ideal").gains is None
    a = Airframe(p, (1.0, 2.0, -3.0), 0.3)
    b = profile_airframe("ideal", p, (1.0, 2.0, -3.0), 0.3)
    assert b.inner_loop is None
    half = math.radians(8.0) / 2
    cmds = [
        AttitudeThrustCmd((math.cos(half), math.sin(half), 0.0, 0.0), 0.45),
        RatesThrustCmd((0.3, -0.2, 0.1), 0.40),
        AttitudeThrustCmd((1.0, 0.0, 0.0, 0.0), 0.39),
    ]
    for k in range(150):
        cmd = cmds[k // 50]
        a.step(cmd, 0.02, (0.1, -0.2, 0.0))
        b.step(cmd, 0.02, (0.1, -0.2, 0.0))
        assert a.state.to_vector().tolist() == b.state.to_vector().tolist()
        assert a.state.rotor_speed_rad_s.tolist() == b.state.rotor_speed_rad_s.tolist()


def test_unknown_profile_is_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match="profile: must be one of ideal, px4, arducopter"):
        get_profile("px5")
    assert PROFILE_NAMES == ("ideal", "px4", "arducopter")


# ------------------------------------------------------------------------------ px4


def test_px4_airframe_is_sih_and_advertises_pxs_hover_thrust() -> None:
    p = PX4.airframe
    assert p.mass_kg == 1.0 and p.inertia_kg_m2 == (0.025, 0.025, 0.03)
    assert p.max_thrust_n == pytest.approx(20.0)  # 4 SIH_T_MAX
    assert p.hover_thrust_norm == pytest.approx(9.81 / 20.0)  # the true hover: 0.4905
    assert advertised_hover_thrust(PX4.gains, p) == 0.5  # MPC_THR_HOVER default, as PX4 SIH


def px4_mean_lag_s(g: Px4Gains, setpoint_period_s: float) -> float:
    """The mean lag (first moment) of PX4's attitude response to a setpoint step, from its
    structure. The P attitude loop (rate_sp = P e) around any rate loop R(s) with R(0) = 1 (PX4's
    has an integrator) closes to T = P R / (s + P R), whose first moment -T'(0) is exactly 1 / P.
    Before it, the reference model (critically damped, MC_REF_W_N = w) has first moment 2 / w;
    stepped only on each new setpoint with exact ZOH over the time since the previous one, it
    holds at each arrival the value the continuous model reaches one period later: a right
    Riemann sum, T_sp / 2 less (the next Euler-Maclaurin term vanishes, as its slope at 0 is 0).
    First moments of a cascade add."""
    return 1.0 / g.roll_p_1_s + 2.0 / g.ref_w_n_rad_s - setpoint_period_s / 2.0


@pytest.mark.parametrize("roll_p", [4.0, 12.0])
def test_px4_attitude_mean_lag_follows_from_its_structure(roll_p: float) -> None:
    """See px4_mean_lag_s. The model evaluates the controllers once per physics substep h
    (zero-order hold), so it may differ by up to one substep."""
    gains = dataclasses.replace(Px4Gains(), roll_p_1_s=roll_p)
    f = attitude_step("px4", 5.0, 4.0, airframe=_px4_airframe(gains))
    expected = px4_mean_lag_s(gains, SETPOINT_PERIOD_S)
    assert abs(f.mean_lag_s - expected) <= PX4.airframe.physics_dt_s, (f, expected)
    # MC_ROLL_P = 4 is well damped; 12 overshoots (the rate loop is then not much faster)
    if roll_p == 4.0:
        assert f.overshoot_pct < 1.0, f
    else:
        assert f.overshoot_pct > 10.0, f


def test_px4_reference_model_is_critically_damped_and_exact_over_any_dt() -> None:
    """propagateReferenceModel: one step of dt equals many small steps over the same time (exact
    ZOH), and a constant setpoint is approached without overshoot (repeated eigenvalue -w)."""
    g = Px4Gains()
    half = math.radians(10.0) / 2
    qd = (math.cos(half), math.sin(half), 0.0, 0.0)
    level = (1.0, 0.0, 0.0, 0.0)
    big = px4_reference_step(g, level, (0.0, 0.0, 0.0), qd, 0.04)
    q, w = level, (0.0, 0.0, 0.0)
    for _ in range(40):
        q, w = px4_reference_step(g, q, w, qd, 0.001)
    assert max(abs(a - b) for a, b in zip(big[0], q, strict=True)) < 1e-4
    rolls = []
    q, w = level, (0.0, 0.0, 0.0)
    for k in range(1, 40):
        q, w = px4_reference_step(g, q, w, qd, 0.005)
        rolls.append(roll_deg(q))
        wt = g.ref_w_n_rad_s * 0.005 * k  # critically damped step response 1 - (1 + wt) e^-wt
        assert rolls[-1] == pytest.approx(10.0 * (1 - (1 + wt) * math.exp(-wt)), abs=0.02)
    assert max(rolls) <= 10.0


def test_px4_thrust_follows_sih_t_tau_after_the_measured_delay() -> None:
    """Thrust is linear in u and u lags its command by SIH_T_TAU (a first-order lag of 50 ms),
    after the thrust command's pure delay (Px4Gains.thrust_delay_s, measured on PX4 SIH): mean
    lag tau + d, 63 % rise at d + tau (the exact exponential is sampled per substep)."""
    f = thrust_step("px4")
    tau, d = PX4.airframe.motor_time_constant_s, Px4Gains().thrust_delay_s
    assert tau == 0.05 and d > 0.0
    h = PX4.airframe.physics_dt_s
    assert abs(f.mean_lag_s - (tau + d)) <= h / 2, f
    assert abs(f.rise_63_s - (tau + d)) <= h, f
    assert f.delay_s >= d, f  # nothing moves before the delay has passed


def test_px4_rate_setpoint_is_clamped_to_mc_rollrate_max() -> None:
    g = Px4Gains()
    half = math.radians(90.0) / 2
    sp = px4_attitude_rate_setpoint(g, (1.0, 0, 0, 0), (math.cos(half), math.sin(half), 0, 0))
    assert 2 * math.sin(half) * g.roll_p_1_s > g.roll_rate_max_rad_s  # so the clamp binds
    assert sp[0] == g.roll_rate_max_rad_s and sp[1] == 0.0
    # small errors: P times 2 sin(alpha / 2), tilt before yaw (MC_YAW_P / MC_YAW_WEIGHT)
    half = math.radians(2.0) / 2
    sp = px4_attitude_rate_setpoint(g, (1.0, 0, 0, 0), (math.cos(half), 0, math.sin(half), 0))
    assert sp[1] == pytest.approx(2 * math.sin(half) * g.pitch_p_1_s) and sp[0] == 0.0
    sp = px4_attitude_rate_setpoint(g, (1.0, 0, 0, 0), (math.cos(half), 0, 0, math.sin(half)))
    assert sp[2] == pytest.approx(2 * math.sin(half * g.yaw_weight) * g.yaw_p_1_s / g.yaw_weight)


def test_px4_large_step_flies_at_the_rate_limit() -> None:
    """With MC_ROLL_P = 12 a 60 deg step asks 12 rad/s, clamped to 220 deg/s: the vehicle rolls
    at the limit. A linear rate loop whose setpoint stays within +-L answers with at most L times
    the L1 norm of its impulse response, i.e. the total variation of its response to a step of
    L, which is measured here on the same vehicle (rates command)."""
    g = dataclasses.replace(Px4Gains(), roll_p_1_s=12.0)
    a = _px4_airframe(g)
    h = a.params.physics_dt_s
    half = math.radians(60.0) / 2
    cmd = AttitudeThrustCmd((math.cos(half), math.sin(half), 0.0, 0.0), 0.6)
    loop = a.inner_loop
    assert isinstance(loop, Px4InnerLoop)
    rates, sps = [], []
    for _ in range(round(1.0 / h)):
        a.step(cmd, h)
        rates.append(float(a.state.omega_frd_rad_s[0]))
        sps.append(loop.rate_sp[0])
    lim = g.roll_rate_max_rad_s
    assert max(sps) == lim
    # the rate loop alone, stepped to the limit from rest
    b = _px4_airframe(g)
    own = []
    for _ in range(round(1.0 / h)):
        b.step(RatesThrustCmd((lim, 0.0, 0.0), 0.6), h)
        own.append(float(b.state.omega_frd_rad_s[0]))
    total_variation = abs(own[0]) + sum(abs(b - a) for a, b in zip(own, own[1:], strict=False))
    assert 0.9 * lim < max(rates) <= total_variation, (max(rates), total_variation, lim)


def test_px4_mixer_reduces_thrust_never_raises_it_for_roll_pitch() -> None:
    """mixAirmodeDisabled: at high thrust the collective is lowered so the full roll torque fits;
    near idle it may not be raised, so the roll torque is cut instead."""
    roll = 0.4
    u = px4_allocate((roll, 0.0, 0.0), 0.95)
    realised = sum(m * v for m, v in zip(PX4_MIX_ROLL, u, strict=True)) / sum(
        m * m for m in PX4_MIX_ROLL
    )
    assert all(0.0 <= v <= 1.0 for v in u)
    assert realised == pytest.approx(roll)
    assert sum(u) / 4 < 0.95
    u = px4_allocate((roll, 0.0, 0.0), 0.05)
    realised = sum(m * v for m, v in zip(PX4_MIX_ROLL, u, strict=True)) / sum(
        m * m for m in PX4_MIX_ROLL
    )
    assert sum(u) / 4 <= 0.05 + 1e-12
    assert 0.0 < realised < roll


# ------------------------------------------------------------------------------ arducopter


def test_arducopter_attitude_mean_lag_is_its_input_time_constant() -> None:
    """The input shaper moves the target as a first-order lag of ATC_INPUT_TC (sqrt controller,
    linear below accel / P^2 = 0.43 rad), its rate ramped at ATC_ACCEL_R_MAX; the angle loop
    feeds the shaped rate forward, so T = (P + s) G / (s + P G) for the inner G(s) with
    G(0) = 1, and -T'(0) = 0: the attitude adds no mean lag of its own. So the mean lag lies in
    [tc, tc + the ramp time (step / tc) / accel_max], +- one substep."""
    g = ArduCopterGains()
    step = 5.0
    f = attitude_step("arducopter", step, 4.0)
    ramp_s = math.radians(step) / g.input_tc_s / g.accel_rp_max_rad_s2
    h = ARDU.airframe.physics_dt_s
    assert g.input_tc_s - h <= f.mean_lag_s <= g.input_tc_s + ramp_s + h, (f, ramp_s)
    assert f.overshoot_pct < 5.0, f


def test_arducopter_angle_boost_divides_by_cos_tilt() -> None:
    half = math.radians(30.0) / 2
    q = (math.cos(half), math.sin(half), 0.0, 0.0)
    assert ardu_throttle_boosted(0.4, q) == pytest.approx(0.4 / math.cos(math.radians(30.0)))
    assert ardu_throttle_boosted(0.4, (1.0, 0.0, 0.0, 0.0)) == pytest.approx(0.4)
    # and in flight: a 20 deg attitude held at a commanded 0.39 makes 0.39 / cos 20 of thrust
    a = profile_airframe("arducopter", ARDU.airframe, (0, 0, -10), ground_z_ned_m=None)
    half = math.radians(20.0) / 2
    cmd = AttitudeThrustCmd((math.cos(half), math.sin(half), 0.0, 0.0), 0.39)
    for _ in range(100):
        a.step(cmd, 0.02)
    tilt = math.radians(abs(roll_deg(tuple(float(v) for v in a.state.q_ned_frd))))  # type: ignore[arg-type]
    p = a.params
    thrust = p.thrust_factor_n_s2 * sum(float(w) ** 2 for w in a.state.rotor_speed_rad_s)
    assert thrust / p.max_thrust_n == pytest.approx(0.39 / math.cos(tilt), rel=1e-3)


def test_arducopter_mixer_moves_throttle_to_keep_roll_pitch() -> None:
    """output_armed_stabilizing: at low throttle the mixer raises the throttle (up to the
    ATC_THR_MIX_MAX way to hover) for roll; at full throttle it lowers it, keeping all the roll."""
    g = ArduCopterGains()
    hover = ARDU.airframe.hover_thrust_norm
    roll = 0.3

    def realised(u: tuple[float, ...]) -> float:
        return sum(m * v for m, v in zip(ARDU_MIX_ROLL, u, strict=True)) / sum(
            m * m for m in ARDU_MIX_ROLL
        )

    u = ardu_mix((roll, 0.0, 0.0), 0.02, hover, g)
    assert sum(u) / 4 > 0.02 and realised(u) == pytest.approx(roll)
    assert sum(u) / 4 <= 0.02 * (1 - g.thr_mix_max) + hover * g.thr_mix_max + 1e-12
    u = ardu_mix((roll, 0.0, 0.0), 1.0, hover, g)
    assert sum(u) / 4 < 1.0 and realised(u) == pytest.approx(roll)
    assert all(0.0 <= v <= 1.0 for v in u)
    # PX4 at the same low thrust keeps the thrust and cuts the roll instead
    assert sum(px4_allocate((roll * 0.5 / 0.7071, 0, 0), 0.02)) / 4 <= 0.02 + 1e-12


def test_inner_loops_hold_hover() -> None:
    """Each profile hovers level at its true hover thrust (no drift beyond 1 mm in 2 s)."""
    for name in ("px4", "arducopter"):
        prof = get_profile(name)
        a = profile_airframe(name, prof.airframe, (0, 0, -10), ground_z_ned_m=None)
        if isinstance(a.inner_loop, Px4InnerLoop):  # a perfect estimate (see the next test)
            a.inner_loop.gains = _without_estimator_error(a.inner_loop.gains)
        cmd = AttitudeThrustCmd((1.0, 0.0, 0.0, 0.0), prof.airframe.hover_thrust_norm)
        for _ in range(100):
            a.step(cmd, 0.02)
        assert max(abs(float(v)) for v in a.state.pos_ned_m - (0, 0, -10)) < 1e-3, name
        assert isinstance(a.inner_loop, Px4InnerLoop | ArduCopterInnerLoop)


def test_px4_commanded_level_leans_by_its_estimators_tilt_error() -> None:
    """PX4 holds its estimate level: with the profile's mean tilt error b (wander off) the true
    thrust leans by -b, so the vehicle accelerates by -b against SIH's linear drag c = 1 /s:
    x(t) = -b (t' - 1/c + e^(-c t') / c) with t' = t, or t - 0.3 s for the attitude loop
    turning the true attitude over (~0.3 s, docs/vehicle_profiles.md): the drift after 2 s
    lies between the two."""
    prof = get_profile("px4")
    a = profile_airframe("px4", prof.airframe, (0, 0, -10), ground_z_ned_m=None)
    assert isinstance(a.inner_loop, Px4InnerLoop)
    g = dataclasses.replace(
        a.inner_loop.gains, ekf_tilt_wander_m_s2=0.0, ekf_tilt_offset_sd_m_s2=0.0
    )
    a.inner_loop.gains = g
    cmd = AttitudeThrustCmd((1.0, 0.0, 0.0, 0.0), prof.airframe.hover_thrust_norm)
    for _ in range(100):
        a.step(cmd, 0.02)
    c = prof.airframe.linear_drag_n_s_m / prof.airframe.mass_kg

    def drift(t: float) -> float:
        return t - 1.0 / c + math.exp(-c * t) / c

    for axis, b in ((0, g.ekf_tilt_bias_n_m_s2), (1, g.ekf_tilt_bias_e_m_s2)):
        x = float(a.state.pos_ned_m[axis])
        lo, hi = sorted((-b * drift(2.0), -b * drift(1.7)))
        assert lo <= x <= hi, (axis, x, lo, hi)


def _without_estimator_error(g: Px4Gains) -> Px4Gains:
    return dataclasses.replace(
        g, ekf_tilt_bias_n_m_s2=0.0, ekf_tilt_bias_e_m_s2=0.0, ekf_tilt_wander_m_s2=0.0,
        ekf_tilt_offset_sd_m_s2=0.0,
    )  # fmt: skip


def test_figures_of_a_first_order_lag() -> None:
    """The figure extraction itself, on an exact first-order lag sampled at 1 ms."""
    tau, dt = 0.1, 0.001
    ys = [1.0 - math.exp(-(k + 1) * dt / tau) for k in range(2000)]
    f = figures(ys, 1.0, dt, [])
    assert f.mean_lag_s == pytest.approx(tau, rel=1e-3)
    assert f.rise_63_s == pytest.approx(tau, abs=dt)
    assert f.delay_s == pytest.approx(-tau * math.log(0.9), abs=dt)
    assert f.overshoot_pct == 0.0


def test_docs_step_table_is_the_tools_output() -> None:
    """docs/vehicle_profiles.md shows what tools/profile_response.py measures now."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location(
        "profile_response", root / "tools/profile_response.py"
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    doc = (root / "docs/vehicle_profiles.md").read_text(encoding="utf-8")
    block = doc.split("<!-- profile_response:steps -->\n", 1)[1].split("<!-- /profile_response")[0]
    assert block == mod.steps_table()


def test_step_many_steps_profile_vehicles_with_their_own_inner_loop() -> None:
    """step_many batches only ideal vehicles; MIN_BATCH px4 vehicles fly their PX4 loop."""
    from sim_vehicles.physics.fleet import MIN_BATCH, step_many

    half = math.radians(5.0) / 2
    cmd = AttitudeThrustCmd((math.cos(half), math.sin(half), 0.0, 0.0), 0.5)
    many = [profile_airframe("px4", PX4.airframe, (0.0, 2.0 * i, -3.0)) for i in range(MIN_BATCH)]
    one = profile_airframe("px4", PX4.airframe, (0.0, 0.0, -3.0))
    for _ in range(10):
        step_many(many, [cmd] * MIN_BATCH, 0.02, [(0.0, 0.0, 0.0)] * MIN_BATCH)
        one.step(cmd, 0.02)
    assert many[0].state.q_ned_frd.tolist() == one.state.q_ned_frd.tolist()
