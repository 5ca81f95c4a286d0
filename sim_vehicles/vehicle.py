"""One simulated vehicle: Airframe + Autopilot + two MAVLink links + clock (real time or
lockstep). Driven by the runner: ``on_readable`` when a socket has data, ``advance`` for one
control step (real time), ``poll`` for wall-clock duties (heartbeats, lockstep waits)."""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_common import signing
from mavlink_common.geo import GeoPoint, offset
from sim_vehicles.autopilot.param_table import PX4_LIVE_PARAMS, vehicle_param_table
from sim_vehicles.autopilot.px4_modes import encode_mode
from sim_vehicles.autopilot.setpoints import SetpointRejected, validate_attitude_target
from sim_vehicles.autopilot.state_machine import Autopilot, Kinematics
from sim_vehicles.mavlink import commands, params_protocol, telemetry
from sim_vehicles.mavlink.endpoint import Counters, MavLink, TlogWriter
from sim_vehicles.physics.attitude_control import Command
from sim_vehicles.physics.disturbance import Disturbance, force_at
from sim_vehicles.physics.fleet import profile_airframe
from sim_vehicles.physics.params import VehicleParams
from sim_vehicles.physics.profiles import advertised_hover_thrust, get_profile
from sim_vehicles.vehicle_config import MAV_AUTOPILOT_ARDUPILOTMEGA, VehicleConfig

log = logging.getLogger("sim_vehicles")

LOCKSTEP_RESEND_S = 0.1
STATUSTEXT_MIN_INTERVAL_S = 1.0
RATE_PARAMS = ("SIM_RATE_LPOS", "SIM_RATE_ATT", "SIM_RATE_GPOS", "SIM_RATE_GCS")  # stream rates


class SimVehicle:
    """See module docstring. Vehicle time ``t_s = k * step_s``."""

    def __init__(
        self, cfg: VehicleConfig, wall_now_s: float, vparams: VehicleParams | None = None
    ) -> None:
        self.cfg = cfg
        prof = get_profile(cfg.profile)
        self.vp = vparams or cfg.params or prof.airframe
        n, e, d = cfg.start_world_ned_m if cfg.in_air else (*cfg.start_world_ned_m[:2], 0.0)
        if cfg.common_origin:
            self.origin = cfg.world_ref
            start = (n, e, d)
        else:  # own origin: on the ground below the start point, like an EKF origin
            self.origin = offset(cfg.world_ref, n, e, 0.0)
            start = (0.0, 0.0, d)
        self.home_ned_m = (start[0], start[1], 0.0)
        self.airframe = profile_airframe(
            cfg.profile, self.vp, start, cfg.yaw_rad, seed_pos_ned_m=cfg.start_world_ned_m
        )
        self.counters = Counters(name=f"vehicle {cfg.sysid}")
        hover = advertised_hover_thrust(prof.gains, self.vp)
        self.table = vehicle_param_table(cfg.sysid, hover, self.origin, prof.gains, cfg.step_s)
        for name in PX4_LIVE_PARAMS:
            if name in self.table:
                self.table.on_change(name, functools.partial(self._set_gain, name))
        self.table.set("SIM_LOCKSTEP", 1 if cfg.lockstep else 0, internal=True)
        self.table.on_change("MPC_THR_HOVER", lambda v: self._alias("MOT_THST_HOVER", v))
        self.table.on_change("MOT_THST_HOVER", lambda v: self._alias("MPC_THR_HOVER", v))
        for name in ("SIM_HOME_LAT", "SIM_HOME_LON", "SIM_HOME_ALT"):
            self.table.on_change(name, lambda _v: self._origin_from_params())
        for name in RATE_PARAMS:
            self.table.on_change(name, lambda _v: self._rates_from_params())
        self.kin = self._kinematics()
        self.autopilot = Autopilot(self.vp, self.table, self.kin, cfg.in_air,
                                   thrust_rescale=prof.gains is None)  # fmt: skip
        self.disturbances: list[Disturbance] = list(cfg.disturbances)
        self.dist_until_s = math.inf
        if cfg.tlog_dir is not None:
            os.makedirs(cfg.tlog_dir, exist_ok=True)
        self.tlog = tlog = None if cfg.tlog_dir is None else TlogWriter(
            os.path.join(cfg.tlog_dir, f"vehicle_{cfg.sysid}.tlog"))  # fmt: skip
        key = cfg.signing_key
        self.api = MavLink(
            "api", cfg.sysid, cfg.compid, cfg.api_local, cfg.api_remote, self.counters, tlog,
            signing_key=key, link_id=0, url=cfg.api_url,
        )  # fmt: skip
        try:
            self.gcs = MavLink(
                "gcs", cfg.sysid, cfg.compid, cfg.gcs_local, cfg.gcs_remote, self.counters, tlog,
                signing_key=key, link_id=1,
            )  # fmt: skip
        except OSError:
            self.api.close()
            raise
        self.links = (self.api, self.gcs)
        self.schedules: dict[str, telemetry.StreamSchedule] = {}
        self._rates_from_params()
        self.k = 0
        self.load_permille = 0
        self.lockstep_started, self.lockstep_misses = False, 0
        self._wait_since_wall_s = wall_now_s
        self._last_resend_wall_s = wall_now_s
        self._last_paused_streams_wall_s = -math.inf
        self._next_heartbeat_wall_s = wall_now_s
        self.heartbeat_interval_s = 1.0
        self._statustext_last: dict[str, float] = {}
        self._statustext_id = 0
        self.wall_now_s = wall_now_s
        self.gcs_heartbeats = 0
        self.ardupilot_hold_number = 5  # LOITER until a BRAKE is asked for (px4_modes.py)
        self._publish_step()

    # ------------------------------------------------------------------ helpers
    @property
    def sysid(self) -> int:
        return self.cfg.sysid

    @property
    def t_s(self) -> float:
        """Vehicle time [s]."""
        return self.k * self.cfg.step_s

    @property
    def step_s(self) -> float:
        return self.cfg.step_s

    @property
    def time_boot_ms(self) -> int:
        """The reported clock: vehicle time plus the boot age (VehicleConfig.boot_age_s)."""
        return round((self.k * self.cfg.step_s + self.cfg.boot_age_s) * 1000.0)

    def _alias(self, name: str, value: float) -> None:
        if self.table.get(name) != value:
            self.table.set(name, value)
            params_protocol.broadcast_param(self, name)

    def _set_gain(self, name: str, value: float) -> None:
        """A live PX4 inner-loop parameter (PARAM_SET) into the running controller."""
        loop = self.airframe.inner_loop
        assert loop is not None
        field, per_unit, _, _ = PX4_LIVE_PARAMS[name]
        loop.gains = dataclasses.replace(loop.gains, **{field: value * per_unit})  # type: ignore[arg-type]

    def _origin_from_params(self) -> None:
        t = self.table
        self.origin = GeoPoint(
            t.get("SIM_HOME_LAT") * 1e-7, t.get("SIM_HOME_LON") * 1e-7, t.get("SIM_HOME_ALT")
        )
        for link in self.links:
            self.send_stream(link, telemetry.MSG_GPS_GLOBAL_ORIGIN)
            self.send_stream(link, telemetry.MSG_HOME_POSITION)

    def _rates_from_params(self) -> None:
        t = self.table
        rates = [t.get(n) for n in RATE_PARAMS]
        self.schedules = {
            "api": telemetry.StreamSchedule(telemetry.default_rates_hz(True, *rates)),
            "gcs": telemetry.StreamSchedule(telemetry.default_rates_hz(False, *rates)),
        }

    def _kinematics(self) -> Kinematics:
        s = self.airframe.state
        q = s.q_ned_frd
        q4 = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
        estimate = getattr(self.airframe.inner_loop, "estimate", None)
        if estimate is not None:  # the px4 profile reports its estimate, as PX4 (px4_estimator)
            q4 = estimate(q4)
        n, e, d, vn, ve, vd = self.airframe.reported_pos_vel_ned  # EKF2's position (px4)
        return Kinematics((n, e, d), (vn, ve, vd), q4, self.airframe.on_ground)

    @property
    def ardupilot(self) -> bool:
        """Reports MAV_AUTOPILOT_ARDUPILOTMEGA: ArduCopter mode numbers on the wire."""
        return self.cfg.autopilot_type == MAV_AUTOPILOT_ARDUPILOTMEGA

    def snapshot(self) -> telemetry.Snapshot:
        """Telemetry view of the current step."""
        s = self.airframe.state
        w = s.omega_frd_rad_s
        tq, tr, thrust, mask = self.autopilot.command_target()
        return telemetry.Snapshot(
            self.time_boot_ms,
            self.kin.pos_ned_m,
            self.kin.vel_ned_m_s,
            self.kin.q_ned_frd,
            (float(w[0]), float(w[1]), float(w[2])),
            self.autopilot.armed,
            encode_mode(self.autopilot.mode, self.ardupilot, self.ardupilot_hold_number),
            self.autopilot.landed_state(self.kin),
            self.origin,
            self.home_ned_m,
            tq,
            tr,
            thrust,
            mask,
            self.load_permille,
        )

    # ------------------------------------------------------------------ output
    def send_stream(
        self, link: MavLink, msg_id: int, snap: telemetry.Snapshot | None = None
    ) -> None:
        link.send(telemetry.BUILDERS[msg_id](snap or self.snapshot()))

    def send_heartbeat(self, link: MavLink) -> None:
        link.send(telemetry.heartbeat(self.snapshot(), self.cfg.autopilot_type))

    def statustext(
        self, severity: int, text: str, link: MavLink | None = None, kind: str = ""
    ) -> None:
        """STATUSTEXT (chunked past 50 chars) on ``link`` or both; at most 1/s per ``kind``."""
        if kind:
            last = self._statustext_last.get(kind, -math.inf)
            if self.wall_now_s - last < STATUSTEXT_MIN_INTERVAL_S:
                return
            self._statustext_last[kind] = self.wall_now_s
        raw = text.encode("ascii", "replace")
        chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)] or [b""]
        self._statustext_id = self._statustext_id % 65535 + 1
        sid = self._statustext_id if len(chunks) > 1 else 0
        for link_ in (link,) if link is not None else self.links:
            for seq, chunk in enumerate(chunks):
                link_.send(mavlink.MAVLink_statustext_message(severity, chunk, sid, seq))

    def reject(self, link: MavLink, kind: str, text: str, severity: int = 4) -> None:
        """Count a bad input, log it once, and tell the sender (rate-limited STATUSTEXT)."""
        self.counters.bump(kind, text)
        self.statustext(severity, text, link, kind=kind)

    def flush_autopilot_messages(self) -> None:
        for sev, text in self.autopilot.messages:
            log.info("vehicle %d: %s", self.sysid, text)
            self.statustext(sev, text)
        self.autopilot.messages.clear()

    def _publish_step(self) -> None:
        """Telemetry of the current step; in lockstep LOCAL_POSITION_NED goes on the API link
        every step (it is the state the agent must answer)."""
        snap, t, lpos = self.snapshot(), self.t_s, telemetry.MSG_LOCAL_POSITION_NED
        for link in self.links:
            for msg_id in self.schedules[link.name].due(t):
                if not (self.cfg.lockstep and link is self.api and msg_id == lpos):
                    self.send_stream(link, msg_id, snap)
        if self.cfg.lockstep:
            self.send_stream(self.api, telemetry.MSG_LOCAL_POSITION_NED, snap)
        if self.tlog is not None and self.k % 50 == 0:
            self.tlog.flush()

    # ------------------------------------------------------------------ stepping
    def advance(self) -> None:
        """One control step: autopilot -> airframe -> k += 1 -> telemetry (the runner may step
        many airframes at once between ``step_inputs`` and ``step_done``: fleet.step_many)."""
        self.airframe.step(*self.step_inputs())
        self.step_done()

    def step_inputs(self) -> tuple[Command, float, tuple[float, float, float]]:
        dt = self.cfg.step_s
        cmd = self.autopilot.update(self.t_s, dt, self.kin)
        self.flush_autopilot_messages()
        if self.t_s >= self.dist_until_s:
            for name in ("SIM_DIST_FX", "SIM_DIST_FY", "SIM_DIST_FZ"):
                self.table.set(name, 0.0)
                params_protocol.broadcast_param(self, name)
            self.dist_until_s = math.inf
        fx, fy, fz = (self.table.get(n) for n in ("SIM_DIST_FX", "SIM_DIST_FY", "SIM_DIST_FZ"))
        f = (fx, fy, fz)
        if self.disturbances:  # at the step's start time, held over the step (as scenario.py)
            t_s = self.airframe.t_s + self.cfg.boot_age_s  # on the reported clock
            fs = force_at(self.disturbances, t_s - self.cfg.mission_start_s)
            f = (f[0] + float(fs[0]), f[1] + float(fs[1]), f[2] + float(fs[2]))
        return cmd, dt, f

    def step_done(self) -> None:
        self.k += 1
        self.kin = self._kinematics()
        self._publish_step()

    def poll(self, wall_now_s: float) -> float:
        """Wall-clock duties; returns the wall time of the next one."""
        self.wall_now_s = wall_now_s
        if wall_now_s >= self._next_heartbeat_wall_s:
            for link in self.links:
                self.send_heartbeat(link)
            self._next_heartbeat_wall_s = max(
                self._next_heartbeat_wall_s + self.heartbeat_interval_s, wall_now_s
            )
        nxt = self._next_heartbeat_wall_s
        if self.cfg.lockstep:
            if not self.lockstep_started:
                if wall_now_s - self._last_resend_wall_s >= LOCKSTEP_RESEND_S:
                    self._last_resend_wall_s = wall_now_s
                    self.send_stream(self.api, telemetry.MSG_LOCAL_POSITION_NED)
                if wall_now_s - self._last_paused_streams_wall_s >= 1.0:
                    self._last_paused_streams_wall_s = wall_now_s
                    snap = self.snapshot()
                    for link in self.links:
                        for msg_id, iv in self.schedules[link.name].interval_s.items():
                            if iv > 0.0:
                                self.send_stream(link, msg_id, snap)
                nxt = min(nxt, self._last_resend_wall_s + LOCKSTEP_RESEND_S)
            else:
                deadline = self._wait_since_wall_s + self.cfg.lockstep_timeout_s
                if wall_now_s >= deadline:
                    self.lockstep_misses += 1
                    self.counters.counts["lockstep_miss"] = self.lockstep_misses
                    self.statustext(
                        4,
                        f"Lockstep: no setpoint for t={self.time_boot_ms} ms, "
                        f"miss {self.lockstep_misses}",
                        kind="lockstep_miss",
                    )
                    self._release(wall_now_s)
                    deadline = wall_now_s + self.cfg.lockstep_timeout_s
                nxt = min(nxt, deadline)
        return nxt

    def _release(self, wall_now_s: float) -> None:
        self.lockstep_started = True
        self.advance()
        self._wait_since_wall_s = wall_now_s

    # ------------------------------------------------------------------ input
    def on_readable(self, link: MavLink, wall_now_s: float) -> None:
        """Read and handle everything queued on ``link``."""
        self.wall_now_s = wall_now_s
        for msg, _addr in link.receive(
            lambda kind, detail: self.reject(link, kind, f"bad frame: {kind}"),
            lambda verdict, msg: self._on_denied(link, verdict, msg),
        ):
            try:
                self._dispatch(link, msg, wall_now_s)
            except Exception as exc:  # a handler bug must not take the vehicle down
                log.exception("vehicle %d: error handling %s", self.sysid, msg.get_type())
                self.reject(link, "handler_error", f"{msg.get_type()}: internal error {exc}")

    def _on_denied(self, link: MavLink, verdict: str, msg: Any) -> None:
        """A frame refused by signing: counted per verdict (and per message type), logged once,
        STATUSTEXT (rate-limited), and, if unsigned or badly signed, the protocol's refusal
        where there is one."""
        mtype = msg.get_type()
        self.counters.count(f"{verdict}:{mtype}")
        what = verdict.removeprefix("signing_").replace("_", " ")
        self.reject(link, verdict, f"{mtype} rejected: {what}")
        ts = getattr(msg, "target_system", 0)
        # no refusal for a replayed/stale copy: its original was (or will be) answered, and a
        # duplicating relay must not make a DENIED overtake the real ACK
        if verdict in (signing.UNSIGNED, signing.BAD_SIGNATURE) and ts in (0, self.sysid):
            reply = signing.denial_reply(msg)
            if reply is not None:
                link.send(reply)

    def _for_us(self, link: MavLink, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.sysid) or tc not in (0, self.cfg.compid):
            self.counters.bump("wrong_target", f"{msg.get_type()} for {ts}/{tc}")
            return False
        return True

    def _dispatch(self, link: MavLink, msg: Any, wall_now_s: float) -> None:
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS:
                self.gcs_heartbeats += 1
            return
        if mtype == "SET_ATTITUDE_TARGET":
            if self._for_us(link, msg):
                self._on_setpoint(link, msg, wall_now_s)
            return
        handler = _HANDLERS.get(mtype)
        if handler is None:
            self.counters.count("ignored_" + mtype)
            return
        if mtype != "TIMESYNC" and not self._for_us(link, msg):
            return
        handler(self, link, msg)

    def _on_setpoint(self, link: MavLink, msg: Any, wall_now_s: float) -> None:
        answers = self.cfg.lockstep and msg.time_boot_ms == self.time_boot_ms
        try:
            sp = validate_attitude_target(
                msg.time_boot_ms,
                msg.type_mask,
                msg.q,
                (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
                msg.thrust,
            )
        except SetpointRejected as exc:
            self.reject(link, exc.kind, str(exc))
        else:
            self.autopilot.submit_setpoint(sp, self.t_s)
        if answers:
            self._release(wall_now_s)

    def close(self) -> None:
        for link in self.links:
            link.close()
        if self.tlog is not None:
            self.tlog.close()


_HANDLERS = {**commands.HANDLERS, **params_protocol.HANDLERS}
