"""The launcher's ground-station link to its simulated autopilots: the scenario's wind, on time.

The autopilots send their GCS link to one UDP port (PX4: 14550 from 18570 + k; ArduCopter:
``--serial1 udpclient``); ``GcsLink`` learns each vehicle's address from its packets, reads and
sets parameters (PARAM_SET repeated until PARAM_VALUE echoes it). ``WindPlayer`` plays every
vehicle's wind schedule (mavformation/launch/sitl_wind.py) on the mission clock its agent agreed
(the agent's ``{"vehicle": id, "clock": {"t0_unix_s": ...}}`` line), and keeps what it set, when,
and when the vehicle confirmed it, for ``<run>/winds.json``.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

PARAM_REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
CONFIRM_S = 0.3  # a PARAM_SET not echoed by PARAM_VALUE within this is sent again
TRIES = 5


class GcsLink:
    """One UDP socket on 127.0.0.1:``port``: parameters of every vehicle that sends to it."""

    def __init__(self, port: int) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind(("127.0.0.1", port))
        except OSError as exc:
            self._sock.close()
            raise OSError(f"GCS port UDP 127.0.0.1:{port} in use: {exc}") from exc
        self._sock.settimeout(0.1)
        self._mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self._mav.robust_parsing = True
        self._cond = threading.Condition()
        self._addr: dict[int, tuple[str, int]] = {}
        self._params: dict[tuple[int, str], tuple[float, float]] = {}  # value, received (Unix)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            for m in self._mav.parse_buffer(data) or ():
                sysid = m.get_srcSystem()
                with self._cond:
                    if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                        self._addr[sysid] = addr
                    elif m.get_type() == "PARAM_VALUE":
                        name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else ""
                        self._params[(sysid, name)] = (float(m.param_value), time.time())
                    else:
                        continue
                    self._cond.notify_all()

    def wait_vehicle(self, sysid: int, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: sysid in self._addr, timeout_s)

    def _send(self, sysid: int, msg: Any) -> None:
        with self._cond:
            addr = self._addr.get(sysid)
        if addr is not None:
            self._sock.sendto(msg.pack(self._mav), addr)

    def read(self, sysid: int, name: str, timeout_s: float = 5.0) -> float | None:
        """A parameter's value (None: no answer within timeout_s)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            self._params.pop((sysid, name), None)
        while time.monotonic() < deadline:
            self._send(
                sysid, mavlink.MAVLink_param_request_read_message(sysid, 1, name.encode(), -1)
            )
            with self._cond:
                if self._cond.wait_for(lambda: (sysid, name) in self._params, CONFIRM_S):
                    return self._params[(sysid, name)][0]
        return None

    def set(self, sysid: int, name: str, value: float) -> float | None:
        """PARAM_SET until echoed (TRIES x CONFIRM_S); the Unix time of the echo, or None."""
        sent = time.time()
        for _ in range(TRIES):
            self._send(sysid, mavlink.MAVLink_param_set_message(sysid, 1, name.encode(), value,
                                                                 PARAM_REAL32))  # fmt: skip

            def echoed() -> bool:
                got = self._params.get((sysid, name))
                return got is not None and got[1] >= sent and abs(got[0] - value) <= 1e-4

            with self._cond:
                if self._cond.wait_for(echoed, CONFIRM_S):
                    return self._params[(sysid, name)][1]
        return None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self._sock.close()


class WindPlayer:
    """Plays ``schedules`` ({vehicle: [(mission t [s], {param: value})]}) on each vehicle's
    agreed t = 0 (``clock_of(vehicle)``: its t0 in Unix time, or None until agreed)."""

    def __init__(
        self,
        gcs: GcsLink,
        schedules: Mapping[int, list[tuple[float, dict[str, float]]]],
        clock_of: Callable[[int], float | None],
    ) -> None:
        self._gcs, self._schedules, self._clock_of = gcs, schedules, clock_of
        self.events: list[dict[str, Any]] = []
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._play, args=(vid,), name=f"wind-{vid}", daemon=True)
            for vid in schedules
        ]
        for t in self._threads:
            t.start()

    def _play(self, vid: int) -> None:
        t0: float | None = None
        while t0 is None:
            if self._stop.wait(0.05):
                return
            t0 = self._clock_of(vid)
        for t_s, params in self._schedules[vid]:
            if self._stop.wait(max(0.0, t0 + t_s - time.time())):
                return
            for name, value in params.items():
                sent = time.time()
                echo = self._gcs.set(vid, name, value)
                self.events.append({
                    "vehicle": vid, "t_s": t_s, "param": name, "value": round(value, 4),
                    "sent_late_s": round(sent - (t0 + t_s), 4),
                    "confirmed_late_s": None if echo is None else round(echo - (t0 + t_s), 4),
                })  # fmt: skip

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)


__all__ = ["GcsLink", "WindPlayer"]
