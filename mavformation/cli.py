"""`mavformation` command line (filled in as subsystems land)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print("mavformation: no subcommands yet", file=sys.stderr)
    return 2
