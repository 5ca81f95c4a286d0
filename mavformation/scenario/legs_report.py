"""A run's legs (core/legs.py): when each agent began each leg (``legs.json``) and whether every
leg was reached.

"Reached": at some sample of the leg, after its slot ramp and before the next leg began, every
vehicle was within ``tol_m`` (3-D) of its slot reference at once. The slot reference after the
ramp is the telemetry's ref columns (the ramp is over), so this is read from telemetry.csv and
legs.json alone. A leg whose ramp does not end within the leg (or the flight) is not reached.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from mavformation.core.leg_reference import LegReference
from mavformation.scenario.report import Track
from mavformation.scenario.schema import Scenario

LEGS_FILE = "legs.json"


class _HasLegs(Protocol):
    @property
    def structure(self) -> object: ...


def write_leg_history(out_dir: Path, scenario: Scenario, agents: Mapping[int, _HasLegs]) -> Path:
    """``legs.json``: the legs' names and, per vehicle, [leg, mission time it began] pairs."""
    doc = {
        "legs": [leg.name for leg in scenario.legs],
        "began_s": {
            str(vid): [[k, round(t, 3)] for k, t in a.structure.history]
            for vid, a in agents.items()
            if isinstance(a.structure, LegReference)
        },
    }
    path = out_dir / LEGS_FILE
    path.write_text(json.dumps(doc, indent=None) + "\n")
    return path


def read_leg_history(run_dir: Path) -> dict[int, list[tuple[int, float]]]:
    doc = json.loads((run_dir / LEGS_FILE).read_text())
    return {int(v): [(int(k), float(t)) for k, t in h] for v, h in doc["began_s"].items()}


def leg_metrics(
    scenario: Scenario,
    tracks: Mapping[int, Track],
    history: Mapping[int, list[tuple[int, float]]],
    tol_m: float,
) -> dict[str, Any]:
    """``legs_reached`` (how many legs were reached, of ``legs_total``), per leg its worst
    vehicle's smallest simultaneous error (``leg_error_m``), and ``legs_agreed``: every agent
    began the same legs at the same step."""
    n_legs = len(scenario.legs)
    agreed = len({tuple(h) for h in history.values()}) == 1
    n = min(len(tr.t_s) for tr in tracks.values())
    grid = next(iter(tracks.values())).t_s[:n]
    err = np.stack([np.linalg.norm(tr.pos[:n] - tr.ref[:n], axis=1) for tr in tracks.values()]).max(
        axis=0
    )
    # The leg spans of the latest agent to begin each leg (every agent's, when they agree).
    began: dict[int, float] = {}
    for h in history.values():
        for k, t in h:
            began[k] = max(began.get(k, -math.inf), t)
    errors: list[float | None] = []
    for k in range(n_legs):
        if k not in began:
            errors.append(None)
            continue
        end = min((t for j, t in began.items() if j > k), default=math.inf)
        span = (grid >= began[k] + scenario.legs[k].ramp_s) & (grid < end)
        errors.append(round(float(err[span].min()), 4) if span.any() else None)
    reached = sum(e is not None and e <= tol_m for e in errors)
    return {
        "legs_total": n_legs,
        "legs_reached": reached,
        "legs_agreed": agreed,
        "leg_error_m": errors,
    }
