"""Formation legs (docs/scenarios.md, "Legs"): a sequence of slot sets flown one after another.

A leg is a slot set (one offset per vehicle in the structure's frame, as eqs (40)-(42)), an
optional change of the structure's motion, and the condition that starts it:

- ``start = "at_time"``: at mission time ``start_s`` (deterministic from the mission clock, so
  every agent switches at the same step without talking);
- ``start = "when_settled"``: once every vehicle has been within ``settle_tolerance_m`` (3-D) of
  its slot of the leg before for ``settle_hold_s``. Each agent publishes its leg index and a
  latched "settled" flag with its state (docs/zenoh.md, payload v2); an agent moves on when every
  other vehicle reports itself settled in the same leg, or is already in a later one
  (core/leg_reference.py).

On a change the slot offsets move from the old to the new ones over ``ramp_s`` along the
smoothstep s(x) = 3x^2 - 2x^3 (x = (t - t_leg) / ramp_s): offset and its rate are continuous, so
the MPC's reference never steps. An offset change |Delta rho| then needs at most
1.5 |Delta rho| / ramp_s of speed and 6 |Delta rho| / ramp_s^2 of acceleration (at x = 0, 1)
beyond the structure's own.

Validation raises ``ValueError("<key path>: <rule>")`` in the file's vocabulary
(``legs[2].start_s: ...``); the scenario loader adds the file name.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from mavformation.core.params import FormationSlot

LegStart = Literal["at_time", "when_settled"]
LEG_STARTS: tuple[LegStart, ...] = ("at_time", "when_settled")


def smoothstep(x: float) -> float:
    """3x^2 - 2x^3 on [0, 1], clipped outside: the slot ramp's blend (zero slope at both ends)."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class LegTrajectory:
    """How the structure moves during a leg; a field left out keeps the previous leg's value.

    The structure's position and heading are continuous across legs: a leg starts where the
    previous one is at its start, heading as it heads then (a heading jump would rotate every
    offset at once, a step in the references)."""

    speed_m_s: float | None = None  # lambda of (39) during this leg, >= 0
    yaw_rate_rad_s: float | None = None  # constant turn rate from the leg's start (0: straight)
    climb_rate_m_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "yaw_rate_rad_s", "climb_rate_m_s"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise ValueError(f"{name}: must be finite, got {v!r}")
        if self.speed_m_s is not None and self.speed_m_s < 0.0:
            raise ValueError(f"speed_m_s: must be >= 0, got {self.speed_m_s!r}")


@dataclass(frozen=True)
class Leg:
    """One leg: its name (shown on the GCS), its slots and how it starts (module docstring)."""

    name: str
    slots: tuple[FormationSlot, ...]
    start: LegStart = "at_time"
    start_s: float | None = None  # "at_time": mission time [s]; the first leg starts at 0
    settle_tolerance_m: float | None = None  # "when_settled": 3-D distance to the slot [m]
    settle_hold_s: float | None = None  # "when_settled": for this long [s]
    ramp_s: float = 4.0  # the slots' change from the leg before [s], > 0
    trajectory: LegTrajectory | None = None  # None: the structure moves on as before

    def __post_init__(self) -> None:
        if not self.name.strip():
            raise ValueError("name: must not be empty")
        if len(self.name) > 40:
            raise ValueError(
                f"name: at most 40 characters (it goes in STATUSTEXT), got {self.name!r}"
            )
        if self.start not in LEG_STARTS:
            raise ValueError(f"start: must be one of {LEG_STARTS}, got {self.start!r}")
        if not (math.isfinite(self.ramp_s) and self.ramp_s > 0.0):
            raise ValueError(
                f"ramp_s: must be finite and > 0 s (a slot change is ramped), got {self.ramp_s!r}"
            )
        settle = (("settle_tolerance_m", 0.0, False), ("settle_hold_s", 0.0, True))
        if self.start == "at_time":
            if self.start_s is not None and not (
                math.isfinite(self.start_s) and self.start_s >= 0.0
            ):
                raise ValueError(f"start_s: must be finite and >= 0 s, got {self.start_s!r}")
            for name, _, _ in settle:
                if getattr(self, name) is not None:
                    raise ValueError(f'{name}: only allowed with start = "when_settled"')
        else:
            if self.start_s is not None:
                raise ValueError('start_s: not allowed with start = "when_settled" (use "at_time")')
            for name, lo, inclusive in settle:
                v = getattr(self, name)
                if v is None:
                    raise ValueError(f'{name}: required with start = "when_settled"')
                if not (math.isfinite(v) and (v >= lo if inclusive else v > lo)):
                    rel = ">=" if inclusive else ">"
                    raise ValueError(f"{name}: must be finite and {rel} {lo:g}, got {v!r}")
        seen: dict[int, int] = {}
        for i, s in enumerate(self.slots):
            if s.vehicle_id in seen:
                raise ValueError(
                    f"slots[{i}].vehicle_id: duplicate slot for vehicle {s.vehicle_id} "
                    f"(also slots[{seen[s.vehicle_id]}])"
                )
            seen[s.vehicle_id] = i


def check_legs(legs: tuple[Leg, ...], vehicle_ids: Iterable[int], duration_s: float) -> None:
    """The rules across legs: every vehicle slotted in every leg, start times increasing.

    ``"at_time"`` legs may not follow a ``"when_settled"`` one: their time would race the
    swarm's settling (a leg could begin before the one before it)."""
    ids = sorted(set(vehicle_ids))
    known = set(ids)
    last_t = 0.0
    settled_seen: int | None = None
    for k, leg in enumerate(legs):
        key = f"legs[{k}]"
        for i, s in enumerate(leg.slots):
            if s.vehicle_id not in known:
                names = ", ".join(str(v) for v in ids)
                raise ValueError(
                    f"{key}.slots[{i}].vehicle_id: names unknown vehicle {s.vehicle_id} "
                    f"(vehicles are: {names})"
                )
        missing = sorted(known - {s.vehicle_id for s in leg.slots})
        if missing:
            raise ValueError(
                f"{key}.slots: every vehicle needs a slot in every leg; missing vehicle(s) "
                f"{', '.join(str(v) for v in missing)}"
            )
        if k == 0:
            if leg.start != "at_time" or leg.start_s not in (None, 0.0):
                raise ValueError(
                    f"{key}.start: the first leg starts at t = 0 (leave out start and start_s)"
                )
            continue
        if leg.start == "when_settled":
            settled_seen = k if settled_seen is None else settled_seen
            continue
        if leg.start_s is None:
            raise ValueError(f'{key}.start_s: required with start = "at_time" (mission time, s)')
        if settled_seen is not None:
            raise ValueError(
                f'{key}.start: an "at_time" leg cannot follow a "when_settled" one '
                f"(legs[{settled_seen}]): its time would race the settling; make it "
                '"when_settled" too'
            )
        if not leg.start_s > last_t:
            raise ValueError(
                f"{key}.start_s: leg start times must increase, got {leg.start_s!r} s after "
                f"{last_t!r} s"
            )
        if not leg.start_s < duration_s:
            raise ValueError(
                f"{key}.start_s: must be < duration_s ({duration_s!r} s), got {leg.start_s!r}"
            )
        last_t = leg.start_s
