"""What the subcommands share: exit status of a config error, profile names, --set items."""

from __future__ import annotations

import argparse

from mavformation.scenario.load import profile_overrides
from mavformation.scenario.vehicle_keys import PROFILE_NAMES

EXIT_CONFIG = 2


PROFILES = PROFILE_NAMES


def scenario_overrides(args: argparse.Namespace) -> list[str]:
    """``--profile``'s --set items, then the command line's own (which win)."""
    items = list(profile_overrides(args.profile)) if getattr(args, "profile", None) else []
    return items + list(args.set)


def positive_int(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"an integer >= 1, got {text!r}") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"an integer >= 1, got {k}")
    return k
