"""Reading a run directory (mavformation/scenario/offline.py, mavformation/launch/collect.py):
telemetry rows and tracks, two runs compared row by row, and an agent's log lines."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

POS = ("x_m", "y_m", "z_m")
TRACK_COLS = ("t_s", "x_m", "y_m", "z_m", "ref_x_m", "ref_y_m", "ref_z_m")


def read_rows(path: Path) -> dict[tuple[str, int], np.ndarray]:
    """telemetry.csv rows keyed by (t_s as written, vehicle) -> ENU position (3,)."""
    rows: dict[tuple[str, int], np.ndarray] = {}
    with path.open(newline="") as fh:
        for r in csv.DictReader(fh):
            rows[(r["t_s"], int(r["vehicle"]))] = np.array([float(r[k]) for k in POS])
    return rows


def read_tracks(path: Path) -> dict[int, np.ndarray]:
    """Per vehicle (T, 7): t, position, reference (ENU), in file order."""
    out: dict[int, list[list[float]]] = {}
    with path.open(newline="") as fh:
        for r in csv.DictReader(fh):
            out.setdefault(int(r["vehicle"]), []).append([float(r[k]) for k in TRACK_COLS])
    return {k: np.array(v) for k, v in sorted(out.items())}


def compare_runs(a: Path, b: Path) -> tuple[float, set[tuple[str, int]]]:
    """(max |position difference| over the common rows [m], rows present in only one)."""
    ra, rb = read_rows(a), read_rows(b)
    only = set(ra) ^ set(rb)
    common = set(ra) & set(rb)
    diff = max(float(np.max(np.abs(ra[k] - rb[k]))) for k in common) if common else math.inf
    return diff, only


@dataclass
class AgentLog:
    ready: list[dict[str, Any]] = field(default_factory=list)  # mavformation/launch/readiness.py
    status: list[dict[str, Any]] = field(default_factory=list)
    done: dict[str, Any] | None = None
    bus: dict[str, int] | None = None
    text: list[str] = field(default_factory=list)


def read_agent_log(path: Path, vehicle: int | None = None) -> AgentLog:
    """An agent's log; ``vehicle``: that agent's JSON lines only (a host's log holds several)."""
    log = AgentLog()
    for line in path.read_text(errors="replace").splitlines():
        s = line.strip()
        if s.startswith("{"):
            try:
                msg = json.loads(s)
            except json.JSONDecodeError:
                log.text.append(s)
                continue
            if vehicle is not None and msg.get("vehicle") != vehicle:
                continue
            if "ready" in msg:
                log.ready.append(msg)
            elif msg.get("done"):
                log.done = msg
            elif "bus" in msg:
                log.bus = msg["bus"]
            elif "t_s" in msg:
                log.status.append(msg)
        else:
            log.text.append(s)
    return log
