"""Seeded randomized formations (docs/sweeps.md): the same seed always gives the same scenario.

A grid of n vehicles (spacing s, columns ceil(sqrt n)) flies at ``speed_m_s`` along +x, with a
probability of a constant-rate turn that adds up to ``turn_deg`` by the end of the flight. Every
pair whose slots are within ``rule_radius_m`` gets the collision rule both ways (D = [d, d, 0],
active from t = 0: the vehicles start in their slots). One or two vehicles are pushed toward one
of their rule neighbours (the direction of that neighbour's slot in the world at the push's
start) by a step, ramp or gust of ``push_n``; the last push ends at least ``recovery_window_s``
plus 1 s before the end, so that recovery can be judged.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import tomli_w

from mavformation.core.formation import VirtualStructure
from mavformation.scenario.load import loads_scenario
from mavformation.scenario.schema import Scenario
from mavformation.sweep.spec import RandomFormations

HEIGHT_M = 3.0
FIRST_PUSH_S = 4.0  # the formation has flown a while before the first push


def grid_slots(n: int, spacing_m: float) -> list[tuple[float, float]]:
    """Offsets (x along travel, y left) of an n-vehicle grid, vehicle 1 at the front left."""
    cols = math.ceil(math.sqrt(n))
    return [(-(i // cols) * spacing_m, (i % cols - (cols - 1) / 2) * spacing_m) for i in range(n)]


def random_scenario_doc(seed: int, r: RandomFormations, recovery_window_s: float) -> dict[str, Any]:
    """The scenario document (TOML tables as dicts) of ``seed``."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(r.vehicles[0], r.vehicles[1] + 1))
    spacing = float(rng.uniform(*r.spacing_m))
    slots = grid_slots(n, spacing)
    trajectory: dict[str, Any] = {"origin_enu_m": [0.0, 0.0, HEIGHT_M], "speed_m_s": r.speed_m_s}
    turn_desc = "straight"
    if rng.uniform() < r.turn_probability:
        turn_start = float(rng.uniform(5.0, 12.0))
        turn_deg = float(rng.uniform(*r.turn_deg))
        trajectory["turn_start_s"] = round(turn_start, 3)
        trajectory["yaw_rate_rad_s"] = math.radians(turn_deg) / (r.duration_s - turn_start)
        turn_desc = f"{turn_deg:+.0f} deg turn from {turn_start:.1f} s"
    vehicles = []
    rules: dict[int, list[int]] = {}
    for i, (x, y) in enumerate(slots):
        near = [
            j + 1
            for j, (xj, yj) in enumerate(slots)
            if j != i and math.hypot(x - xj, y - yj) <= r.rule_radius_m
        ]
        rules[i + 1] = near
        vehicles.append(
            {
                "vehicle_id": i + 1,
                "start_enu_m": [round(x, 4), round(y, 4), HEIGHT_M],
                "collision": [{"neighbour_id": j, "d_m": [r.d_m, r.d_m, 0.0]} for j in near],
            }
        )
    doc: dict[str, Any] = {
        "name": f"random_{seed}",
        "duration_s": r.duration_s,
        "settle_time_s": min(8.0, r.duration_s / 2),
        "start": "air",
        "protection_radius_m": 0.3,
        "controller": {
            "collision_axes": r.collision_axes,
            "neighbour_prediction": r.neighbour_prediction,
        },
        "formation": {
            "trajectory": trajectory,
            "slots": [
                {"vehicle_id": i + 1, "offset_m": [round(x, 4), round(y, 4), 0.0]}
                for i, (x, y) in enumerate(slots)
            ],
        },
        "vehicles": vehicles,
    }
    structure = VirtualStructure(_load(doc, seed).formation)
    candidates = [vid for vid, near in rules.items() if near]
    k = min(int(rng.integers(r.pushed[0], r.pushed[1] + 1)), len(candidates))
    pushed = [int(v) for v in rng.choice(candidates, size=k, replace=False)] if k else []
    latest_end = r.duration_s - recovery_window_s - 1.0
    disturbances = []
    for vid in pushed:
        dur = float(rng.uniform(*r.push_duration_s))
        if latest_end - dur <= FIRST_PUSH_S:
            continue  # the flight is too short for this push and its recovery
        start = float(rng.uniform(FIRST_PUSH_S, latest_end - dur))
        target = int(rng.choice(rules[vid]))
        _, psi = structure.pose(np.array([start]))
        (xi, yi), (xj, yj) = slots[vid - 1], slots[target - 1]
        c, s = math.cos(float(psi[0])), math.sin(float(psi[0]))
        dx, dy = xj - xi, yj - yi  # toward the neighbour's slot, rotated into the world
        wx, wy = c * dx - s * dy, s * dx + c * dy
        norm = math.hypot(wx, wy)
        mag = float(rng.uniform(*r.push_n))
        kind = str(rng.choice(list(r.push_kinds)))
        d: dict[str, Any] = {
            "vehicle_id": vid,
            "kind": kind,
            "force_enu_n": [round(mag * wx / norm, 4), round(mag * wy / norm, 4), 0.0],
            "start_s": round(start, 3),
            "end_s": round(start + dur, 3),
        }
        if kind == "ramp":
            d["ramp_s"] = round(dur / 2, 3)
        elif kind == "gust":
            d["frequency_hz"] = 0.5
        disturbances.append(d)
    if disturbances:
        doc["disturbances"] = disturbances
    pushes = ", ".join(
        f"{d['vehicle_id']} {d['kind']} {math.hypot(*d['force_enu_n'][:2]):.2f} N"
        for d in disturbances
    )
    doc["description"] = (
        f"seed {seed}: {n} vehicles {spacing:.2f} m apart, {turn_desc}; pushes: {pushes or 'none'}"
    )
    return doc


def _load(doc: dict[str, Any], seed: int) -> Scenario:
    return loads_scenario(tomli_w.dumps(doc), f"<random seed {seed}>")


def random_scenario_text(seed: int, r: RandomFormations, recovery_window_s: float) -> str:
    """The TOML text of seed ``seed``'s scenario (validated by the scenario loader)."""
    doc = random_scenario_doc(seed, r, recovery_window_s)
    _load(doc, seed)
    return tomli_w.dumps(doc)
