"""GCS link: three vehicles of one real ``sim-vehicles`` process on one GCS port, the
connection sequence a GCS performs, the real MAVProxy, and .tlog recording (mavlogdump.py)."""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

BIN = Path(sys.executable).parent


class Gcs:
    """A GCS on the GCS port that, like QGroundControl, sends each message to every vehicle
    address it has heard from (so vehicles also see traffic meant for others)."""

    def __init__(self, mh: Any, ports: Any) -> None:
        self.c = mh.Client(ports.gcs_port, source_system=255, source_component=190)
        self.ports = ports
        self.addrs: dict[int, tuple[str, int]] = {}

    def recv(self, types: Any, timeout: float = 2.0, **match: Any) -> Any:
        m = self.c.recv(types, timeout, **match)
        if m is not None and m.get_srcComponent() == 1:  # learn where a vehicle talks from
            sysid = m.get_srcSystem()
            self.addrs[sysid] = ("127.0.0.1", self.ports.gcs_local_base + sysid - 1)
        return m

    def send(self, msg: Any) -> None:
        mav = self.c.mav
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        for addr in self.addrs.values():
            self.c.conn.port.sendto(data, addr)

    def close(self) -> None:
        self.c.close()


def _decode(pv: Any) -> float:
    if pv.param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", pv.param_value))[0])
    return float(pv.param_value)


def test_gcs_connection_sequence_three_vehicles(ports: Any, mh: Any, tmp_path: Path) -> None:
    args = ["--count", "3", *ports.cli_args(), "--tlog", str(tmp_path), "--duration", "60"]
    with mh.run_subprocess(args) as proc:
        gcs = Gcs(mh, ports)
        try:
            deadline = time.monotonic() + 5.0
            while len(gcs.addrs) < 3 and time.monotonic() < deadline:
                hb = gcs.recv("HEARTBEAT", 1.0)
                if hb is not None:
                    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == 12
            assert sorted(gcs.addrs) == [1, 2, 3]
            gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            uids = {}
            counts: dict[int, int] = {}
            values: dict[int, dict[int, str]] = {1: {}, 2: {}, 3: {}}
            for sysid in (1, 2, 3):
                gcs.send(
                    mavlink.MAVLink_command_long_message(sysid, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
                )
                av = gcs.recv("AUTOPILOT_VERSION", 2.0)
                assert av is not None and av.get_srcSystem() == sysid
                assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                uids[sysid] = av.uid
            assert len(set(uids.values())) == 3  # unique uid per vehicle
            for sysid in (1, 2, 3):  # all three parameter downloads at once
                gcs.send(mavlink.MAVLink_param_request_list_message(sysid, 1))
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                pv = gcs.recv("PARAM_VALUE", 1.0)
                if pv is None:
                    break
                s = pv.get_srcSystem()
                counts.setdefault(s, pv.param_count)
                assert pv.param_count == counts[s]  # consistent count in every PARAM_VALUE
                values[s][pv.param_index] = pv.param_id
                if all(len(values[k]) == counts.get(k, -1) for k in (1, 2, 3)):
                    break
            for sysid in (1, 2, 3):
                assert sorted(values[sysid]) == list(range(counts[sysid]))  # every index once
                assert len(set(values[sysid].values())) == counts[sysid]
            for sysid in (1, 2, 3):
                gcs.send(mavlink.MAVLink_mission_request_list_message(sysid, 1, 0))
                mc = gcs.recv("MISSION_COUNT", 2.0, target_system=255)
                assert mc is not None and mc.count == 0 and mc.get_srcSystem() == sysid
                gcs.send(mavlink.MAVLink_param_request_read_message(sysid, 1, b"MAV_SYS_ID", -1))
                pv = gcs.recv("PARAM_VALUE", 2.0, param_id="MAV_SYS_ID")
                assert pv is not None and _decode(pv) == pv.get_srcSystem()
            # map data: GLOBAL_POSITION_INT near the configured home, distinct per vehicle
            gpos = {}
            while len(gpos) < 3:
                m = gcs.recv("GLOBAL_POSITION_INT", 2.0)
                assert m is not None
                gpos[m.get_srcSystem()] = (m.lat, m.lon)
            assert all(abs(lat - 473977420) < 1000 for lat, _ in gpos.values())
            assert len(set(gpos.values())) == 3  # own origins laid out from start offsets
        finally:
            gcs.close()
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        assert "SUMMARY" in out
    # the tlog of each vehicle is readable by pymavlink's mavlogdump.py
    dump = subprocess.run(
        [sys.executable, str(BIN / "mavlogdump.py"), "--types", "HEARTBEAT,PARAM_REQUEST_LIST",
         str(tmp_path / "vehicle_2.tlog")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert dump.returncode == 0, dump.stderr
    assert "HEARTBEAT" in dump.stdout and "PARAM_REQUEST_LIST" in dump.stdout  # both directions
    assert (
        "MAV_TYPE_QUADROTOR" in dump.stdout
        or "type : 2" in dump.stdout
        or "'type': 2" in dump.stdout
        or "type=2" in dump.stdout
        or "type : 2," in dump.stdout
        or "{type : 2" in dump.stdout
    )


MAVPROXY = shutil.which("mavproxy.py", path=str(BIN)) or shutil.which("mavproxy.py")


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed (pip install MAVProxy)")
def test_mavproxy_sees_three_vehicles(ports: Any, mh: Any, tmp_path: Path) -> None:
    assert MAVPROXY is not None
    log = tmp_path / "mavproxy.out"
    with mh.run_subprocess(["--count", "3", *ports.cli_args(), "--duration", "60"]):
        with open(log, "w") as out:
            proc = subprocess.Popen(
                [sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{ports.gcs_port}",
                 "--non-interactive", f"--state-basedir={tmp_path}"],
                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                cwd=tmp_path, env={**os.environ, "MAVLINK20": "1"},
            )  # fmt: skip
        text = ""
        try:
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline:
                text = log.read_text(errors="replace")
                if all(f"Detected vehicle {s}:1" in text for s in (1, 2, 3)):
                    break
                time.sleep(0.2)
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        for sysid in (1, 2, 3):
            assert f"Detected vehicle {sysid}:1" in text, text[-2000:]
