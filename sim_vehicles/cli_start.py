"""``sim-vehicles --start-from-stdin``: the mission's t = 0 given by the launcher, on stdin.

The vehicles boot and hold their start state (in air: hovering in HOLD at the start position;
the scenario's disturbances off) with no mission start. The launcher, once every agent is
ready, writes one line on our stdin::

    {"start": {"lead_s": 2.0}}

and we take t = 0 at the first control step at least ``lead_s`` ahead of the vehicles' clock,
on the reported clock (``time_boot_ms``, whole milliseconds), set it as every vehicle's
``mission_start_s`` (the disturbances' schedule) and answer on stdout::

    {"mission_start_s": 7.34}

which the launcher hands to the agents (docs/mavlink.md, "Mission start"). Every vehicle of the
process steps together, so they share the one value. A second request is refused (one mission).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import threading
from collections.abc import Sequence
from typing import TextIO

from sim_vehicles.vehicle import SimVehicle
from sim_vehicles.vehicle_config import VehicleConfig

MAX_LEAD_S = 60.0


class StartRequestError(ValueError):
    """A stdin line that is not a start request (named in the message)."""


def add_start_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--start-from-stdin",
        action="store_true",
        help='hold the start state until {"start": {"lead_s": L}} arrives on stdin; then '
        't = 0 is the first step L s ahead, answered as {"mission_start_s": T} on stdout',
    )


def held(configs: Sequence[VehicleConfig]) -> list[VehicleConfig]:
    """The configs with no mission start yet: disturbances wait (mission time -inf)."""
    return [dataclasses.replace(c, mission_start_s=math.inf) for c in configs]


def parse_start_request(line: str) -> float:
    """The lead [s] of a start request line (StartRequestError otherwise)."""
    try:
        msg = json.loads(line)
        lead_s = msg["start"]["lead_s"]
    except (ValueError, KeyError, TypeError) as exc:
        want = '{"start": {"lead_s": L}}'
        raise StartRequestError(f"stdin: not {want}: {line.strip()!r}") from exc
    if isinstance(lead_s, bool) or not isinstance(lead_s, (int, float)):
        raise StartRequestError(f"stdin: start.lead_s must be a number, got {lead_s!r}")
    if not (math.isfinite(lead_s) and 0.0 <= lead_s <= MAX_LEAD_S):
        raise StartRequestError(
            f"stdin: start.lead_s must be in [0, {MAX_LEAD_S:g}] s, got {lead_s!r}"
        )
    return float(lead_s)


def mission_start_s(k: int, step_s: float, boot_age_s: float, lead_s: float) -> float:
    """t = 0 on the reported clock: step k + ceil(lead / step) (at least one step ahead), in
    whole milliseconds as time_boot_ms reports it (so an agent's state there reads exactly t)."""
    steps = max(1, math.ceil(lead_s / step_s - 1e-9))
    return round(((k + steps) * step_s + boot_age_s) * 1000.0) / 1000.0


def start_line(t0_s: float) -> str:
    return json.dumps({"mission_start_s": t0_s})


def start_vehicles(vehicles: Sequence[SimVehicle], lead_s: float) -> float:
    """Set every vehicle's mission start ``lead_s`` ahead of the first one's clock."""
    v0 = vehicles[0]
    t0 = mission_start_s(v0.k, v0.cfg.step_s, v0.cfg.boot_age_s, lead_s)
    for v in vehicles:  # an attribute store: the runner's thread reads cfg once per step
        v.cfg = dataclasses.replace(v.cfg, mission_start_s=t0)
    return t0


def serve_start(
    vehicles: Sequence[SimVehicle], stream: TextIO | None = None, out: TextIO | None = None
) -> threading.Thread:
    """Read start requests on ``stream`` (stdin) in a daemon thread; answer on ``out``."""
    src = sys.stdin if stream is None else stream
    dst = sys.stdout if out is None else out

    def serve() -> None:
        started = False
        for line in src:
            if not line.strip():
                continue
            try:
                lead_s = parse_start_request(line)
                if started:
                    raise StartRequestError("stdin: the mission has started already")
            except StartRequestError as exc:
                print(f"sim-vehicles: {exc}", file=sys.stderr, flush=True)
                continue
            started = True
            dst.write(start_line(start_vehicles(vehicles, lead_s)) + "\n")
            dst.flush()

    t = threading.Thread(target=serve, name="start-from-stdin", daemon=True)
    t.start()
    return t


__all__ = ["StartRequestError", "add_start_flag", "held", "mission_start_s",
           "parse_start_request", "serve_start", "start_line", "start_vehicles"]  # fmt: skip
