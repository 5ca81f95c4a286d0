"""The one readiness protocol of every process the launcher starts: a JSON line on stdout.

A child is ready when it prints one line ``{"ready": ROLE, ...}`` on its stdout, ROLE naming
what it is (``"sim-vehicles"``, ``"agent"``, ``"router"``, ``"relay"``) and the other keys what
it offers (its vehicle ids, its listen addresses). An agent host prints one line per vehicle it
serves, each with ``"vehicle": ID``. Ready means the process holds its sockets (vehicles, relay,
router) or has reached its vehicle and opened its Zenoh session (agent): a launcher may then
start what depends on it. An agent started with ``--start-from-stdin`` (the launcher's real-time
sim-vehicles swarms) says it later, once it awaits t = 0: then the launcher gives the start
(mavformation/launch/start.py).

    {"ready": "sim-vehicles", "vehicles": [1, 2, 3]}
    {"ready": "agent", "vehicle": 2}
    {"ready": "relay", "listen": "127.0.0.1:14640", "forward": "127.0.0.1:14540"}
    {"ready": "router", "listen": ["tcp/127.0.0.1:7447"]}
"""

from __future__ import annotations

import json
import sys
from typing import Any, TextIO

READY_KEY = "ready"


def ready_line(role: str, **info: Any) -> str:
    """The ready line of ``role`` (no newline): ``{"ready": role, **info}``."""
    if not role:
        raise ValueError("readiness: role must be a non-empty string")
    if READY_KEY in info:
        raise ValueError(f"readiness: {READY_KEY!r} is the role, not an info key")
    return json.dumps({READY_KEY: role, **info})


def emit_ready(role: str, stream: TextIO | None = None, **info: Any) -> None:
    """Print the ready line of ``role`` on ``stream`` (stdout) and flush it."""
    out = sys.stdout if stream is None else stream
    out.write(ready_line(role, **info) + "\n")
    out.flush()


def parse_ready(line: str) -> dict[str, Any] | None:
    """The message of a ready line, or None for any other line."""
    s = line.strip()
    if not s.startswith("{"):
        return None
    try:
        msg = json.loads(s)
    except json.JSONDecodeError:
        return None
    if not isinstance(msg, dict) or not isinstance(msg.get(READY_KEY), str):
        return None
    return msg


__all__ = ["READY_KEY", "emit_ready", "parse_ready", "ready_line"]
