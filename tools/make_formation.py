"""Write a large-formation scenario: grid, V or ring of N vehicles, a straight leg and a turn.

    .venv/bin/python tools/make_formation.py --shape grid --count 30 --out grid_30.toml

Neighbour selection (bounded cost): vehicle i gets a collision rule against every j whose slot
lies within --radius of its own. Slots are fixed in the structure's frame, so slot distances do
not change as the structure turns and the selection made here stays the right one in flight.
Rules use D = [d, d, 0] with collision_axes = "dominant" (docs/scenarios.md): each pair is kept
apart along the world axis on which it is farthest apart, so the rule holds through the turn;
and neighbour_prediction = "constant_velocity", since the paper's held neighbour would block a
vehicle following another along a constrained axis.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path


def slots(shape: str, n: int, spacing: float) -> list[tuple[float, float]]:
    """Offsets (x along travel, y left) in the structure's frame, vehicle 1 at the front/centre."""
    if shape == "grid":
        cols = math.ceil(math.sqrt(n))
        return [(-(i // cols) * spacing, (i % cols - (cols - 1) / 2) * spacing) for i in range(n)]
    if shape == "v":
        out = [(0.0, 0.0)]
        k = 1
        while len(out) < n:
            out.append((-k * spacing * 0.8, k * spacing * 0.8))
            if len(out) < n:
                out.append((-k * spacing * 0.8, -k * spacing * 0.8))
            k += 1
        return out
    if shape == "ring":
        r = max(spacing * n / (2 * math.pi), spacing)
        return [
            (r * math.cos(2 * math.pi * i / n), r * math.sin(2 * math.pi * i / n)) for i in range(n)
        ]
    raise ValueError(f"--shape: must be grid, v or ring, got {shape!r}")


def scenario_text(args: argparse.Namespace) -> str:
    pts = slots(args.shape, args.count, args.spacing)
    h = 3.0
    turn_rate = math.radians(args.turn_deg) / args.turn_s
    lines = [
        f"# {args.shape} of {args.count} vehicles, {args.spacing} m apart: {args.straight_s} s",
        f"# straight at {args.speed} m/s, then a {args.turn_deg} deg turn over {args.turn_s} s.",
        f"# Written by tools/make_formation.py (radius {args.radius} m, D = {args.d} m).",
        f'name = "{args.shape}_{args.count}"',
        f"duration_s = {args.straight_s + args.turn_s + 2.0}",
        "settle_time_s = 4.0",  # the vehicles start at rest under a structure at speed
        'start = "air"',
        "protection_radius_m = 0.3",
        "",
        "[controller]",
        'collision_axes = "dominant"',
        # The paper holds a neighbour where it was measured; in a formation that travels along
        # a constrained axis that blocks the vehicles behind (docs/scenarios.md).
        'neighbour_prediction = "constant_velocity"',
        "",
        "[formation.trajectory]",
        f"origin_enu_m = [0.0, 0.0, {h}]",
        f"speed_m_s = {args.speed}",
        f"yaw_rate_rad_s = {turn_rate:.6f}",
        f"turn_start_s = {args.straight_s}",
        "",
    ]
    for i, (x, y) in enumerate(pts):
        lines += [
            "[[formation.slots]]",
            f"vehicle_id = {i + 1}",
            f"offset_m = [{x:.4f}, {y:.4f}, 0.0]",
        ]
    lines.append("")
    for i, (x, y) in enumerate(pts):
        lines += [
            "[[vehicles]]",
            f"vehicle_id = {i + 1}",
            f"start_enu_m = [{x:.4f}, {y:.4f}, {h}]",
        ]
        for j, (xj, yj) in enumerate(pts):
            if j != i and math.hypot(x - xj, y - yj) <= args.radius:
                lines += [
                    "[[vehicles.collision]]",
                    f"neighbour_id = {j + 1}",
                    f"d_m = [{args.d}, {args.d}, 0.0]",
                ]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", choices=("grid", "v", "ring"), required=True)
    ap.add_argument("--count", type=int, required=True)
    ap.add_argument("--spacing", type=float, default=2.0, help="m between neighbouring slots")
    ap.add_argument("--d", type=float, default=1.0, help="safety distance D per axis, m")
    ap.add_argument("--radius", type=float, default=3.0, help="neighbour-selection radius, m")
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--straight-s", type=float, default=8.0)
    ap.add_argument("--turn-deg", type=float, default=45.0)
    ap.add_argument("--turn-s", type=float, default=10.0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    if args.count < 2:
        ap.error("--count: must be >= 2")
    Path(args.out).write_text(scenario_text(args))
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
