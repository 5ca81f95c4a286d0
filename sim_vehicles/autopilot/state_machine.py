"""Flight modes, arming, PX4-style offboard state machine and offboard-loss failsafe.

Pure: no sockets, no clock; every call takes the vehicle time ``t_s`` [s] (simulated in
lockstep, wall-locked in real time). Produces the inner-loop command for the Airframe.
Results use MAV_RESULT numbers (0 accepted, 1 temporarily rejected, 2 denied, 4 failed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_vehicles.autopilot.param_table import (
    OBL_ACT_DISARM,
    OBL_ACT_LAND,
    THR_ARDU_CLIMB_RATE,
    ParamTable,
)
from sim_vehicles.autopilot.position_control import PositionController
from sim_vehicles.autopilot.px4_modes import FlightMode
from sim_vehicles.autopilot.rotations import Quat, Vec3, body_z_in_ned, quat_to_euler_rad
from sim_vehicles.autopilot.setpoints import (
    ATTITUDE_IGNORE,
    RATES_IGNORE,
    AttitudeSetpoint,
    RatesSetpoint,
    Setpoint,
)
from sim_vehicles.physics.attitude_control import AttitudeThrustCmd, RatesThrustCmd
from sim_vehicles.physics.params import VehicleParams

RESULT_ACCEPTED = 0
RESULT_TEMPORARILY_REJECTED = 1
RESULT_DENIED = 2
RESULT_FAILED = 4

LANDED_ON_GROUND = 1  # MAV_LANDED_STATE_*
LANDED_IN_AIR = 2
LANDED_TAKEOFF = 3
LANDED_LANDING = 4

OFFBOARD_STREAM_WINDOW_S = 0.5
"""Offboard is entered only if a valid setpoint arrived within this window (as PX4)."""
ARDU_CLIMB_UP_M_S = 2.5  # ArduCopter PILOT_SPEED_UP default
ARDU_CLIMB_DOWN_M_S = 1.5  # ArduCopter PILOT_SPEED_DN default (0 -> PILOT_SPEED_UP)
TAKEOFF_DONE_M = 0.1

Command = AttitudeThrustCmd | RatesThrustCmd


@dataclass(frozen=True)
class Kinematics:
    """What the autopilot's estimator knows (perfect state in this SITL), local NED frame."""

    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    q_ned_frd: Quat
    on_ground: bool


@dataclass(frozen=True)
class Outcome:
    """Result of a request: MAV_RESULT number and a sentence for STATUSTEXT ('' if none)."""

    result: int
    text: str = ""


class Autopilot:
    """State machine of one vehicle. Read ``armed``, ``mode``; drain ``messages`` (severity,
    text) after each call to forward them as STATUSTEXT."""

    def __init__(
        self,
        vparams: VehicleParams,
        table: ParamTable,
        state: Kinematics,
        in_air: bool,
        *,
        thrust_rescale: bool = True,
    ) -> None:
        """``thrust_rescale``: offboard thrust is scaled by true hover / MPC_THR_HOVER (the ideal
        vehicle); False applies it as the normalised collective, as PX4 and ArduCopter do."""
        self._thrust_rescale = thrust_rescale
        self._vp = vparams
        self._table = table
        self._pc = PositionController(vparams.mass_kg, vparams.g_m_s2, vparams.max_thrust_n)
        self.armed = in_air
        self.mode = FlightMode.HOLD
        self.messages: list[tuple[int, str]] = []
        self.last_setpoint: Setpoint | None = None
        self.last_setpoint_t_s = -math.inf
        self.last_cmd: Command = AttitudeThrustCmd(state.q_ned_frd, 0.0)
        self.failsafe_count = 0
        self.failsafe_events: list[tuple[float, float]] = []
        """(vehicle time of the failsafe, time of the last setpoint) [s], one per failsafe."""
        self._landed_since_s: float | None = None
        self._hold_pos_ned_m: Vec3 = state.pos_ned_m
        self._hold_yaw_rad = quat_to_euler_rad(state.q_ned_frd)[2]
        self._takeoff_z_ned_m = state.pos_ned_m[2]
        self._takeoff_z_sp_ned_m = state.pos_ned_m[2]

    # ------------------------------------------------------------------ inputs
    def submit_setpoint(self, sp: Setpoint, t_s: float) -> None:
        """Record a validated offboard setpoint received at vehicle time ``t_s``."""
        self.last_setpoint = sp
        self.last_setpoint_t_s = t_s

    def stream_active(self, t_s: float) -> bool:
        """True if a valid setpoint arrived within the offboard entry window."""
        return t_s - self.last_setpoint_t_s <= OFFBOARD_STREAM_WINDOW_S

    def request_arm(self, arm: bool, force: bool, t_s: float, state: Kinematics) -> Outcome:
        """MAV_CMD_COMPONENT_ARM_DISARM."""
        if arm:
            if self.armed:
                return Outcome(RESULT_ACCEPTED)
            if self.mode == FlightMode.OFFBOARD and not self.stream_active(t_s) and not force:
                return Outcome(RESULT_DENIED, "Arming denied: no offboard setpoint stream")
            if self.mode == FlightMode.LAND and not force:
                return Outcome(RESULT_DENIED, "Arming denied: in LAND mode")
            self.armed = True
            self._landed_since_s = None
            self._pc.reset()
            self._capture_hold(state)
            self.messages.append((6, "Armed"))
            return Outcome(RESULT_ACCEPTED)
        if not self.armed:
            return Outcome(RESULT_ACCEPTED)
        if not state.on_ground and not force:
            return Outcome(RESULT_DENIED, "Disarming denied: not landed (use force 21196)")
        self._disarm("Disarmed")
        return Outcome(RESULT_ACCEPTED)

    def request_mode(self, mode: FlightMode, t_s: float, state: Kinematics) -> Outcome:
        """MAV_CMD_DO_SET_MODE / SET_MODE to a mode this vehicle flies."""
        if mode == self.mode:
            return Outcome(RESULT_ACCEPTED)
        if mode == FlightMode.OFFBOARD and not self.stream_active(t_s):
            return Outcome(RESULT_DENIED, "Offboard denied: stream setpoints first (>= 2 Hz)")
        if mode == FlightMode.TAKEOFF:
            return self.request_takeoff(None, t_s, state)
        self._enter(mode, state)
        return Outcome(RESULT_ACCEPTED)

    def request_takeoff(self, z_sp_ned_m: float | None, t_s: float, state: Kinematics) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF to local NED z ``z_sp_ned_m`` (None: MIS_TAKEOFF_ALT above here)."""
        if not self.armed:
            return Outcome(RESULT_DENIED, "Takeoff denied: arm first")
        if z_sp_ned_m is None:
            z_sp_ned_m = state.pos_ned_m[2] - self._table.get("MIS_TAKEOFF_ALT")
        if z_sp_ned_m > state.pos_ned_m[2] - TAKEOFF_DONE_M:
            return Outcome(RESULT_DENIED, "Takeoff denied: target not above the vehicle")
        self._enter(FlightMode.TAKEOFF, state)
        self._takeoff_z_sp_ned_m = z_sp_ned_m
        self._takeoff_z_ned_m = state.pos_ned_m[2]
        return Outcome(RESULT_ACCEPTED)

    # ------------------------------------------------------------------ outputs
    def command_target(self) -> tuple[Quat, Vec3, float, int]:
        """What the inner loop is commanded (ATTITUDE_TARGET): q_ned_frd, body rates [rad/s],
        normalized thrust and the type mask saying which of attitude / rates is meant."""
        cmd = self.last_cmd
        if isinstance(cmd, AttitudeThrustCmd):
            return cmd.q_ned_frd, (0.0, 0.0, 0.0), cmd.thrust_norm, RATES_IGNORE
        return (1.0, 0.0, 0.0, 0.0), cmd.rates_frd_rad_s, cmd.thrust_norm, ATTITUDE_IGNORE

    def landed_state(self, state: Kinematics) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if state.on_ground or not self.armed:
            return LANDED_ON_GROUND if state.on_ground else LANDED_IN_AIR
        if self.mode == FlightMode.TAKEOFF:
            return LANDED_TAKEOFF
        if self.mode == FlightMode.LAND:
            return LANDED_LANDING
        return LANDED_IN_AIR

    def update(self, t_s: float, dt_s: float, state: Kinematics) -> Command:
        """Run one control step at vehicle time ``t_s``; returns the inner-loop command."""
        if self.mode == FlightMode.OFFBOARD:
            lost_s = t_s - self.last_setpoint_t_s
            if lost_s > self._table.get("COM_OF_LOSS_T"):
                self._offboard_failsafe(lost_s, state)
        if not self.armed:
            cmd: Command = AttitudeThrustCmd(self._level(state.q_ned_frd), 0.0)
        elif self.mode == FlightMode.OFFBOARD and self.last_setpoint is not None:
            cmd = self._offboard_command(self.last_setpoint, dt_s, state)
        else:
            cmd = self._internal_command(t_s, dt_s, state)
        self.last_cmd = cmd
        return cmd

    # ------------------------------------------------------------------ internals
    def _enter(self, mode: FlightMode, state: Kinematics) -> None:
        if mode != FlightMode.OFFBOARD and self.mode == FlightMode.OFFBOARD:
            self._pc.reset()
        self._capture_hold(state)
        self.mode = mode
        self._landed_since_s = None

    def _capture_hold(self, state: Kinematics) -> None:
        self._hold_pos_ned_m = state.pos_ned_m
        self._hold_yaw_rad = quat_to_euler_rad(state.q_ned_frd)[2]

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.messages.append((6, text))

    def _offboard_failsafe(self, lost_s: float, state: Kinematics) -> None:
        self.failsafe_count += 1
        self.failsafe_events.append((self.last_setpoint_t_s + lost_s, self.last_setpoint_t_s))
        action = int(self._table.get("COM_OBL_ACT"))
        if action == OBL_ACT_LAND:
            self._enter(FlightMode.LAND, state)
            what = "landing"
        elif action == OBL_ACT_DISARM:
            self._enter(FlightMode.HOLD, state)
            if self.armed:
                self._disarm("Disarmed by offboard-loss failsafe")
            what = "disarming"
        else:
            self._enter(FlightMode.HOLD, state)
            what = "holding position"
        self.messages.append((2, f"Failsafe: offboard setpoints lost {lost_s:.2f} s, {what}"))

    def _thrust_norm(self, raw: float, q_ned_frd: Quat, dt_s: float, state: Kinematics) -> float:
        """Convert the setpoint's raw thrust to the airframe's normalized thrust."""
        if int(self._table.get("SIM_THR_SEMANTIC")) == THR_ARDU_CLIMB_RATE:
            up = (raw - 0.5) * 2.0
            climb_m_s = up * (ARDU_CLIMB_UP_M_S if up > 0 else ARDU_CLIMB_DOWN_M_S)
            vel_sp = (0.0, 0.0, -climb_m_s)
            f = self._pc.thrust_vector_n(vel_sp, state.vel_ned_m_s, dt_s, use_xy=False)
            cos_tilt = max(0.2, body_z_in_ned(q_ned_frd)[2])
            return min(1.0, -f[2] / cos_tilt / self._vp.max_thrust_n)
        if not self._thrust_rescale:
            return min(1.0, max(0.0, raw))
        scale = self._vp.hover_thrust_norm / self._table.get("MPC_THR_HOVER")
        return min(1.0, max(0.0, raw * scale))

    def _offboard_command(self, sp: Setpoint, dt_s: float, state: Kinematics) -> Command:
        if isinstance(sp, AttitudeSetpoint):
            return AttitudeThrustCmd(
                sp.q_ned_frd, self._thrust_norm(sp.thrust, sp.q_ned_frd, dt_s, state)
            )
        assert isinstance(sp, RatesSetpoint)
        thrust = self._thrust_norm(sp.thrust, state.q_ned_frd, dt_s, state)
        return RatesThrustCmd(sp.rates_frd_rad_s, thrust)

    def _internal_command(self, t_s: float, dt_s: float, state: Kinematics) -> Command:
        hold = self._hold_pos_ned_m
        if self.mode == FlightMode.LAND:
            if state.on_ground:
                return self._landed_idle(t_s, state, auto_disarm=True)
            v = self._pc.velocity_setpoint((hold[0], hold[1], state.pos_ned_m[2]), state.pos_ned_m)
            v_sp = (v[0], v[1], self._table.get("MPC_LAND_SPEED"))
            f = self._pc.thrust_vector_n(v_sp, state.vel_ned_m_s, dt_s)
            q, thr = self._pc.attitude_thrust(f, self._hold_yaw_rad)
            return AttitudeThrustCmd(q, thr)
        if self.mode == FlightMode.TAKEOFF:
            target = (hold[0], hold[1], self._takeoff_z_sp_ned_m)  # climb rate limited by PC
            if abs(state.pos_ned_m[2] - self._takeoff_z_sp_ned_m) < TAKEOFF_DONE_M:
                self._enter(FlightMode.HOLD, state)
                self._hold_pos_ned_m = (hold[0], hold[1], self._takeoff_z_sp_ned_m)
                self.messages.append((6, "Takeoff complete, holding"))
                target = self._hold_pos_ned_m
            q, thr = self._pc.position_step(
                target, state.pos_ned_m, state.vel_ned_m_s, self._hold_yaw_rad, dt_s
            )
            return AttitudeThrustCmd(q, thr)
        # HOLD, POSCTL, failsafe hold
        if state.on_ground and hold[2] > -TAKEOFF_DONE_M:
            return self._landed_idle(t_s, state, auto_disarm=False)
        q, thr = self._pc.position_step(
            hold, state.pos_ned_m, state.vel_ned_m_s, self._hold_yaw_rad, dt_s
        )
        return AttitudeThrustCmd(q, thr)

    def _landed_idle(self, t_s: float, state: Kinematics, auto_disarm: bool) -> Command:
        self._pc.reset()
        if auto_disarm:
            if self._landed_since_s is None:
                self._landed_since_s = t_s
            delay = self._table.get("COM_DISARM_LAND")
            if delay >= 0.0 and t_s - self._landed_since_s >= delay:
                self._disarm("Landed, disarmed")
        return AttitudeThrustCmd(self._level(state.q_ned_frd), 0.0)

    def _level(self, q_ned_frd: Quat) -> Quat:
        yaw = quat_to_euler_rad(q_ned_frd)[2]
        return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
