"""SIL: a real ``sim-vehicles --profile px4`` process answers a SET_ATTITUDE_TARGET roll step
with PX4's attitude lag, measured from its own ATTITUDE stream; it advertises PX4's values
(MPC_THR_HOVER 0.5, MC_ROLL_P 4) and takes MC_ROLL_P live, as PX4 does.

Lockstep, so that the step is applied at a known vehicle step and every ATTITUDE sample is the
state after one 20 ms step: the setpoint stamped with step k's time_boot_ms acts over
[k, k + 1], and the ATTITUDE stamped (k + 1) * 20 ms is its result. Run inside ``unshare -n``
(BRIEF: tests that open sockets)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest

from sim_vehicles.physics.profiles import Px4Gains, get_profile
from sim_vehicles.physics.step_response import figures

pytestmark = pytest.mark.timeout(120)

OFFBOARD = 6
MASK_ATTITUDE_THRUST = 0b0000_0111
STEP_MS = 20
STEP_DEG = 5.0
PX4 = get_profile("px4")
PX4_GAINS = Px4Gains()
# PX4 applies SET_ATTITUDE_TARGET thrust as the normalised collective: this is the SIH hover.
HOVER = PX4.airframe.hover_thrust_norm


class Lockstep:
    """The agent's side of lockstep: answer each LOCAL_POSITION_NED with a setpoint."""

    def __init__(self, c: Any) -> None:
        self.c = c
        m = c.recv("LOCAL_POSITION_NED", 5.0)
        assert m is not None, "no LOCAL_POSITION_NED"
        self.t_ms = m.time_boot_ms

    def step(self, q: tuple[float, float, float, float], thrust: float) -> Any:
        """Answer step t_ms with (q, thrust); returns the ATTITUDE of the next step."""
        self.c.mav.set_attitude_target_send(
            self.t_ms, 1, 1, MASK_ATTITUDE_THRUST, q, 0.0, 0.0, 0.0, thrust
        )
        self.t_ms += STEP_MS
        att = self.c.recv("ATTITUDE", 3.0, time_boot_ms=self.t_ms)
        assert att is not None, f"no ATTITUDE for {self.t_ms} ms"
        return att


def _roll_step(ls: Lockstep, window_s: float) -> tuple[float, list[float]]:
    """Level for 2 s (settled: > 8 time constants), then a roll step; roll samples [deg]."""
    level = (1.0, 0.0, 0.0, 0.0)
    for _ in range(100):
        att = ls.step(level, HOVER)
    roll0 = math.degrees(att.roll)
    half = math.radians(STEP_DEG) / 2
    q = (math.cos(half), math.sin(half), 0.0, 0.0)
    thrust = HOVER / math.cos(math.radians(STEP_DEG))
    ys = []
    for _ in range(round(window_s * 1000 / STEP_MS)):
        ys.append(math.degrees(ls.step(q, thrust).roll) - roll0)
    return STEP_DEG - roll0, ys


def test_px4_profile_vehicle_lags_as_px4(ports: Any, mh: Any) -> None:
    args = [
        "--profile", "px4", "--in-air", "--lockstep", "--lockstep-timeout", "5",
        *ports.cli_args(), "--duration", "100",
    ]  # fmt: skip
    with mh.run_subprocess(args), mh.client(ports.api_port_base) as c:
        c.wait_heartbeat()  # the vehicle's address, for our requests
        assert c.get_param(1, "MPC_THR_HOVER").param_value == pytest.approx(0.5)
        assert c.get_param(1, "MC_ROLL_P").param_value == pytest.approx(4.0)
        ls = Lockstep(c)
        for _ in range(10):  # PX4: a setpoint stream first, then OFFBOARD
            ls.step((1.0, 0.0, 0.0, 0.0), HOVER)
        ack = c.set_mode_px4(1, OFFBOARD)
        assert ack is not None and ack.result == 0, ack
        # PX4's control law: the profile's estimator wander held still (a constant tilt error of
        # the estimate does not change how the estimate follows the setpoint)
        c.mav.param_set_send(1, 1, b"SIM_EKF_TILT_SD", 0.0, 9)
        echo = c.recv("PARAM_VALUE", 3.0, param_id="SIM_EKF_TILT_SD")
        assert echo is not None and echo.param_value == 0.0
        for roll_p in (4.0, 12.0):
            if roll_p != 4.0:
                c.mav.param_set_send(1, 1, b"MC_ROLL_P", roll_p, 9)
                echo = c.recv("PARAM_VALUE", 3.0, param_id="MC_ROLL_P")
                assert echo is not None and echo.param_value == pytest.approx(roll_p)
            y_ref, ys = _roll_step(ls, 3.0)
            f = figures(ys, y_ref, STEP_MS / 1000.0, [])
            # Bound from the profile's structure (test_physics_profiles.px4_mean_lag_s): 1 /
            # MC_ROLL_P + 2 / MC_REF_W_N - T_sp / 2 with one setpoint per 20 ms step, to within
            # one physics substep of the model's zero-order hold. Sampling at 20 ms adds nothing
            # to first order: the trapezoid's error is dt^2 / 12 times the response's initial
            # slope, which is 0.
            gains = dataclasses.replace(PX4_GAINS, roll_p_1_s=roll_p)
            expected = 1.0 / roll_p + 2.0 / gains.ref_w_n_rad_s - STEP_MS / 1000.0 / 2.0
            assert abs(f.mean_lag_s - expected) <= PX4.airframe.physics_dt_s, (roll_p, f)
