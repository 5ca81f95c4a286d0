"""The pure autopilot: PX4 mode encoding, parameter table, setpoint validation, and the state
machine flying the real Airframe on simulated time (no sockets)."""

from __future__ import annotations

import math

import pytest

from sim_vehicles.autopilot.param_table import (
    ParamError,
    ParamTable,
    decode_wire_value,
    default_param_specs,
    encode_wire_value,
)
from sim_vehicles.autopilot.px4_modes import FlightMode, decode_custom_mode, encode_custom_mode
from sim_vehicles.autopilot.setpoints import (
    AttitudeSetpoint,
    SetpointRejected,
    validate_attitude_target,
)
from sim_vehicles.autopilot.state_machine import (
    RESULT_ACCEPTED,
    RESULT_DENIED,
    Autopilot,
    Kinematics,
)
from sim_vehicles.physics.airframe import Airframe
from sim_vehicles.physics.params import VehicleParams

DT = 0.02
VP = VehicleParams()


def test_px4_custom_mode_encoding() -> None:
    assert encode_custom_mode(FlightMode.OFFBOARD) == 6 << 16
    assert encode_custom_mode(FlightMode.HOLD) == (4 << 16) | (3 << 24)
    assert encode_custom_mode(FlightMode.TAKEOFF) == (4 << 16) | (2 << 24)
    assert encode_custom_mode(FlightMode.LAND) == (4 << 16) | (6 << 24)
    assert encode_custom_mode(FlightMode.POSCTL) == 3 << 16
    for mode in FlightMode:
        c = encode_custom_mode(mode)
        assert decode_custom_mode((c >> 16) & 0xFF, (c >> 24) & 0xFF) == mode
    assert decode_custom_mode(1, 0) is None  # MANUAL: not flown here
    assert decode_custom_mode(4, 4) is None  # AUTO.MISSION: no missions


def _table() -> ParamTable:
    return ParamTable(default_param_specs(1, VP.hover_thrust_norm, 47.0, 8.0, 400.0))


def test_param_table_validation_and_bytewise_ints() -> None:
    t = _table()
    assert len(t) == len(set(t.names()))
    assert all(len(n) <= 16 for n in t.names())
    spec = t.spec("COM_OBL_ACT")
    assert decode_wire_value(spec.param_type, encode_wire_value(spec, 2)) == 2
    assert t.get("SIM_HOME_LAT") == 470000000
    for bad in (math.nan, math.inf, 1e9):
        with pytest.raises(ParamError):
            t.set("COM_OF_LOSS_T", bad)
    with pytest.raises(ParamError, match="read-only"):
        t.set("MAV_SYS_ID", 2)
    with pytest.raises(ParamError, match="integer"):
        t.set("COM_OBL_ACT", 1.5)
    seen = []
    t.on_change("COM_OF_LOSS_T", seen.append)
    t.set("COM_OF_LOSS_T", 0.5)
    assert seen == [0.5] and t.get("COM_OF_LOSS_T") == 0.5


def test_setpoint_validation() -> None:
    sp = validate_attitude_target(20, 7, (0.0, 0.0, 0.0, -1.0005), (0, 0, 0), 0.5)
    assert isinstance(sp, AttitudeSetpoint)
    assert sp.q_ned_frd[0] >= 0 and math.isclose(math.fsum(x * x for x in sp.q_ned_frd), 1.0)
    rates = validate_attitude_target(20, 128, (0, 0, 0, 0), (0.1, 0, 0), 0.5)  # q unused
    assert rates.rates_frd_rad_s == (0.1, 0.0, 0.0)  # type: ignore[union-attr]
    cases = {
        (7, (1, 0, 0, 0), (0, 0, 0), math.nan): "setpoint_nonfinite",
        (7, (1.01, 0, 0, 0), (0, 0, 0), 0.5): "setpoint_quat_norm",
        (7, (1, 0, 0, 0), (0, 0, 0), 1.5): "setpoint_thrust_range",
        (7 | 64, (1, 0, 0, 0), (0, 0, 0), 0.5): "setpoint_throttle_ignored",
        (128 | 4, (1, 0, 0, 0), (0, 0, 0), 0.5): "setpoint_type_mask_contradictory",
        (7 | 16, (1, 0, 0, 0), (0, 0, 0), 0.5): "setpoint_type_mask_unsupported",
        (7 | 32, (1, 0, 0, 0), (0, 0, 0), 0.5): "setpoint_type_mask_unsupported",
    }
    for (mask, q, r, thr), kind in cases.items():
        with pytest.raises(SetpointRejected) as err:
            validate_attitude_target(0, mask, q, r, thr)
        assert err.value.kind == kind


class Sim:
    """Airframe + Autopilot on simulated time."""

    def __init__(self, in_air: bool, z0: float = -2.0) -> None:
        self.table = _table()
        self.af = Airframe(VP, (0.0, 0.0, z0 if in_air else 0.0))
        self.t = 0.0
        self.ap = Autopilot(VP, self.table, self.kin(), in_air)
        self.force = (0.0, 0.0, 0.0)

    def kin(self) -> Kinematics:
        s = self.af.state
        return Kinematics(
            tuple(map(float, s.pos_ned_m)),  # type: ignore[arg-type]
            tuple(map(float, s.vel_ned_m_s)),  # type: ignore[arg-type]
            tuple(map(float, s.q_ned_frd)),  # type: ignore[arg-type]
            self.af.on_ground,
        )

    def run(self, seconds: float, setpoint: AttitudeSetpoint | None = None) -> None:
        for _ in range(round(seconds / DT)):
            if setpoint is not None:
                self.ap.submit_setpoint(setpoint, self.t)
            self.af.step(self.ap.update(self.t, DT, self.kin()), DT, self.force)
            self.t += DT

    @property
    def z(self) -> float:
        return float(self.af.state.pos_ned_m[2])


def test_takeoff_hold_land_disarm() -> None:
    sim = Sim(in_air=False)
    assert sim.ap.request_takeoff(None, sim.t, sim.kin()).result == RESULT_DENIED  # disarmed
    assert sim.ap.request_arm(True, False, sim.t, sim.kin()).result == RESULT_ACCEPTED
    assert sim.ap.request_takeoff(-3.0, sim.t, sim.kin()).result == RESULT_ACCEPTED
    sim.run(8.0)
    assert sim.ap.mode == FlightMode.HOLD and abs(sim.z + 3.0) < 0.1
    assert sim.ap.request_arm(False, False, sim.t, sim.kin()).result == RESULT_DENIED  # in air
    assert sim.ap.request_mode(FlightMode.LAND, sim.t, sim.kin()).result == RESULT_ACCEPTED
    sim.run(9.0)
    assert sim.af.on_ground and not sim.ap.armed  # COM_DISARM_LAND = 2 s


def test_hold_rejects_push_and_recovers() -> None:
    sim = Sim(in_air=True)
    sim.force = (0.0, 2.0, 0.0)  # push east 2 N (SIM_DIST_FY)
    sim.run(1.0)
    y_pushed = float(sim.af.state.pos_ned_m[1])
    assert y_pushed > 0.02
    sim.run(8.0)
    assert abs(float(sim.af.state.pos_ned_m[1])) < 0.05  # integral action brings it back
    assert abs(sim.z + 2.0) < 0.05


@pytest.mark.parametrize(
    ("action", "mode", "armed"),
    [(0, FlightMode.HOLD, True), (1, FlightMode.LAND, True), (2, FlightMode.HOLD, False)],
)
def test_offboard_loss_actions(action: int, mode: FlightMode, armed: bool) -> None:
    sim = Sim(in_air=True)
    sim.table.set("COM_OBL_ACT", action)
    hover = AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), VP.hover_thrust_norm, 0)
    assert sim.ap.request_mode(FlightMode.OFFBOARD, sim.t, sim.kin()).result == RESULT_DENIED
    sim.run(0.2, hover)
    assert sim.ap.request_mode(FlightMode.OFFBOARD, sim.t, sim.kin()).result == RESULT_ACCEPTED
    sim.run(1.0, hover)
    assert sim.ap.mode == FlightMode.OFFBOARD
    sim.run(1.1)  # stream stops
    assert sim.ap.mode == mode and sim.ap.armed == armed
    ((t_fs, t_sp),) = sim.ap.failsafe_events
    assert 1.0 < t_fs - t_sp <= 1.0 + DT + 1e-9


def test_thrust_semantics() -> None:
    # PX4 normalized with MPC_THR_HOVER rescaling: hover param doubled -> same raw thrust halves
    sim = Sim(in_air=True)
    hold = AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), VP.hover_thrust_norm, 0)
    sim.run(0.1, hold)
    sim.ap.request_mode(FlightMode.OFFBOARD, sim.t, sim.kin())
    sim.run(1.0, hold)
    assert abs(sim.z + 2.0) < 0.05  # raw hover thrust holds altitude
    sim.table.set("MPC_THR_HOVER", 2 * VP.hover_thrust_norm)
    sim.run(0.5, AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), 2 * VP.hover_thrust_norm, 0))
    assert abs(float(sim.af.state.vel_ned_m_s[2])) < 0.05  # rescaled: still hover
    # ArduPilot climb-rate semantics: 0.5 holds altitude, 0.7 climbs
    sim.table.set("SIM_THR_SEMANTIC", 1)
    sim.run(2.0, AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), 0.5, 0))
    assert abs(float(sim.af.state.vel_ned_m_s[2])) < 0.05
    sim.run(2.0, AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), 0.7, 0))
    assert float(sim.af.state.vel_ned_m_s[2]) == pytest.approx(-1.0, abs=0.1)  # 0.4 * 2.5 m/s up
