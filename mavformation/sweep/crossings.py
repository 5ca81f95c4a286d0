"""Seeded formation changes where vehicles cross (docs/sweeps.md, "Crossings"): the same seed
always gives the same scenario.

n vehicles fly line abreast (``spacing_m`` apart, vehicle i at slot i), then line abreast in a
random order with at least one pair swapped (vehicles must pass each other on the line), then a
column in another random order. Each change waits until every vehicle has been within
``settle_tolerance_m`` of its slot for ``settle_hold_s`` (``"when_settled"``, core/legs.py). The
structure hovers or flies straight at ``speed_m_s`` (chosen per seed). Every pair has the
half-space rule both ways (D = [d, d, 0]), with the deadlock rule and altitude first.

The slot ramp of a change whose largest slot move is |Delta rho| lasts
ramp_s = max(ramp_min_s, sqrt(6 |Delta rho| / (a_share g tan(phi_max)))): the smoothstep's peak
acceleration 6 |Delta rho| / ramp_s^2 (core/legs.py) is then ``a_share`` of the lateral
authority g tan(phi_max) of the paper's 10 deg cone, leaving the rest for the avoidance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import tomli_w

from mavformation.scenario.load import loads_scenario

HEIGHT_M = 3.0
G_M_S2 = 9.81
PHI_MAX_DEG = 10.0  # MpcConfig's default, the paper's
LEG_BUDGET_S = 14.0  # per change beyond its ramp: settling, the hold, and the deadlock rule's turns
END_MARGIN_S = 4.0  # the last leg's slots held this long before the flight ends


@dataclass(frozen=True)
class CrossingFormations:
    """The crossing generator's ranges; [lo, hi] pairs are inclusive."""

    seeds: tuple[int, int] = (1, 200)
    vehicles: tuple[int, int] = (3, 10)
    spacing_m: tuple[float, float] = (1.5, 2.0)
    d_m: float = 1.0
    speeds_m_s: tuple[float, ...] = (0.0, 0.5)  # the structure's speed, one drawn per seed
    settle_tolerance_m: float = 0.1
    settle_hold_s: float = 1.0
    ramp_min_s: float = 4.0
    a_share: float = 0.5  # share of the lateral authority the slot ramp may use

    def __post_init__(self) -> None:
        lo, hi = self.seeds
        if not (0 <= lo <= hi <= 2**32 - 1):
            raise ValueError("seeds: must be [first, last] with 0 <= first <= last <= 2^32 - 1")
        if not (2 <= self.vehicles[0] <= self.vehicles[1] <= 50):
            raise ValueError("vehicles: must be [low, high] with 2 <= low <= high <= 50")
        if not (self.spacing_m[0] <= self.spacing_m[1] and self.spacing_m[0] > self.d_m):
            raise ValueError(
                f"spacing_m: must be [low, high] with d_m ({self.d_m:g}) < low <= high"
            )
        if not self.speeds_m_s or any(not (math.isfinite(v) and v >= 0) for v in self.speeds_m_s):
            raise ValueError("speeds_m_s: a non-empty list of speeds >= 0")
        for name in ("d_m", "settle_tolerance_m", "ramp_min_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.settle_hold_s) and self.settle_hold_s >= 0):
            raise ValueError(f"settle_hold_s: must be finite and >= 0, got {self.settle_hold_s!r}")
        if not 0.0 < self.a_share <= 1.0:
            raise ValueError(f"a_share: must be in (0, 1], got {self.a_share!r}")


def _crossing_permutation(rng: np.random.Generator, n: int) -> list[int]:
    """A random order of 0..n-1 that is not the identity (some pair must cross)."""
    while True:
        p = [int(i) for i in rng.permutation(n)]
        if p != list(range(n)):
            return p


def crossing_scenario_doc(seed: int, c: CrossingFormations) -> dict[str, Any]:
    """The scenario document (TOML tables as dicts) of ``seed``."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(c.vehicles[0], c.vehicles[1] + 1))
    s = float(rng.uniform(*c.spacing_m))
    speed = float(rng.choice(np.asarray(c.speeds_m_s)))
    line = [(0.0, (i - (n - 1) / 2) * s) for i in range(n)]  # left to right: slot i at y_i
    column = [(-i * s, 0.0) for i in range(n)]
    order2 = _crossing_permutation(rng, n)  # vehicle v takes line slot order2[v]
    order3 = [int(i) for i in rng.permutation(n)]
    shapes = [
        ("line abreast", [line[v] for v in range(n)]),
        ("line abreast, shuffled", [line[order2[v]] for v in range(n)]),
        ("column", [column[order3[v]] for v in range(n)]),
    ]
    a_lat = c.a_share * G_M_S2 * math.tan(math.radians(PHI_MAX_DEG))
    legs: list[dict[str, Any]] = []
    duration = END_MARGIN_S
    for k, (name, offs) in enumerate(shapes):
        slots = [
            {"vehicle_id": v + 1, "offset_m": [round(x, 4), round(y, 4), 0.0]}
            for v, (x, y) in enumerate(offs)
        ]
        leg: dict[str, Any] = {"name": name, "slots": slots}
        if k > 0:
            prev = shapes[k - 1][1]
            move = max(math.dist(a, b) for a, b in zip(prev, offs, strict=True))
            ramp = max(c.ramp_min_s, math.sqrt(6.0 * move / a_lat))
            leg |= {
                "start": "when_settled",
                "settle_tolerance_m": c.settle_tolerance_m,
                "settle_hold_s": c.settle_hold_s,
                "ramp_s": round(ramp, 3),
            }
            duration += ramp + LEG_BUDGET_S + c.settle_hold_s
        else:
            leg["ramp_s"] = 1.0  # leg 0 starts in its slots: nothing to ramp
            duration += 1.0 + c.settle_hold_s
        legs.append(leg)
    vehicles = [
        {
            "vehicle_id": v + 1,
            "start_enu_m": [line[v][0], round(line[v][1], 4), HEIGHT_M],
            "collision": [
                {"neighbour_id": u + 1, "d_m": [c.d_m, c.d_m, 0.0]} for u in range(n) if u != v
            ],
        }
        for v in range(n)
    ]
    perm = ",".join(str(order2[v] + 1) for v in range(n))
    return {
        "name": f"crossings_{seed}",
        "description": (
            f"seed {seed}: {n} vehicles {s:.2f} m apart at {speed:g} m/s: line abreast, "
            f"shuffled (vehicle i to slot [{perm}][i]), column"
        ),
        "duration_s": round(duration, 1),
        "settle_time_s": 1.0,
        "start": "air",
        "protection_radius_m": 0.3,
        "controller": {
            "separation_rule": "halfspace",
            "neighbour_prediction": "constant_velocity",
            "altitude_band_m": 0.2,
        },
        "formation": {
            "trajectory": {"origin_enu_m": [0.0, 0.0, HEIGHT_M], "speed_m_s": speed},
        },
        "legs": legs,
        "vehicles": vehicles,
    }


def crossing_scenario_text(seed: int, c: CrossingFormations) -> str:
    """The TOML text of seed ``seed``'s scenario (validated by the scenario loader)."""
    text = tomli_w.dumps(crossing_scenario_doc(seed, c))
    loads_scenario(text, f"<crossings seed {seed}>")
    return text
