"""How an agent's bus joins Zenoh: session configs (peer/client, endpoints, JSON5 files).

Multicast scouting is always off: every endpoint is explicit (loopback tests, routers across hosts).
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import zenoh

from mavformation.agent.ports import NeighbourBusError

Mode = Literal["peer", "client"]


class BusError(NeighbourBusError):
    """The bus could not be opened or used (message names the endpoints)."""


@dataclass(frozen=True)
class ZenohSessionConfig:
    """How an agent's bus joins Zenoh.

    mode: "peer" (loopback default: agents mesh directly) or "client" (through a router).
    listen: endpoints to listen on, e.g. "tcp/127.0.0.1:7448" (peers only; none by default).
    connect: endpoints to connect to (other peers, or the router for clients).
    config_file: optional json5 file loaded first; the fields above and the forced settings
        (multicast scouting off) are applied on top of it.
    """

    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client"):
            raise ValueError(f"mode must be 'peer' or 'client', got {self.mode!r}")
        for field_name in ("listen", "connect"):
            eps = getattr(self, field_name)
            if isinstance(eps, str) or not isinstance(eps, tuple | list):
                raise ValueError(f"{field_name} must be a list of endpoints, got {eps!r}")
            object.__setattr__(self, field_name, tuple(eps))  # lists from TOML are fine
            for ep in eps:
                _check_endpoint(field_name, ep)
        if self.mode == "client" and self.listen:
            raise ValueError(f"a client session does not listen; got listen={self.listen}")
        if self.mode == "client" and not self.connect and self.config_file is None:
            raise ValueError("a client session needs connect endpoints (the router)")

    def to_zenoh_config(self) -> zenoh.Config:
        """A zenoh.Config with explicit endpoints and multicast scouting off."""
        return build_zenoh_config(self.mode, self.listen, self.connect, self.config_file)


def _check_endpoint(field_name: str, ep: object) -> None:
    if not isinstance(ep, str) or "/" not in ep or ep.startswith("/") or ep.endswith("/"):
        raise ValueError(f"{field_name} endpoint must look like 'tcp/127.0.0.1:7447', got {ep!r}")


def build_zenoh_config(
    mode: str, listen: Sequence[str], connect: Sequence[str], config_file: str | None = None
) -> zenoh.Config:
    """A zenoh.Config for ``mode`` with exactly these endpoints and multicast scouting off.

    Empty ``listen`` means "listen nowhere" (zenoh's own peer default would be every interface).
    With a ``config_file``, its listen/connect are kept when the corresponding argument is empty.
    """
    if config_file is not None:
        try:
            cfg = zenoh.Config.from_file(config_file)
        except Exception as exc:  # zenoh raises ZError or OSError-like errors
            msg = f"cannot load zenoh config file {config_file!r}: {zenoh_error_text(exc)}"
            raise BusError(msg) from exc
    else:
        cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if listen or config_file is None:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect or config_file is None:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return cfg


def mesh_peer_configs(listen_endpoints: Sequence[str]) -> list[ZenohSessionConfig]:
    """Peer configs for a full mesh: agent i listens on endpoint i and connects to all others."""
    eps = tuple(listen_endpoints)
    return [
        ZenohSessionConfig(mode="peer", listen=(ep,), connect=tuple(e for e in eps if e != ep))
        for ep in eps
    ]


def loopback_peer_configs(n: int, base_port: int = 7450) -> list[ZenohSessionConfig]:
    """Mesh configs for n agents on 127.0.0.1: agent i listens on tcp/127.0.0.1:<base_port+i>."""
    if n < 1 or not 1 <= base_port <= 65535 - n + 1:
        raise ValueError(
            f"need n >= 1 and ports base_port..base_port+n-1 valid, got {n}, {base_port}"
        )
    return mesh_peer_configs([f"tcp/127.0.0.1:{base_port + i}" for i in range(n)])


def zenoh_error_text(exc: BaseException) -> str:
    """A zenoh error's message without the Rust source locations it carries."""
    return str(exc).split(" at /", 1)[0].strip()


def open_session(cfg: ZenohSessionConfig) -> zenoh.Session:
    """A Zenoh session for ``cfg`` (a bus's own, or one several buses of an agent host share);
    BusError naming the endpoints."""
    try:
        return zenoh.open(cfg.to_zenoh_config())
    except zenoh.ZError as exc:
        where = f"listen={list(cfg.listen)}, connect={list(cfg.connect)}, file={cfg.config_file!r}"
        msg = f"cannot open zenoh {cfg.mode} session ({where}): {zenoh_error_text(exc)}"
        raise BusError(msg) from exc


def close_session(session: zenoh.Session, timeout_s: float = 3.0) -> None:
    """Close ``session`` in a worker thread, waiting at most ``timeout_s`` (zenoh can hang)."""
    worker = threading.Thread(target=session.close, name="zenoh-session-close", daemon=True)
    worker.start()
    worker.join(timeout_s)
    if worker.is_alive():
        logging.getLogger(__name__).warning("zenoh session did not close within %.1f s", timeout_s)
