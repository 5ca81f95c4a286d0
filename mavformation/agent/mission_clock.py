"""One mission clock for the swarm: t = 0 agreed over the bus, mapped into each vehicle's clock.

Real-time missions without ``--mission-start-s`` (docs/mission_clock.md). Every agent of the
scenario publishes a ``ClockVote`` on the bus every ``VOTE_PERIOD_S`` once it is ready (vehicle
reached, neighbours present, at its start position):

1. the proposer, the lowest vehicle id of the scenario, waits until every agent is ready, then
   proposes t0 = now + ``lead_s`` on the shared wall clock (Unix time, NTP across hosts);
2. every agent confirms the proposer's newest proposal if it is still at least ``margin_s`` ahead;
3. an agent takes t0 once it sees every agent confirm it at least ``margin_s`` before t0.

A proposal not confirmed by everyone by t0 - ``margin_s`` is dead: the proposer proposes anew.
No agreement within ``wait_s``, or an agent that refuses (its vehicle off its start position),
ends in a ``Refused`` naming who and why. Each agent then maps t0 into its vehicle's boot clock
with the offset its link measured (``ClockSync``, MAVLink TIMESYNC).

Pure logic: no I/O, no threads; the mission (mavformation/agent/mission.py) carries the votes.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass

VOTE_PERIOD_S = 0.2  # votes are re-published this often (a put before routing is lost)
MAX_VOTE_BYTES = 512
SAME_DEG, SAME_ALT_M = 1e-9, 1e-3  # two worlds are one within 1e-9 deg (0.1 mm) and 1 mm

Lla = tuple[float, float, float]  # (lat [deg], lon [deg], alt AMSL [m])


def same_lla(a: Lla, b: Lla) -> bool:
    """Two world references are the same point (longitude differences wrap at 180 deg)."""
    dlon = (a[1] - b[1] + 180.0) % 360.0 - 180.0
    return abs(a[0] - b[0]) <= SAME_DEG and abs(dlon) <= SAME_DEG and abs(a[2] - b[2]) <= SAME_ALT_M


def describe_lla(w: Lla) -> str:
    return f"({w[0]:.7f}, {w[1]:.7f}, {w[2]:.2f} m)"


class ClockVoteError(ValueError):
    """A vote payload that does not decode (dropped by the bus)."""


@dataclass(frozen=True)
class ClockVote:
    """One agent's view of the mission start, as published on the bus."""

    vehicle_id: int
    proposal_unix_s: float | None = None  # the proposer's t0 (others: None)
    confirm_unix_s: float | None = None  # the t0 this agent accepts
    refused: str | None = None  # this agent will not start: why
    # The world this agent flies ([world] or derived: mission_world.py) as (lat, lon, alt):
    # agents that fly different worlds refuse before anyone arms. None: not said.
    world: tuple[float, float, float] | None = None

    def encode(self) -> bytes:
        return json.dumps(
            {"v": self.vehicle_id, "p": self.proposal_unix_s, "c": self.confirm_unix_s,
             "r": self.refused, "w": None if self.world is None else list(self.world)}
        ).encode()  # fmt: skip

    @classmethod
    def decode(cls, payload: bytes) -> ClockVote:
        if len(payload) > MAX_VOTE_BYTES:
            raise ClockVoteError(f"vote of {len(payload)} bytes > {MAX_VOTE_BYTES}")
        try:
            d = json.loads(payload)
            vid, p, c, r = d["v"], d["p"], d["c"], d["r"]
        except (ValueError, KeyError, TypeError) as exc:
            raise ClockVoteError(f"not a clock vote: {exc}") from exc
        if not (isinstance(vid, int) and vid >= 1):
            raise ClockVoteError(f"vehicle id {vid!r}")
        for name, t in (("proposal", p), ("confirm", c)):
            if t is not None and not (isinstance(t, (int, float)) and math.isfinite(t)):
                raise ClockVoteError(f"{name} {t!r} is not a finite time")
        if r is not None and not isinstance(r, str):
            raise ClockVoteError(f"refusal {r!r} is not text")
        w = d.get("w")
        if w is not None and not (
            isinstance(w, list) and len(w) == 3
            and all(isinstance(x, int | float) and math.isfinite(x) for x in w)
        ):  # fmt: skip
            raise ClockVoteError(f"world {w!r} is not [lat, lon, alt]")
        world = None if w is None else (float(w[0]), float(w[1]), float(w[2]))
        return cls(vid, None if p is None else float(p), None if c is None else float(c), r, world)


@dataclass(frozen=True)
class ClockSync:
    """A vehicle's boot clock against the wall clock: vehicle_s = unix_s + offset_s."""

    offset_s: float
    uncertainty_s: float  # half-width of the interval the probes leave for the offset
    rtt_s: float  # the best probe's round trip
    probes: int


@dataclass(frozen=True)
class Agreed:
    t0_unix_s: float
    proposer: int


@dataclass(frozen=True)
class Refused:
    reason: str


@dataclass(frozen=True)
class AgreementConfig:
    own_id: int
    group_ids: tuple[int, ...]  # every vehicle of the scenario, own included
    lead_s: float = 3.0  # the proposal's t0 is this far ahead of the proposer's now
    margin_s: float = 1.5  # agreed at least this long before t0 (offboard needs ~1 s)
    wait_s: float = 30.0  # longest wait for an agreement
    world: tuple[float, float, float] | None = None  # the world this agent flies (its votes say)

    def __post_init__(self) -> None:
        if self.own_id not in self.group_ids:
            raise ValueError(f"vehicle {self.own_id} is not in the clock group {self.group_ids}")
        for name in ("lead_s", "margin_s", "wait_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name}: must be finite and > 0 s, got {v!r}")
        if self.lead_s <= self.margin_s:
            raise ValueError(f"lead_s ({self.lead_s} s) must exceed margin_s ({self.margin_s} s)")


class ClockAgreement:
    """One agent's side of the agreement: ``step(now, votes)`` -> its vote and the outcome."""

    def __init__(self, cfg: AgreementConfig, now_unix_s: float) -> None:
        self.cfg = cfg
        self.proposer = min(cfg.group_ids)
        self._deadline_s = now_unix_s + cfg.wait_s
        self._proposal: float | None = None  # own proposal (the proposer only)
        self._confirm: float | None = None
        self.proposals = 0

    def vote(self, refused: str | None = None) -> ClockVote:
        return ClockVote(self.cfg.own_id, self._proposal, self._confirm, refused, self.cfg.world)

    def step(
        self, now_unix_s: float, votes: Mapping[int, ClockVote]
    ) -> tuple[ClockVote, Agreed | Refused | None]:
        """``votes``: the other agents' latest votes (own excluded)."""
        c = self.cfg
        others = {i: v for i, v in votes.items() if i in c.group_ids and i != c.own_id}
        for vid in sorted(others):
            if others[vid].refused is not None:
                return self.vote(), Refused(f"vehicle {vid} refused: {others[vid].refused}")
            w, own = others[vid].world, c.world
            if w is not None and own is not None and not same_lla(w, own):
                return self.vote(), Refused(
                    f"vehicle {vid} flies the world {describe_lla(w)}, this agent "
                    f"{describe_lla(own)}: one world for the swarm is needed"
                )
        missing = [i for i in c.group_ids if i != c.own_id and i not in others]
        if c.own_id == self.proposer:
            live = self._proposal is not None and now_unix_s <= self._proposal - c.margin_s
            if not missing and not live and now_unix_s < self._deadline_s:
                self._proposal = now_unix_s + c.lead_s
                self.proposals += 1
            t0 = self._proposal
        else:
            mine = others.get(self.proposer)
            t0 = None if mine is None else mine.proposal_unix_s
        if t0 is not None and self._confirm != t0 and now_unix_s <= t0 - c.margin_s:
            self._confirm = t0
        if t0 is not None and self._confirm == t0 and now_unix_s <= t0 - c.margin_s:
            if all(others[i].confirm_unix_s == t0 for i in c.group_ids if i in others) and (
                not missing
            ):
                return self.vote(), Agreed(t0, self.proposer)
        if now_unix_s >= self._deadline_s:
            return self.vote(), Refused(self._why(t0, others, missing))
        return self.vote(), None

    def wake_at_s(self, now_unix_s: float) -> float:
        """When to step again without new votes (re-publish, a proposal dying, the deadline)."""
        t = min(now_unix_s + VOTE_PERIOD_S, self._deadline_s)
        if self._proposal is not None and now_unix_s < self._proposal - self.cfg.margin_s:
            t = min(t, self._proposal - self.cfg.margin_s + 1e-3)
        return t

    def _why(self, t0: float | None, others: Mapping[int, ClockVote], missing: list[int]) -> str:
        c = self.cfg
        head = f"no agreed mission start (t = 0) within {c.wait_s:g} s"
        if missing:
            return f"{head}: vehicles {missing} never voted (their agents not ready or not heard)"
        if t0 is None:
            return f"{head}: no proposal heard from vehicle {self.proposer} (the proposer)"
        late = sorted(i for i, v in others.items() if v.confirm_unix_s != t0)
        return f"{head}: vehicles {late} did not confirm the proposal in time"


def mission_start_vehicle_s(t0_unix_s: float, sync: ClockSync) -> float:
    """The agreed t0 on the vehicle's boot clock."""
    return t0_unix_s + sync.offset_s


def offset_from_probes(probes: list[tuple[float, float, float]]) -> ClockSync:
    """TIMESYNC probes (sent_unix_s, vehicle_s, received_unix_s) -> the vehicle clock's offset.

    The vehicle read its clock between our send and our receipt, so each probe bounds the offset
    vehicle_s - unix_s to [vehicle_s - received, vehicle_s - sent]. A vehicle whose clock ticks
    in steps (sim-vehicles: its control step) answers with the last tick, early, never late: the
    lower bounds stay true, the upper ones may not. The estimate is the middle of [largest lower,
    smallest upper bound] and the uncertainty its half-width; when the bounds cross (a stepped
    clock), the largest lower bound and the best probe's half round trip."""
    if not probes:
        raise ValueError("no TIMESYNC probe answered")
    lower = max(v - rx for tx, v, rx in probes)
    upper = min(v - tx for tx, v, rx in probes)
    rtt = min(rx - tx for tx, v, rx in probes)
    if upper > lower:
        return ClockSync((lower + upper) / 2.0, (upper - lower) / 2.0, rtt, len(probes))
    return ClockSync(lower, rtt / 2.0, rtt, len(probes))


__all__ = [
    "VOTE_PERIOD_S",
    "Agreed",
    "AgreementConfig",
    "ClockAgreement",
    "ClockSync",
    "ClockVote",
    "ClockVoteError",
    "Lla",
    "Refused",
    "describe_lla",
    "mission_start_vehicle_s",
    "offset_from_probes",
    "same_lla",
]
