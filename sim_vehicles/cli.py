"""`sim-vehicles` command line (placeholder until the MAVLink endpoint lands)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print("sim-vehicles: not implemented yet", file=sys.stderr)
    return 2
