"""What the agent sees against what the vehicle does, on PX4 SIH (tools/real_autopilots.py
``table --truth``): a second MAVLink link per PX4 instance (the SIH "Custom" link to UDP
19410+i) records SIH's ground truth (HIL_STATE_QUATERNION: true position, velocity, attitude)
beside PX4's own LOCAL_POSITION_NED (EKF2, the agent's view), ATTITUDE (EKF2's attitude) and
ATTITUDE_TARGET (the setpoint PX4 follows, stamped with PX4's clock). Every sample keeps its
arrival time [s, monotonic] and its time_boot_ms where the message has one, so that the
estimator's error and lag, and the command's round trip (state sampled -> setpoint in PX4), can
be measured without trusting any one clock (``analyse``).
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

MSG_RATES_HZ = {115: 100.0, 32: 50.0, 30: 50.0, 83: 50.0}  # HIL_STATE_Q, LPOS, ATTITUDE, ATT_TGT


class RawRecorder:
    """Listens on 127.0.0.1:port, asks the vehicle there for MSG_RATES_HZ and keeps every such
    message as (arrival_s, time_boot_ms or NaN, fields)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=191)
        self.mav.robust_parsing = True
        self.rows: dict[str, list[list[float]]] = {}
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _ask(self, sysid: int, addr: tuple[str, int]) -> None:
        hb = mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)
        self.sock.sendto(hb.pack(self.mav), addr)
        for mid, hz in MSG_RATES_HZ.items():
            cmd = mavlink.MAVLink_command_long_message(
                sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / hz, 0, 0, 0, 0, 0
            )
            self.sock.sendto(cmd.pack(self.mav), addr)

    def _run(self) -> None:
        asked_s = -math.inf
        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            now = time.monotonic()
            for m in self.mav.parse_buffer(data) or ():
                if now - asked_s > 2.0:
                    asked_s = now
                    self._ask(m.get_srcSystem(), addr)
                row = _row(m)
                if row is not None:
                    with self.lock:
                        self.rows.setdefault(m.get_type(), []).append([now, *row])

    def save(self, path: Path) -> None:
        with self.lock:
            path.write_text(json.dumps(self.rows))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2)
        self.sock.close()


def _row(m: Any) -> list[float] | None:
    kind = m.get_type()
    if kind == "HIL_STATE_QUATERNION":
        return [math.nan, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, m.vx / 100.0, m.vy / 100.0,
                m.vz / 100.0, *m.attitude_quaternion, m.rollspeed, m.pitchspeed,
                m.yawspeed]  # fmt: skip
    if kind == "LOCAL_POSITION_NED":
        return [float(m.time_boot_ms), m.x, m.y, m.z, m.vx, m.vy, m.vz]
    if kind == "ATTITUDE":
        return [float(m.time_boot_ms), m.roll, m.pitch, m.yaw]
    if kind == "ATTITUDE_TARGET":
        return [float(m.time_boot_ms), *m.q, m.thrust]
    return None


# ---------------------------------------------------------------------------- analysis
def _tilt_accel_enu(q_wxyz: np.ndarray, g_m_s2: float) -> np.ndarray:
    """g b3_xy / b3_z in ENU from q_ned_frd rows (w, x, y, z): the lateral acceleration that
    attitude makes at hover thrust (thrust along -z_body)."""
    w, x, y, z = q_wxyz.T
    bz_n = 2 * (x * z + w * y)  # third column of R_ned_frd
    bz_e = 2 * (y * z - w * x)
    bz_d = 1 - 2 * (x * x + y * y)
    return np.column_stack([g_m_s2 * -bz_e / bz_d, g_m_s2 * -bz_n / bz_d])


def _euler_q(r: np.ndarray, p: np.ndarray, y: np.ndarray) -> np.ndarray:
    cr, sr, cp, sp = np.cos(r / 2), np.sin(r / 2), np.cos(p / 2), np.sin(p / 2)
    cy, sy = np.cos(y / 2), np.sin(y / 2)
    return np.column_stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])  # fmt: skip


def _lag(t: np.ndarray, a: np.ndarray, b: np.ndarray, max_s: float = 0.5) -> tuple[float, float]:
    """The shift s (s > 0: b is a late a) that best matches b(t) to a(t - s), and the RMS left."""
    best = (math.nan, math.inf)
    for s in np.arange(-max_s, max_s + 1e-9, 0.005):
        ok = (t - s >= t[0]) & (t - s <= t[-1])
        r = float(np.sqrt(np.mean((b[ok] - np.interp(t[ok] - s, t, a)) ** 2)))
        if r < best[1]:
            best = (float(s), r)
    return best


def analyse(path: Path, home: tuple[float, float, float], t_from_ms: float,
            t_to_ms: float, g_m_s2: float = 9.81) -> dict[str, Any]:  # fmt: skip
    """Estimator against truth and the setpoint's timing over [t_from, t_to] of PX4's clock.
    ``home``: the instance's home (lat, lon, alt), the origin of its LOCAL_POSITION_NED."""
    raw = {k: np.array(v) for k, v in json.loads(path.read_text()).items()}
    lp, hs = raw["LOCAL_POSITION_NED"], raw["HIL_STATE_QUATERNION"]
    # PX4's clock from arrival: SIH steps PX4 in lockstep, so under load its clock runs slower
    # than the wall's (a rate, fitted) and messages queue (the residual's spread); the least
    # queued LPOS (smallest residual) sets the offset.
    rate, c = np.polyfit(lp[:, 1] * 1e-3, lp[:, 0], 1)
    resid = lp[:, 0] - (rate * lp[:, 1] * 1e-3 + c)
    c += float(resid.min())
    out: dict[str, Any] = {"px4_clock_per_wall": 1.0 / rate,
                           "lpos_queued_s": np.percentile(resid - resid.min(),
                                                          [5, 50, 95]).tolist()}  # fmt: skip
    w = (lp[:, 1] >= t_from_ms) & (lp[:, 1] <= t_to_ms)
    tl = lp[w, 1] * 1e-3
    out["lpos_interval_ms"] = np.percentile(np.diff(lp[w, 1]), [5, 50, 95]).tolist()
    th = (hs[:, 0] - c) / rate  # truth timed by arrival, on PX4's clock
    lat0, lon0, alt0 = home
    r_e = 6378137.0
    n = np.radians(hs[:, 2] - lat0) * r_e
    e = np.radians(hs[:, 3] - lon0) * r_e * math.cos(math.radians(lat0))
    d = -(hs[:, 4] - alt0)
    truth_pos = np.column_stack([n, e, d])
    truth_vel = hs[:, 5:8]
    ests = {"pos": lp[w, 2:5], "vel": lp[w, 5:8]}
    trus = {"pos": truth_pos, "vel": truth_vel}
    for q in ("pos", "vel"):
        for a, name in enumerate("NED"):
            tr = np.interp(tl, th, trus[q][:, a])
            s, rms = _lag(tl, tr, ests[q][:, a])
            err = ests[q][:, a] - tr
            out[f"{q}_{name}"] = {"err_rms": float(np.sqrt(np.mean((err - err.mean()) ** 2))),
                                  "err_mean": float(err.mean()), "err_pp": float(np.ptp(err)),
                                  "est_pp": float(np.ptp(ests[q][:, a])),
                                  "true_pp": float(np.ptp(tr)), "best_shift_s": s,
                                  "rms_at_shift": rms}  # fmt: skip
    # the reported position's own rate over the reported interval, against the true velocity
    rate_t = 0.5 * (tl[1:] + tl[:-1])
    for a, name in enumerate("NED"):
        rate_v = np.diff(ests["pos"][:, a]) / np.diff(tl)
        err = rate_v - np.interp(rate_t, th, truth_vel[:, a])
        spread = float(np.sqrt(np.mean((err - err.mean()) ** 2)))
        out[f"posrate_{name}"] = {"err_mean": float(err.mean()), "err_rms": spread}
    # EKF attitude vs truth (tilt acceleration equivalents)
    at = raw["ATTITUDE"]
    wa = (at[:, 1] >= t_from_ms) & (at[:, 1] <= t_to_ms)
    ta = at[wa, 1] * 1e-3
    acc_est = _tilt_accel_enu(_euler_q(at[wa, 2], at[wa, 3], at[wa, 4]), g_m_s2)
    acc_tru = _tilt_accel_enu(hs[:, 8:12], g_m_s2)
    for a, name in enumerate("EN"):
        tr = np.interp(ta, th, acc_tru[:, a])
        err = acc_est[:, a] - tr
        out[f"tilt_acc_{name}"] = {"err_mean": float(err.mean()), "err_pp": float(np.ptp(err)),
                                   "err_rms": float(np.sqrt(np.mean((err - err.mean()) ** 2))),
                                   "best_shift_s": _lag(ta, tr, acc_est[:, a])[0]}  # fmt: skip
    # setpoint followed (ATTITUDE_TARGET) vs attitude reached (estimate): the attitude loop
    tg = raw["ATTITUDE_TARGET"]
    wt = (tg[:, 1] >= t_from_ms) & (tg[:, 1] <= t_to_ms)
    tt = tg[wt, 1] * 1e-3
    acc_sp = _tilt_accel_enu(tg[wt, 2:6], g_m_s2)
    for a, name in enumerate("EN"):
        est_i = np.interp(tt, ta, acc_est[:, a])
        out[f"att_loop_{name}"] = {"shift_s": _lag(tt, acc_sp[:, a], est_i)[0],
                                   "sp_pp": float(np.ptp(acc_sp[:, a]))}  # fmt: skip
    out["thrust_sp"] = tg[wt, 6].tolist()[:0] or {"mean": float(tg[wt, 6].mean())}
    return out
