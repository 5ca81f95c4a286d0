"""MAVLink 2 signing on the simulated vehicle: real UDP, real pymavlink framing (frames are packed
and signed by pymavlink's codec on the test side and sent as raw datagrams).

A vehicle with a key signs everything it sends, accepts a validly signed, fresh setpoint, and
rejects (counted, STATUSTEXT, COMMAND_ACK/MISSION_ACK DENIED where the protocol has one) unsigned,
wrongly signed, replayed and stale ones; a GCS without the key still gets the read-only view.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_common import signing
from sim_vehicles.vehicle import SimVehicle

KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))
MASK_ATTITUDE_THRUST = 0b0000_0111
Q_LEVEL = (1.0, 0.0, 0.0, 0.0)


def codec(key: bytes | None, link_id: int = 0, *, ts_offset_s: float = 0.0) -> Any:
    """A pymavlink codec as another system (250/191) would have; signing if ``key``."""
    c = mavlink.MAVLink(None, 250, 191)
    if key is not None:
        c.signing.secret_key = key
        c.signing.link_id = link_id
        c.signing.sign_outgoing = True
        c.signing.timestamp = signing.timestamp_now(time.time() + ts_offset_s)
    return c


def setpoint_frame(c: Any, thrust: float, sysid: int = 1) -> bytes:
    m = mavlink.MAVLink_set_attitude_target_message(
        0, sysid, 1, MASK_ATTITUDE_THRUST, Q_LEVEL, 0.0, 0.0, 0.0, thrust
    )
    buf: bytes = m.pack(c)
    c.seq = (c.seq + 1) % 256
    return buf


def keyed_client(mh: Any, port: int, key: bytes | None) -> Any:
    """A mavutil client (udpin) whose codec verifies the vehicle's signatures with ``key``."""
    cl = mh.Client(port)
    if key is not None:
        cl.mav.signing.secret_key = key  # pymavlink then drops whatever is not validly signed
    return cl


def wait_until(pred: Any, timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return bool(pred())


def thrust_of(v: SimVehicle) -> float | None:
    sp = v.autopilot.last_setpoint
    return None if sp is None else float(sp.thrust)  # type: ignore[union-attr]


def test_setpoints_need_a_valid_fresh_signature(ports: Any, mh: Any) -> None:
    cfg = mh.make_config(0, ports, in_air=True, signing_key=KEY)
    with mh.run_inprocess([cfg]) as (v,):
        cl = keyed_client(mh, ports.api_port_base, KEY)
        try:
            hb = cl.wait_heartbeat()
            assert hb._signed and hb._link_id == 0  # the API link signs with link id 0
            good = codec(KEY, link_id=0)
            captured = setpoint_frame(good, 0.31)
            cl.conn.write(captured)
            assert wait_until(lambda: abs((thrust_of(v) or 0) - 0.31) < 1e-6)

            def rejected(kind: str) -> int:
                return int(v.counters.counts.get(f"{kind}:SET_ATTITUDE_TARGET", 0))

            cases = [
                (signing.UNSIGNED, setpoint_frame(codec(None), 0.05)),
                (signing.BAD_SIGNATURE, setpoint_frame(codec(WRONG_KEY), 0.05)),
                (signing.REPLAY, captured),  # the very frame accepted above, sent again
                (signing.STALE, setpoint_frame(codec(KEY, link_id=7, ts_offset_s=-120.0), 0.05)),
            ]
            for kind, frame in cases:
                before = rejected(kind)
                cl.conn.write(frame)
                assert wait_until(lambda k=kind, b=before: rejected(k) == b + 1), kind
                assert abs((thrust_of(v) or 0) - 0.31) < 1e-6, f"{kind} changed the setpoint"
            # a forged frame's signature failure never admits it, even for a whitelisted type
            hb_forged = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(codec(WRONG_KEY))
            cl.conn.write(hb_forged)
            assert wait_until(lambda: v.counters.counts.get("signing_bad_signature:HEARTBEAT") == 1)
            assert v.gcs_heartbeats == 0
            # the sender is told (rate-limited STATUSTEXT), signed like everything else
            st = cl.recv("STATUSTEXT", 2.0)
            assert st is not None and "rejected" in st.text and st._signed
            # still flying on the last valid setpoint; a new signed one takes effect
            cl.conn.write(setpoint_frame(good, 0.42))
            assert wait_until(lambda: abs((thrust_of(v) or 0) - 0.42) < 1e-6)
            print("vehicle counters:", {k: n for k, n in v.counters.counts.items() if "sign" in k})
        finally:
            cl.close()


def test_signed_offboard_flight_ignores_an_unsigned_intruder(ports: Any, mh: Any) -> None:
    """A keyed client takes offboard and holds; an unsigned intruder's thrust-0 stream and
    disarm are rejected and the vehicle keeps flying on the signed setpoints."""
    cfg = mh.make_config(0, ports, in_air=True, signing_key=KEY)
    with mh.run_inprocess([cfg]) as (v,):
        cl = keyed_client(mh, ports.api_port_base, KEY)
        cl.mav.signing.sign_outgoing = True
        cl.mav.signing.link_id = 2
        cl.mav.signing.timestamp = signing.timestamp_now()
        intruder = codec(None)
        try:
            cl.wait_heartbeat()
            hover = float(v.vp.hover_thrust_norm)
            z0 = v.kin.pos_ned_m[2]

            def stream(seconds: float, attack: bool = False) -> None:
                t_end = time.monotonic() + seconds
                while time.monotonic() < t_end:
                    cl.mav.set_attitude_target_send(
                        0, 1, 1, MASK_ATTITUDE_THRUST, Q_LEVEL, 0, 0, 0, hover
                    )
                    if attack:
                        cl.conn.write(setpoint_frame(intruder, 0.0))
                        disarm = mavlink.MAVLink_command_long_message(
                            1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0
                        ).pack(intruder)
                        cl.conn.write(disarm)
                    time.sleep(0.02)

            stream(0.5)
            ack = cl.set_mode_px4(1, 6)  # OFFBOARD, signed
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            stream(2.0, attack=True)
            assert v.autopilot.armed and v.autopilot.mode.name == "OFFBOARD"
            assert abs(v.kin.pos_ned_m[2] - z0) < 0.3, "the intruder's thrust 0 took effect"
            c = v.counters.counts
            assert c.get("signing_unsigned:SET_ATTITUDE_TARGET", 0) > 20
            assert c.get("signing_unsigned:COMMAND_LONG", 0) > 20
            denied = cl.recv("COMMAND_ACK", 2.0, command=400)
            assert denied is not None and denied.result == mavlink.MAV_RESULT_DENIED
        finally:
            cl.close()


def test_gcs_without_the_key_gets_a_read_only_view(ports: Any, mh: Any) -> None:
    cfg = mh.make_config(0, ports, signing_key=KEY)
    with mh.run_inprocess([cfg]) as (v,), mh.client(ports.gcs_port, source_system=255) as g:
        hb = g.wait_heartbeat()  # signed frames, read by a key-less pymavlink
        assert hb._header.incompat_flags & signing.IFLAG_SIGNED and hb.type == 2
        g.mav.heartbeat_send(6, 8, 0, 0, 0)  # a GCS heartbeat, unsigned: accepted
        assert wait_until(lambda: v.gcs_heartbeats >= 1)
        # parameter download
        g.mav.param_request_list_send(1, 1)
        first = g.recv("PARAM_VALUE", 2.0)
        assert first is not None
        seen = {first.param_index}
        while (m := g.recv("PARAM_VALUE", 0.5)) is not None:
            seen.add(m.param_index)
        assert len(seen) == first.param_count, "incomplete parameter list"
        before = g.get_param(1, "MPC_THR_HOVER")
        assert before is not None
        # mission download: count 0
        g.mav.mission_request_list_send(1, 1)
        mc = g.recv("MISSION_COUNT", 2.0)
        assert mc is not None and mc.count == 0
        # writes and commands are refused
        g.mav.param_set_send(1, 1, b"MPC_THR_HOVER", 0.7, mavlink.MAV_PARAM_TYPE_REAL32)
        assert wait_until(lambda: v.counters.counts.get("signing_unsigned:PARAM_SET") == 1)
        after = g.get_param(1, "MPC_THR_HOVER")
        assert after is not None and after.param_value == before.param_value
        ack = g.command(1, 400, 1.0)  # arm
        assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
        assert not v.autopilot.armed
        g.mav.mission_clear_all_send(1, 1)
        mack = g.recv("MISSION_ACK", 2.0)
        assert mack is not None and mack.type == mavlink.MAV_MISSION_DENIED
        g.mav.set_mode_send(1, 1, 6 << 16)
        assert wait_until(lambda: v.counters.counts.get("signing_unsigned:SET_MODE") == 1)
        # the GCS's unsigned frames did not move the link (it sends to its configured address)
        assert v.gcs.remote == cfg.gcs_remote


def test_cli_signing_key_file(tmp_path: Any, mh: Any) -> None:
    key_file = tmp_path / "key"
    key_file.write_text(KEY.hex() + "\n")
    os.chmod(key_file, 0o644)
    ports = mh.allocate_ports()
    base = [sys.executable, "-m", "sim_vehicles.cli"]
    r = subprocess.run(
        [*base, *ports.cli_args(), "--signing-key", str(key_file), "--duration", "0.1"],
        cwd=mh.REPO, capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert r.returncode == 2 and "chmod 600" in r.stderr
    os.chmod(key_file, 0o600)
    with mh.run_subprocess([*ports.cli_args(), "--signing-key", str(key_file)]) as proc:
        cl = keyed_client(mh, ports.api_port_base, KEY)
        try:
            assert cl.wait_heartbeat(5.0)._signed
        finally:
            cl.close()
        assert proc.poll() is None
