"""Byte links under a MAVLink endpoint: UDP in/out, TCP client/server, serial (pyserial).

Every link is non-blocking: ``wait_readable`` waits (bounded) for input, ``read`` drains what is
there as ``(bytes, sender)`` chunks, ``write`` sends one packed frame. ``datagram`` tells the
framing layer whether a chunk always holds whole frames (UDP) or is a piece of a byte stream
(TCP, serial), in which a frame may span chunks. A link whose peer went away (TCP closed, serial
device gone) reports it through ``error`` and ``closed`` and stays quiet; it never raises into
the caller's loop. ``open_link`` makes the link a URL names (mavlink_common/url.py).
"""

from __future__ import annotations

import errno
import select
import socket
import time
from typing import Any, Protocol

from mavlink_common.url import MavlinkUrl, parse_mavlink_url

Address = tuple[str, int]


class LinkClosed(OSError):
    """The link can no longer carry bytes (peer closed, device vanished)."""


class ByteLink(Protocol):
    datagram: bool
    closed: bool
    error: str  # why it closed ("" while open)

    @property
    def peer(self) -> Address | None:
        """Where writes go; None while no peer is known."""
        ...

    def describe(self) -> str: ...
    def fds(self) -> tuple[int, ...]:
        """The descriptors to select on for input now (they change when a TCP client comes)."""
        ...

    def wait_readable(self, timeout_s: float) -> bool: ...
    def read(self) -> list[tuple[bytes, Address]]: ...
    def write(self, frame: bytes) -> str:
        """Send ``frame``; "" when sent, else the counter kind of why not."""
        ...

    def close(self) -> None: ...


def _select(fds: list[Any], timeout_s: float) -> bool:
    try:
        ready, _, _ = select.select(fds, [], [], max(0.0, timeout_s))
    except (OSError, ValueError):  # closed descriptor
        return False
    return bool(ready)


class UdpLink:
    """udpin (bound at ``local``, answers the last sender) or udpout (sends to ``remote``)."""

    datagram = True

    def __init__(self, local: Address, remote: Address | None, follow_sender: bool) -> None:
        self._peer, self._follow = remote, follow_sender
        self.closed, self.error = False, ""
        family = socket.AF_INET6 if ":" in local[0] else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self._sock.bind(local)
        except OSError as exc:
            self._sock.close()
            raise OSError(f"cannot bind UDP {local[0]}:{local[1]}: {exc.strerror or exc}") from exc
        self._sock.setblocking(False)
        self.local: Address = self._sock.getsockname()[:2]

    @property
    def peer(self) -> Address | None:
        return self._peer

    def set_peer(self, addr: Address) -> None:
        """Answer ``addr`` from now on (udpin: the vehicle's address once it has spoken)."""
        if self._follow:
            self._peer = addr

    def describe(self) -> str:
        return f"udp {self.local[0]}:{self.local[1]}"

    def fds(self) -> tuple[int, ...]:
        return () if self.closed else (self._sock.fileno(),)

    def wait_readable(self, timeout_s: float) -> bool:
        return _select([self._sock], timeout_s)

    def read(self) -> list[tuple[bytes, Address]]:
        out: list[tuple[bytes, Address]] = []
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # an ICMP error of an earlier send, or closed
                if self._sock.fileno() < 0:
                    return out
                continue
            out.append((data, addr[:2]))

    def write(self, frame: bytes) -> str:
        if self._peer is None:
            return "send_no_peer"
        try:
            self._sock.sendto(frame, self._peer)
        except OSError:  # nobody listening (ICMP) or buffer full: UDP drops
            return "send_errors"
        return ""

    def close(self) -> None:
        self.closed = True
        self._sock.close()


class _StreamLink:
    """What TCP and serial share: a byte stream to one peer that can vanish."""

    datagram = False

    def __init__(self) -> None:
        self.closed, self.error = False, ""

    def _lost(self, why: str) -> None:
        if not self.closed:
            self.closed, self.error = True, why
            self._drop()

    def _drop(self) -> None:
        raise NotImplementedError


class TcpLink(_StreamLink):
    """tcp:// (connect to a server) or tcpin:// (accept one client at a time; a new one
    replaces the old, as a GCS reconnecting to a flight controller would)."""

    def __init__(self, addr: Address, listen: bool, connect_timeout_s: float = 5.0) -> None:
        super().__init__()
        self._addr, self._listen = addr, listen
        self._conn: socket.socket | None = None
        self._server: socket.socket | None = None
        family = socket.AF_INET6 if ":" in addr[0] else socket.AF_INET
        if listen:
            srv = socket.socket(family, socket.SOCK_STREAM)
            try:
                srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                srv.bind(addr)
                srv.listen(1)
            except OSError as exc:
                srv.close()
                raise OSError(f"cannot listen on TCP {addr[0]}:{addr[1]}: {exc.strerror}") from exc
            srv.setblocking(False)
            self._server = srv
            return
        deadline = time.monotonic() + connect_timeout_s
        while True:  # a SITL may still be starting: retry a refused connection until the deadline
            sock = socket.socket(family, socket.SOCK_STREAM)
            sock.settimeout(max(0.05, deadline - time.monotonic()))
            try:
                sock.connect(addr)
                break
            except OSError as exc:
                sock.close()
                if time.monotonic() >= deadline or exc.errno not in (errno.ECONNREFUSED, None):
                    raise OSError(
                        f"cannot connect to TCP {addr[0]}:{addr[1]}: {exc.strerror or exc}"
                    ) from exc
                time.sleep(0.1)
        self._adopt(sock)

    def _adopt(self, sock: socket.socket) -> None:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        if self._conn is not None:
            self._conn.close()
        self._conn = sock

    @property
    def peer(self) -> Address | None:
        if self._conn is None or self.closed:
            return None
        return self._addr

    def describe(self) -> str:
        side = "tcpin" if self._listen else "tcp"
        return f"{side} {self._addr[0]}:{self._addr[1]}"

    def fds(self) -> tuple[int, ...]:
        if self.closed:
            return ()
        return tuple(s.fileno() for s in (self._server, self._conn) if s is not None)

    def wait_readable(self, timeout_s: float) -> bool:
        fds = list(self.fds())
        if not fds:
            time.sleep(max(0.0, min(timeout_s, 0.1)))
            return False
        return _select(fds, timeout_s)

    def read(self) -> list[tuple[bytes, Address]]:
        if self._server is not None:
            try:
                sock, _ = self._server.accept()
                self._adopt(sock)
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                pass
        out: list[tuple[bytes, Address]] = []
        while self._conn is not None and not self.closed:
            try:
                data = self._conn.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self._peer_gone(f"TCP connection lost: {exc.strerror or exc}")
                break
            if not data:
                self._peer_gone("TCP peer closed the connection")
                break
            out.append((data, self._addr))
        return out

    def _peer_gone(self, why: str) -> None:
        if self._listen:  # a server waits for the next client
            assert self._conn is not None
            self._conn.close()
            self._conn = None
            self.error = why
        else:
            self._lost(why)

    def write(self, frame: bytes) -> str:
        if self._conn is None or self.closed:
            return "send_no_peer"
        try:
            self._conn.sendall(frame)
        except (BlockingIOError, InterruptedError):
            return "send_errors"  # the kernel's buffer is full: the peer is not reading
        except OSError as exc:
            self._peer_gone(f"TCP connection lost: {exc.strerror or exc}")
            return "send_errors"
        return ""

    def _drop(self) -> None:
        if self._conn is not None:
            self._conn.close()

    def close(self) -> None:
        self.closed = True
        for s in (self._conn, self._server):
            if s is not None:
                s.close()


class SerialLink(_StreamLink):
    """serial://DEVICE:BAUD through pyserial (USB flight controller, radio, pseudo-terminal)."""

    def __init__(self, device: str, baud: int) -> None:
        super().__init__()
        import serial  # pyserial; imported here so the UDP-only paths never need it

        self._serial_error = serial.SerialException
        self._device = device
        try:
            self._port = serial.Serial(device, baud, timeout=0, write_timeout=0.05)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise OSError(f"cannot open serial device {device} at {baud} baud: {exc}") from exc

    @property
    def peer(self) -> Address | None:
        return None if self.closed else (self._device, 0)

    def describe(self) -> str:
        return f"serial {self._device}"

    def fds(self) -> tuple[int, ...]:
        return () if self.closed else (self._port.fileno(),)

    def wait_readable(self, timeout_s: float) -> bool:
        if self.closed:
            time.sleep(max(0.0, min(timeout_s, 0.1)))
            return False
        return _select([self._port.fileno()], timeout_s)

    def read(self) -> list[tuple[bytes, Address]]:
        if self.closed:
            return []
        try:
            data = self._port.read(self._port.in_waiting or 1)
        except (self._serial_error, OSError) as exc:
            self._lost(f"serial device {self._device} lost: {exc}")
            return []
        return [(bytes(data), (self._device, 0))] if data else []

    def write(self, frame: bytes) -> str:
        if self.closed:
            return "send_no_peer"
        try:
            self._port.write(frame)
        except (self._serial_error, OSError) as exc:
            if "timeout" in type(exc).__name__.lower():
                return "send_errors"
            self._lost(f"serial device {self._device} lost: {exc}")
            return "send_errors"
        return ""

    def _drop(self) -> None:
        try:
            self._port.close()
        except Exception:
            pass

    def close(self) -> None:
        self.closed = True
        self._drop()


def open_link(url: str | MavlinkUrl, connect_timeout_s: float = 5.0) -> ByteLink:
    """The link ``url`` names (a string is parsed first); OSError with a message on failure."""
    u = parse_mavlink_url(url) if isinstance(url, str) else url
    if u.scheme == "udpin":
        return UdpLink((u.host, u.port), None, follow_sender=True)
    if u.scheme == "udpout":
        any_host = "::" if ":" in u.host else "0.0.0.0"
        loopback = u.host.startswith("127.") or u.host == "localhost"
        local = ("127.0.0.1", 0) if loopback else (any_host, 0)
        return UdpLink(local, (u.host, u.port), follow_sender=False)
    if u.scheme == "tcp":
        return TcpLink((u.host, u.port), listen=False, connect_timeout_s=connect_timeout_s)
    if u.scheme == "tcpin":
        return TcpLink((u.host, u.port), listen=True)
    return SerialLink(u.device, u.baud)
