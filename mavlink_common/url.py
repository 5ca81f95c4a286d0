"""MAVLink connection URLs, in MAVSDK's syntax (docs/connections.md).

    udpin://[host]:port        bind here; answer whoever sends (PX4 SITL's API links)
    udpout://host:port         send to host:port from an ephemeral port; read its answers
    tcp://host:port            connect to a TCP server (ArduPilot SITL's 5760); alias tcpout://
    tcpin://[host]:port        listen for one TCP client at a time
    serial:///dev/ttyACM0[:baud]   a serial device (USB, telemetry radio, pseudo-terminal)

An empty host of udpin/tcpin means every interface (0.0.0.0), as in MAVSDK. IPv6 hosts go in
brackets (``udpin://[::1]:14540``). Pure: standard library only.
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

Scheme = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]
SCHEMES: tuple[str, ...] = ("udpin", "udpout", "tcp", "tcpout", "tcpin", "serial")
DEFAULT_BAUD = 57600
_LABEL = r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
_HOSTNAME = re.compile(rf"^(?=.{{1,253}}$){_LABEL}(\.{_LABEL})*$")


@dataclass(frozen=True)
class MavlinkUrl:
    """A parsed connection URL. ``host``/``port`` for udp/tcp, ``device``/``baud`` for serial."""

    scheme: Scheme
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def is_network(self) -> bool:
        return self.scheme != "serial"

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


def parse_mavlink_url(text: str) -> MavlinkUrl:
    """Parse ``text``; ValueError naming the URL and the rule it breaks."""

    def bad(rule: str) -> ValueError:
        return ValueError(f"connection URL {text!r}: {rule}")

    scheme, sep, rest = text.partition("://")
    if not sep:
        raise bad(f"must look like SCHEME://..., with SCHEME one of {', '.join(SCHEMES)}")
    scheme = scheme.lower()
    if scheme not in SCHEMES:
        raise bad(f"unknown scheme {scheme!r} (one of {', '.join(SCHEMES)})")
    if scheme == "serial":
        return _serial(rest, bad)
    host, port = _host_port(rest, bad)
    if scheme in ("udpout", "tcp", "tcpout") and not host:
        raise bad(f"{scheme}:// needs a host to send to (e.g. {scheme}://127.0.0.1:{port})")
    if not host:
        host = "0.0.0.0"
    kind: Scheme = "tcp" if scheme == "tcpout" else scheme  # type: ignore[assignment]
    return MavlinkUrl(kind, host=host, port=port)


def _host_port(rest: str, bad: Callable[[str], ValueError]) -> tuple[str, int]:
    if "/" in rest or "?" in rest:
        raise bad("a network URL is HOST:PORT only (no path or query)")
    if rest.startswith("["):
        host, sep, port_s = rest[1:].partition("]:")
        if not sep:
            raise bad("an IPv6 host must be written [ADDR]:PORT")
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise bad(f"{host!r} is not an IPv6 address") from None
    else:
        host, sep, port_s = rest.rpartition(":")
        if not sep:
            raise bad("needs a port: HOST:PORT, or :PORT for every interface")
        if host and not _valid_host(host):
            raise bad(f"{host!r} is not an IPv4 address or host name")
    if not (port_s.isascii() and port_s.isdigit()) or not 1 <= int(port_s) <= 65535:
        raise bad(f"port must be a number in 1..65535, got {port_s!r}")
    return host, int(port_s)


def _valid_host(host: str) -> bool:
    try:
        ipaddress.IPv4Address(host)
        return True
    except ValueError:
        return not host.replace(".", "").isdigit() and bool(_HOSTNAME.match(host))


def _serial(rest: str, bad: Callable[[str], ValueError]) -> MavlinkUrl:
    if not rest.startswith("/"):
        raise bad("a serial URL names an absolute device path: serial:///dev/ttyACM0:57600")
    device, sep, baud_s = rest.rpartition(":")
    if not sep:
        device, baud_s = rest, str(DEFAULT_BAUD)
    if not (baud_s.isascii() and baud_s.isdigit()) or not 50 <= int(baud_s) <= 12_000_000:
        raise bad(f"baud must be a number in 50..12000000, got {baud_s!r}")
    if device in ("", "/") or device.endswith("/"):
        raise bad(f"{device!r} is not a device path")
    return MavlinkUrl("serial", device=device, baud=int(baud_s))
