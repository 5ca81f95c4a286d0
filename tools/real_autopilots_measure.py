"""Measure a real autopilot's inner loop: `mavformation identify` plus its ground truth.

One vehicle (instance 0) at paper_fig8's world reference: PX4 SIH takes off with its own
NAV_TAKEOFF and holds in AUTO.LOITER; ArduCopter SITL is put in GUIDED, armed and taken off with
NAV_TAKEOFF (metres above home) by this script (issue 14: the agent cannot take ArduCopter off
the ground yet), and GUIDED is its hold. Then identify's doublets run (identify.py), while a
second link records the truth: PX4 SIH's HIL_STATE_QUATERNION (true attitude, rates, velocity),
ArduCopter's ATTITUDE (its AHRS; SITL's estimate of a noise-free simulation). The same fit
(identify_fit.py) is applied to
- the agent's view: command -> LOCAL_POSITION_NED velocity (what the MPC must predict);
- the truth velocity (PX4): command -> true acceleration, without the estimator's delay;
- the attitude: command -> g tan(tilt) of the reported attitude (integrated, so that the same
  velocity-level fit applies): the attitude loop alone.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavformation.adapters.mavlink.link import MavlinkLinkConfig, MavlinkVehicleLink
from mavformation.adapters.mavlink.session import LinkError
from mavformation.adapters.mavlink.view import px4_mode_is
from mavformation.agent.identify import IdentifyConfig, IdentifyFailed, IdentifyRefused, identify
from mavformation.agent.identify_fit import AxisFit, FitError, fit_axis
from mavformation.cli.identify import record_json
from mavlink_common.geo import GeoPoint

MSG_HIL_STATE_QUATERNION, MSG_ATTITUDE = 115, 30
GUIDED = 4
TAKEOFF_M = 2.5


@dataclass
class Truth:
    """Samples from the recorder link: t [s, vehicle boot clock], roll/pitch/yaw [rad, NED/FRD],
    body rates [rad/s], velocity NED [m/s] (NaN when the message has none)."""

    t_s: list[float] = field(default_factory=list)
    rpy_rad: list[tuple[float, float, float]] = field(default_factory=list)
    rates_rad_s: list[tuple[float, float, float]] = field(default_factory=list)
    vel_ned_m_s: list[tuple[float, float, float]] = field(default_factory=list)


class TruthRecorder:
    """Listens on 127.0.0.1:port, asks for ``msg_id`` at ``rate_hz`` (and ATTITUDE) and records
    it. PX4 leaves HIL_STATE_QUATERNION.time_usec at 0: its samples are timed by arrival,
    mapped to the vehicle clock by the median (arrival - time_boot_ms) of the ATTITUDE
    messages of the same link (loopback: sub-millisecond transport)."""

    def __init__(self, port: int, msg_id: int, rate_hz: float) -> None:
        self.clock_pairs: list[tuple[float, float]] = []  # (arrival, vehicle time) [s]
        self.estimate: list[tuple[float, float, float, float]] = []  # ATTITUDE: t, r, p, y
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        self.mav.robust_parsing = True
        self.msg_id, self.rate_hz = msg_id, rate_hz
        self.truth = Truth()
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _send(self, msg: Any, addr: tuple[str, int]) -> None:
        self.sock.sendto(msg.pack(self.mav), addr)

    def _run(self) -> None:
        asked_s = -math.inf
        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            for m in self.mav.parse_buffer(data) or ():
                now = time.monotonic()
                if now - asked_s > 2.0:  # heartbeat + rate request, every 2 s
                    asked_s = now
                    hb = mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)
                    self._send(hb, addr)
                    cmd = mavlink.MAVLink_command_long_message(
                        m.get_srcSystem(), 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                        self.msg_id, 1e6 / self.rate_hz, 0, 0, 0, 0, 0,
                    )  # fmt: skip
                    self._send(cmd, addr)
                    if self.msg_id != MSG_ATTITUDE:
                        att = mavlink.MAVLink_command_long_message(
                            m.get_srcSystem(), 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                            MSG_ATTITUDE, 1e6 / 50.0, 0, 0, 0, 0, 0,
                        )  # fmt: skip
                        self._send(att, addr)
                self._on(m, now)

    def _on(self, m: Any, arrival_s: float) -> None:
        kind = m.get_type()
        if kind == "ATTITUDE":
            with self.lock:
                self.clock_pairs.append((arrival_s, m.time_boot_ms * 1e-3))
                self.estimate.append((m.time_boot_ms * 1e-3, m.roll, m.pitch, m.yaw))
        nan3 = (math.nan, math.nan, math.nan)
        if kind == "HIL_STATE_QUATERNION":
            w, x, y, z = m.attitude_quaternion
            rpy = (
                math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
                math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
                math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)),
            )
            row = (arrival_s, rpy, (m.rollspeed, m.pitchspeed, m.yawspeed),
                   (m.vx / 100.0, m.vy / 100.0, m.vz / 100.0))  # fmt: skip
        elif kind == "ATTITUDE" and self.msg_id == MSG_ATTITUDE:
            row = (m.time_boot_ms * 1e-3, (m.roll, m.pitch, m.yaw),
                   (m.rollspeed, m.pitchspeed, m.yawspeed), nan3)  # fmt: skip
        else:
            return
        with self.lock:
            self.truth.t_s.append(row[0])
            self.truth.rpy_rad.append(row[1])
            self.truth.rates_rad_s.append(row[2])
            self.truth.vel_ned_m_s.append(row[3])

    def arrays(self) -> dict[str, np.ndarray]:
        with self.lock:
            t = self.truth
            t_s = np.array(t.t_s)
            if self.msg_id != MSG_ATTITUDE and self.clock_pairs:
                pairs = np.array(self.clock_pairs)
                t_s = t_s - float(np.median(pairs[:, 0] - pairs[:, 1]))
            pairs_a = np.array(self.clock_pairs).reshape(-1, 2)
            return {
                "clock_offset_s": pairs_a[:, 0] - pairs_a[:, 1],
                "estimate": np.array(self.estimate).reshape(-1, 4),
                "t_s": t_s,
                "rpy_rad": np.array(t.rpy_rad).reshape(-1, 3),
                "rates_rad_s": np.array(t.rates_rad_s).reshape(-1, 3),
                "vel_ned_m_s": np.array(t.vel_ned_m_s).reshape(-1, 3),
            }

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2)
        self.sock.close()


def link_config(kind: str, world: GeoPoint, mass_kg: float, g_m_s2: float) -> MavlinkLinkConfig:
    """The agent's link for instance 0; ArduCopter's hold is GUIDED (LOITER without a pilot's
    throttle descends, /work/shared/SITL.md)."""
    return MavlinkLinkConfig(
        mass_kg=mass_kg, g_m_s2=g_m_s2, world_ref=world, listen_port=14540,
        autopilot="px4" if kind == "px4" else "ardupilot", ardupilot_hold_mode=GUIDED,
        command_retries=4,
    )  # fmt: skip


def connect_patiently(link: MavlinkVehicleLink, timeout_s: float) -> Any:
    """connect(), retried: ArduCopter has no EKF origin (GPS_GLOBAL_ORIGIN) for ~20-45 s after
    boot, and the handshake waits only origin_timeout_s for it."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return link.connect(timeout_s=30.0)
        except LinkError as exc:
            if time.monotonic() > deadline:
                raise
            print(f"not connected yet: {exc}", flush=True)
            time.sleep(2.0)


def take_off(link: MavlinkVehicleLink, kind: str, home_alt_m: float, timeout_s: float) -> None:
    """Airborne and hovering in the vehicle's hold (PX4 AUTO.LOITER, ArduCopter GUIDED)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            link.takeoff(TAKEOFF_M)  # metres above home (ArduCopter: in GUIDED)
            break
        except LinkError as exc:  # arming refused until the estimator is ready: retry
            if time.monotonic() > deadline:
                raise
            print(f"takeoff not yet: {exc}", flush=True)
            time.sleep(2.0)
    offset_z = link.info.origin_offset_enu_m[2] if link.info else 0.0
    calm_since = math.inf
    while time.monotonic() < deadline:
        s = link.wait_state(0.5)
        if s is None:
            continue
        now = time.monotonic()
        up = float(s.pos_enu_m[2]) - offset_z
        mode = link.status().custom_mode
        held = px4_mode_is(4, 3)(mode) if kind == "px4" else mode == GUIDED
        calm = held and up > TAKEOFF_M - 0.4 and float(np.linalg.norm(s.vel_enu_m_s)) < 0.25
        calm_since = min(calm_since, now) if calm else math.inf
        if now - calm_since >= 2.0:  # identify wants < 0.3 m/s over its own second
            return
    raise RuntimeError(f"{kind}: not hovering at {TAKEOFF_M} m after {timeout_s:g} s")


def _accel_equivalent(rpy: np.ndarray, g_m_s2: float) -> np.ndarray:
    """g b3_xy / b3_z in ENU from roll/pitch/yaw (NED/FRD): the lateral acceleration the
    attitude makes at hover thrust."""
    out = np.empty((len(rpy), 2))
    for i, (r, p, y) in enumerate(rpy):
        # third column of R_ned_frd (body z in NED): thrust points along -z_body
        bz_n = -(math.cos(y) * math.sin(p) * math.cos(r) + math.sin(y) * math.sin(r))
        bz_e = -(math.sin(y) * math.sin(p) * math.cos(r) - math.cos(y) * math.sin(r))
        bz_d = -(math.cos(p) * math.cos(r))
        up = -bz_d
        out[i] = (g_m_s2 * bz_e / up, g_m_s2 * bz_n / up)  # ENU x = East, y = North
    return out


def analyse(raw: dict[str, Any], g_m_s2: float = 9.81) -> dict[str, Any]:
    """Every fit of one flight (raw: ``record`` of identify, ``truth`` arrays), per axis on that
    axis's own window: the agent's view (LOCAL_POSITION_NED velocity), the true velocity (PX4
    SIH) and the attitude (g tan(tilt), integrated). A fit that fails says why."""
    rec = {k: np.asarray(v) for k, v in raw["record"].items()}
    tru = {k: np.asarray(v) for k, v in raw["truth"].items()}
    t = tru["t_s"]
    acc_eq = _accel_equivalent(tru["rpy_rad"], g_m_s2) if len(t) else np.zeros((0, 2))
    vel_enu = tru["vel_ned_m_s"][:, [1, 0, 2]] * np.array([1.0, 1.0, -1.0]) if len(t) else None
    out: dict[str, Any] = {}
    for a, name in enumerate("xyz"):
        w = rec["excited_axis"] == a
        tc, u = rec["t_s"][w], rec["u_enu_m_s2"][w, a]
        entry: dict[str, Any] = {"agent_view": _fit(tc, u, tc, rec["vel_enu_m_s"][w, a])}
        sel = (t >= tc[0]) & (t <= tc[-1]) if len(t) else np.zeros(0, bool)
        est = tru.get("estimate")
        if a < 2 and est is not None and len(est) > 20:
            te = est[:, 0]
            se = (te >= tc[0]) & (te <= tc[-1])
            acc_e = _accel_equivalent(est[se][:, 1:], g_m_s2)[:, a]
            integ_e = np.concatenate(([0.0], np.cumsum(np.diff(te[se]) * acc_e[1:])))
            entry["attitude_estimate"] = _fit(tc, u, te[se], integ_e, drag=False)
        if sel.sum() > 20:
            if a < 2:
                ts = t[sel]
                integ = np.concatenate(([0.0], np.cumsum(np.diff(ts) * acc_eq[sel][1:, a])))
                entry["attitude"] = _fit(tc, u, ts, integ, drag=False)
                rates = np.abs(tru["rates_rad_s"][sel, :2]).max()
                entry["max_rate_deg_s"] = float(np.degrees(rates))
                tilt = np.degrees(np.arctan(np.hypot(*acc_eq[sel].T) / g_m_s2)).max()
                entry["max_tilt_deg"] = float(tilt)
            if vel_enu is not None and np.isfinite(vel_enu[sel, a]).all():
                entry["true_velocity"] = _fit(tc, u, t[sel], vel_enu[sel, a])
        out[name] = entry
    return out


def _fit(
    tc: np.ndarray, u: np.ndarray, tm: np.ndarray, y: np.ndarray, drag: bool = True
) -> dict[str, Any]:
    try:
        f: AxisFit = fit_axis(tc, u, tm, y, drag=drag)
    except FitError as exc:
        return {"error": str(exc)}
    keys = ("tau_s", "delay_s", "lag_sum_s", "tau_ci_s", "delay_ci_s", "lag_sum_ci_s", "gain",
            "offset_m_s2", "drag_1_s", "explained")  # fmt: skip
    return {k: getattr(f, k) for k in keys}


def measure(link: MavlinkVehicleLink, recorder: TruthRecorder, kind: str, mass_kg: float,
            g_m_s2: float, home_alt_m: float, cfg: IdentifyConfig) -> dict[str, Any]:  # fmt: skip
    """Take off, identify, record the truth; the vehicle ends in its hold. The raw data are
    returned whether or not identify's own fit accepted them."""
    info = connect_patiently(link, 150.0)
    print(f"{kind}: connected, hover {info.hover_thrust_norm} ({info.hover_source})", flush=True)
    take_off(link, kind, home_alt_m, 180.0)
    raw: dict[str, Any] = {
        "kind": kind,
        "hover_thrust_param": info.hover_thrust_norm,
        "identify_config": {k: v for k, v in vars(cfg).items() if k != "bounds"},
    }
    try:
        for attempt in range(4):  # EKF velocity noise can exceed identify's hover bound briefly
            try:
                res = identify(link, cfg, mass_kg, g_m_s2, say=print)
                break
            except IdentifyRefused as exc:
                if "not hovering" not in str(exc) or attempt == 3:
                    raise
                print(f"retrying in 2 s: {exc}", flush=True)
                time.sleep(2.0)
        print(res.table(), flush=True)
        raw["identify"] = {"controller": {"inner_loop_tau_s": list(res.tau_s),
                           "inner_loop_delay_steps": res.delay_steps},
                           "hover_thrust_measured": res.hover_thrust_norm}  # fmt: skip
        record = res.record
    except IdentifyFailed as exc:
        print(f"identify failed: {exc}", flush=True)
        raw["identify"] = {"error": str(exc)}
        if exc.record is None:
            return raw
        record = exc.record
    time.sleep(0.5)
    raw["record"] = record_json(record)
    raw["truth"] = {k: v.tolist() for k, v in recorder.arrays().items()}
    return raw
