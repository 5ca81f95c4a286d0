"""Fixtures of the fuzz targets: free loopback ports (28000+), a raw UDP sender, a minimal MAVLink
client (raw frames, no mavutil), and a real ``sim-vehicles`` subprocess (tests/support). Everything
opened here is closed in a finally."""

from __future__ import annotations

import contextlib
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from tests.support.ports import random_block
from tests.support.procs import sim_vehicles  # noqa: F401  (the fuzz targets' vehicles)

REPO = Path(__file__).resolve().parents[2]


def free_block(n: int, lo: int = 28000, hi: int = 33000) -> int:
    """The first port of ``n`` (<= 100) consecutive free UDP and TCP ports on 127.0.0.1 in
    [lo, hi) (tests/support/ports.py)."""
    if n > 100:
        raise ValueError(f"a port block holds 100 ports, not {n}")
    return random_block(lo, hi).base


@contextlib.contextmanager
def udp_sender() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        yield s
    finally:
        s.close()


class MiniClient:
    """A bound UDP socket speaking MAVLink 2 (a GCS or agent stand-in) without mavutil."""

    def __init__(self, port: int, sysid: int = 250, compid: int = 191) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(("127.0.0.1", port))
        except OSError:
            self.sock.close()
            raise
        self.sock.settimeout(0.1)
        self.tx = mavlink.MAVLink(None, sysid, compid)
        self.rx = mavlink.MAVLink(None, sysid, compid)
        self.rx.robust_parsing = True
        self.peer: tuple[str, int] | None = None

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: Any, to: tuple[str, int]) -> None:
        self.sock.sendto(msg.pack(self.tx), to)
        self.tx.seq = (self.tx.seq + 1) % 256

    def recv(self, mtype: str, timeout: float = 2.0, **match: Any) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError):
                continue
            for m in self.rx.parse_buffer(data) or []:
                if m.get_type() == mtype and all(getattr(m, k) == v for k, v in match.items()):
                    return m
            self.rx.buf, self.rx.buf_index = bytearray(), 0
            self.rx.expected_length = mavlink.HEADER_LEN_V1 + 2
        return None

    def get_param(self, sysid: int, name: str, to: tuple[str, int], timeout: float = 3.0) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.send(mavlink.MAVLink_param_request_read_message(sysid, 1, name.encode(), -1), to)
            m = self.recv("PARAM_VALUE", 0.5, param_id=name)
            if m is not None:
                return m
        return None


@contextlib.contextmanager
def mini_client(port: int, **kw: Any) -> Iterator[MiniClient]:
    c = MiniClient(port, **kw)
    try:
        yield c
    finally:
        c.close()
