"""API link: telemetry rates, PX4-style offboard (stream, switch, arm, climb 2 m, hold), loss
failsafe within COM_OF_LOSS_T + one step, re-entry. Real UDP, pymavlink on both sides."""

from __future__ import annotations

import time
from typing import Any

OFFBOARD = 6
AUTO, LOITER = 4, 3
MAV_CMD_ARM = 400
MASK_ATTITUDE_THRUST = 0b0000_0111  # ignore body rates: attitude + thrust


def _main_mode(hb: object) -> int:
    return (hb.custom_mode >> 16) & 0xFF  # type: ignore[attr-defined]


def _sub_mode(hb: object) -> int:
    return (hb.custom_mode >> 24) & 0xFF  # type: ignore[attr-defined]


def q_from_accel_ned(acc: Any) -> Any:
    import math

    fx, fy, fz = acc[0], acc[1], acc[2] - 9.81
    mag = math.sqrt(fx * fx + fy * fy + fz * fz)
    roll = math.asin(max(-1.0, min(1.0, fy / mag)))
    pitch = math.atan2(-fx, -fz)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    return (cr * cp, sr * cp, cr * sp, -sr * sp), mag / 9.81


class PD:
    """Tiny test-side position PD -> attitude + thrust (the agent's job, minimal)."""

    def __init__(self, target_ned_m: tuple[float, float, float], hover: float) -> None:
        self.target = target_ned_m
        self.hover = hover

    def __call__(self, lp: object) -> tuple[tuple[float, float, float, float], float]:
        p = (lp.x, lp.y, lp.z)  # type: ignore[attr-defined]
        v = (lp.vx, lp.vy, lp.vz)  # type: ignore[attr-defined]
        acc = tuple(2.0 * (t - pi) - 2.5 * vi for t, pi, vi in zip(self.target, p, v, strict=True))
        q, spec = q_from_accel_ned(acc)
        return q, min(1.0, max(0.0, spec * self.hover))


def _send_sp(c: Any, sysid: int, lp: object, ctl: PD) -> None:
    q, thrust = ctl(lp)
    c.mav.set_attitude_target_send(
        lp.time_boot_ms,
        sysid,
        1,
        MASK_ATTITUDE_THRUST,
        q,
        0.0,
        0.0,
        0.0,
        thrust,  # type: ignore[attr-defined]
    )


def test_heartbeat_and_local_position_rate(ports: Any, mh: Any) -> None:
    with mh.run_inprocess([mh.make_config(0, ports)]), mh.client(ports.api_port_base) as c:
        hb = c.wait_heartbeat()
        assert hb.type == 2 and hb.autopilot == 12  # QUADROTOR, PX4
        assert hb.base_mode & 1  # custom mode enabled
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        t0 = time.monotonic()
        n_lpos = n_hb = 0
        first = last = None
        while time.monotonic() - t0 < 2.0:
            m = c.recv(["LOCAL_POSITION_NED", "HEARTBEAT"], 0.5)
            if m is None:
                continue
            if m.get_type() == "HEARTBEAT":
                n_hb += 1
            else:
                n_lpos += 1
                first = first or m
                last = m
        assert 1 <= n_hb <= 3  # 1 Hz
        assert 85 <= n_lpos <= 105  # 50 Hz over 2 s
        assert first is not None and last is not None
        rate_hz = (n_lpos - 1) / ((last.time_boot_ms - first.time_boot_ms) / 1000.0)
        assert abs(rate_hz - 50.0) < 1.0  # exactly one per 20 ms step of vehicle time
        # SET_MESSAGE_INTERVAL changes the rate (10 Hz)
        ack = c.command(1, 511, 32, 100_000)
        assert ack is not None and ack.result == 0
        c.recv("LOCAL_POSITION_NED", 0.5)
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < 1.0:
            if c.recv("LOCAL_POSITION_NED", 0.3) is not None:
                n += 1
        assert 8 <= n <= 12


def test_offboard_climb_to_2m_and_hold(ports: Any, mh: Any) -> None:
    with (
        mh.run_inprocess([mh.make_config(0, ports)]) as vehicles,
        mh.client(ports.api_port_base) as c,
    ):
        c.wait_heartbeat()
        hover = c.get_param(1, "MPC_THR_HOVER").param_value
        assert 0.1 < hover < 0.9
        ctl = PD((0.0, 0.0, -2.0), hover)
        ack = c.set_mode_px4(1, OFFBOARD)  # no stream yet: refused, as PX4
        assert ack is not None and ack.result == 2
        for _ in range(20):  # stream first (>= 2 Hz)
            _send_sp(c, 1, c.recv("LOCAL_POSITION_NED"), ctl)
        assert c.set_mode_px4(1, OFFBOARD).result == 0
        assert c.command(1, MAV_CMD_ARM, 1.0).result == 0
        t0 = time.monotonic()
        zs = []
        while time.monotonic() - t0 < 9.0:
            lp = c.recv("LOCAL_POSITION_NED")
            _send_sp(c, 1, lp, ctl)
            zs.append((lp.time_boot_ms, lp.z))
        hb = c.wait_heartbeat()
        assert _main_mode(hb) == OFFBOARD and hb.base_mode & 128  # armed
        t_end = zs[-1][0]
        tail = [z for t, z in zs if t > t_end - 3000]
        assert min(z for _, z in zs) > -2.5  # no big overshoot
        assert all(abs(z + 2.0) < 0.1 for z in tail), (min(tail), max(tail))
        assert vehicles[0].counters.counts.get("setpoint_quat_norm", 0) == 0


def test_offboard_loss_failsafe_and_reentry(ports: Any, mh: Any) -> None:
    cfg = mh.make_config(0, ports, in_air=True, start_world_ned_m=(0.0, 0.0, -2.0))
    with mh.run_inprocess([cfg]) as vehicles, mh.client(ports.api_port_base) as c:
        hb = c.wait_heartbeat()
        assert hb.base_mode & 128 and _main_mode(hb) == AUTO and _sub_mode(hb) == LOITER
        hover = c.get_param(1, "MPC_THR_HOVER").param_value
        timeout_s = c.get_param(1, "COM_OF_LOSS_T").param_value
        assert timeout_s == 1.0
        ctl = PD((0.0, 0.0, -2.0), hover)
        for attempt in range(2):  # second round: re-entering offboard works
            for _ in range(25):
                _send_sp(c, 1, c.recv("LOCAL_POSITION_NED"), ctl)
            assert c.set_mode_px4(1, OFFBOARD).result == 0
            for _ in range(50):
                _send_sp(c, 1, c.recv("LOCAL_POSITION_NED"), ctl)
            t_stop = time.monotonic()  # stop streaming here
            text = c.recv("STATUSTEXT", 3.0)
            assert text is not None and "Failsafe" in text.text, text
            assert time.monotonic() - t_stop < timeout_s + 0.3  # wall check, loose
            assert vehicles[0].autopilot.failsafe_count == attempt + 1
            hb = c.recv("HEARTBEAT", 2.0)
            assert _main_mode(hb) == AUTO and _sub_mode(hb) == LOITER and hb.base_mode & 128
            # failsafe step: the first step whose time exceeds last setpoint + timeout
            lp = c.recv("LOCAL_POSITION_NED")
            assert lp.z < -1.5  # still flying, holding
        # exact check in vehicle time: failsafe on the first step past the timeout
        ev = vehicles[0].autopilot.failsafe_events
        assert len(ev) == 2
        for t_fs, t_sp in ev:
            assert timeout_s < t_fs - t_sp <= timeout_s + 0.020 + 1e-9
