"""A pymavlink client bound on a port (``udpin``): what an agent or a GCS does."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # mavutil speaks MAVLink 2 like the vehicle

from pymavlink import mavutil  # noqa: E402


class Client:
    """pymavlink client bound on a port (``udpin``): what an agent or a GCS does."""

    def __init__(self, port: int, source_system: int = 250, source_component: int = 191) -> None:
        self.conn: Any = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=source_system,
            source_component=source_component,
        )
        self.mav: Any = self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def recv(self, types: str | list[str] | None = None, timeout: float = 2.0, **match: Any) -> Any:
        """Next message of ``types`` whose fields equal ``match``, within ``timeout`` s, or None."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(type=types, blocking=True, timeout=min(left, 0.2))
            if m is not None and all(getattr(m, k) == v for k, v in match.items()):
                return m

    def wait_heartbeat(self, timeout: float = 3.0) -> Any:
        m = self.recv("HEARTBEAT", timeout)
        assert m is not None, "no HEARTBEAT"
        return m

    def command(self, sysid: int, command: int, *params: float, timeout: float = 2.0) -> Any:
        """COMMAND_LONG and its COMMAND_ACK (None if none arrived)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.mav.command_long_send(sysid, 1, command, 0, *p)
        return self.recv("COMMAND_ACK", timeout, command=command)

    def set_mode_px4(self, sysid: int, main: int, sub: int = 0) -> Any:
        return self.command(sysid, 176, 1.0, float(main), float(sub))  # DO_SET_MODE, custom

    def get_param(self, sysid: int, name: str, timeout: float = 2.0) -> Any:
        self.mav.param_request_read_send(sysid, 1, name.encode(), -1)
        return self.recv("PARAM_VALUE", timeout, param_id=name)


@contextlib.contextmanager
def client(port: int, **kw: Any) -> Iterator[Client]:
    c = Client(port, **kw)
    try:
        yield c
    finally:
        c.close()
