"""One agent's references through a scenario's legs (core/legs.py), and its view of the current leg.

Each agent holds its own ``LegReference``: the legs already begun (and the ``"at_time"`` ones
still to come, known from the start) as segments of the virtual structure, each starting where
the structure is at its start time. ``reference_enu_m`` has VirtualStructure's signature, so the
MPC's preview (35) crosses a scheduled leg change ahead of time and its QP stays as built: a leg
change only moves the references.

Agreement on ``"when_settled"`` legs (``observe``, once per control step, before the solve):
1. decide with the statuses as published at the start of the step (the agent's own included):
   leg k+1 begins now if every vehicle reports (leg k, settled) or a later leg, or if any vehicle
   reports a later leg (it saw the swarm settled: follow it);
2. then update the own latched flag: settled once within ``settle_tolerance_m`` of its final
   slot of leg k (after leg k's ramp) for ``settle_hold_s``; latched so that agreement only
   grows and every agent reaches the same decision.
With a shared medium (offline, lockstep) every agent sees the same statuses and switches at the
same step; over Zenoh an agent may follow one state later than the first.
A vehicle never heard from, or one sending payload v1 (no leg fields), is not settled.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from mavformation.core.formation import LegStatus, VirtualStructure
from mavformation.core.legs import Leg
from mavformation.core.params import Formation, StructureTrajectory

F64 = NDArray[np.float64]


class LegPeer(Protocol):
    """What a neighbour's state says of its leg (agent.ports.NeighbourState has it)."""

    @property
    def leg_index(self) -> int: ...

    @property
    def leg_settled(self) -> bool: ...


@dataclass(frozen=True)
class _Segment:
    leg: int
    t0_s: float  # mission time the leg begins
    structure: VirtualStructure  # its motion, evaluated at t - t0_s
    trajectory: StructureTrajectory
    from_m: F64  # (V, 3) offsets at t0 (the previous leg's blend there), vehicle order of ids
    to_m: F64  # (V, 3) this leg's offsets
    ramp_s: float


class LegReference:
    """References r_d^(i)(t) of eqs (39)-(42) through the legs, for the agent of ``vehicle_id``."""

    def __init__(
        self, trajectory: StructureTrajectory, legs: tuple[Leg, ...], vehicle_id: int
    ) -> None:
        if not legs:
            raise ValueError("legs: a LegReference needs at least one leg")
        self.legs = legs
        self.vehicle_id = vehicle_id
        self._ids = tuple(sorted(s.vehicle_id for s in legs[0].slots))
        self._row = {vid: i for i, vid in enumerate(self._ids)}
        first = self._offsets(legs[0])
        self._segments = [
            _Segment(0, 0.0, _structure(trajectory), trajectory, first, first, legs[0].ramp_s)
        ]
        # "at_time" legs are known from the start (they never follow a "when_settled" one).
        for k in range(1, len(legs)):
            start_s = legs[k].start_s
            if legs[k].start != "at_time" or start_s is None:
                break
            self._begin(k, start_s)
        self._status = LegStatus()
        self._since_s: float | None = None  # own vehicle within tolerance since
        self.history: list[tuple[int, float]] = [(0, 0.0)]  # (leg, mission time it began here)

    @property
    def vehicle_ids(self) -> tuple[int, ...]:
        return self._ids

    def _offsets(self, leg: Leg) -> F64:
        out = np.zeros((len(self._ids), 3))
        for s in leg.slots:
            out[self._row[s.vehicle_id]] = s.offset_m
        return out

    def _begin(self, k: int, t0_s: float) -> None:
        """Append leg ``k`` as a segment starting at ``t0_s`` where the structure is then."""
        prev = self._segments[-1]
        pos, psi = prev.structure.pose(np.array([t0_s - prev.t0_s]))
        tr, leg = prev.trajectory, self.legs[k]
        own = leg.trajectory
        turn_at = prev.t0_s + tr.turn_start_s  # absolute time the previous turn begins
        new = StructureTrajectory(
            origin_enu_m=(float(pos[0, 0]), float(pos[0, 1]), float(pos[0, 2])),
            speed_m_s=tr.speed_m_s if own is None or own.speed_m_s is None else own.speed_m_s,
            heading0_enu_rad=float(psi[0]),
            yaw_rate_rad_s=(
                tr.yaw_rate_rad_s
                if own is None or own.yaw_rate_rad_s is None
                else own.yaw_rate_rad_s
            ),
            climb_rate_m_s=(
                tr.climb_rate_m_s
                if own is None or own.climb_rate_m_s is None
                else own.climb_rate_m_s
            ),
            turn_start_s=max(0.0, turn_at - t0_s)
            if own is None or own.yaw_rate_rad_s is None
            else 0.0,
        )
        blend = self._blend(prev, np.array([t0_s]))[0]
        self._segments.append(
            _Segment(k, t0_s, _structure(new), new, blend, self._offsets(leg), leg.ramp_s)
        )

    @staticmethod
    def _blend(seg: _Segment, t: F64) -> F64:
        """(len(t), V, 3) offsets of ``seg`` at times t (the smoothstep ramp of core/legs.py)."""
        x = np.clip((t - seg.t0_s) / seg.ramp_s, 0.0, 1.0)
        s = x * x * (3.0 - 2.0 * x)
        return seg.from_m[None] + s[:, None, None] * (seg.to_m - seg.from_m)[None]

    def _segment_index(self, t_s: float) -> int:
        k = 0
        for i, seg in enumerate(self._segments):
            if seg.t0_s <= t_s:
                k = i
        return k

    def pose(self, t_s: F64) -> tuple[F64, F64]:
        """Structure position (len(t) x 3, ENU m) and heading (len(t), rad) at times t_s."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        pos, psi = np.empty((t.size, 3)), np.empty(t.size)
        for _, seg, mask in self._pieces(t):
            p, h = seg.structure.pose(t[mask] - seg.t0_s)
            pos[mask], psi[mask] = p, h
        return pos, psi

    def _pieces(self, t: F64) -> list[tuple[int, _Segment, NDArray[np.bool_]]]:
        out = []
        for i, seg in enumerate(self._segments):
            end = self._segments[i + 1].t0_s if i + 1 < len(self._segments) else math.inf
            lo = -math.inf if i == 0 else seg.t0_s
            mask = (t >= lo) & (t < end)
            if mask.any():
                out.append((i, seg, mask))
        return out

    def reference_enu_m(self, vehicle_id: int, t_s: F64) -> F64:
        """r_d^(i)(t) = r_d(t) + R_z(psi(t)) rho^(i)(t), rho ramped between legs; (len(t), 3)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        row = self._row[vehicle_id]
        out = np.empty((t.size, 3))
        for _, seg, mask in self._pieces(t):
            pos, psi = seg.structure.pose(t[mask] - seg.t0_s)
            off = self._blend(seg, t[mask])[:, row, :]
            c, s = np.cos(psi), np.sin(psi)
            out[mask, 0] = pos[:, 0] + c * off[:, 0] - s * off[:, 1]
            out[mask, 1] = pos[:, 1] + s * off[:, 0] + c * off[:, 1]
            out[mask, 2] = pos[:, 2] + off[:, 2]
        return out

    def slot_enu_m(self, vehicle_id: int, t_s: float) -> F64:
        """The vehicle's slot of the leg current at ``t_s``, its ramp completed (3,)."""
        seg = self._segments[self._segment_index(t_s)]
        pos, psi = seg.structure.pose(np.array([t_s - seg.t0_s]))
        off = seg.to_m[self._row[vehicle_id]]
        c, s = math.cos(float(psi[0])), math.sin(float(psi[0]))
        return np.array(
            [
                pos[0, 0] + c * off[0] - s * off[1],
                pos[0, 1] + s * off[0] + c * off[1],
                pos[0, 2] + off[2],
            ]
        )

    def status(self) -> LegStatus:
        return self._status

    def observe(self, t_s: float, pos_enu_m: F64, peers: Mapping[int, LegPeer]) -> None:
        """One control step: advance the leg (scheduled, or agreed) and update the own flag."""
        k = self._segment_index(t_s)
        if k != self._status.index:  # a scheduled "at_time" leg has begun
            self._enter(k, t_s)
        nxt = k + 1
        if nxt < len(self.legs) and len(self._segments) == nxt:  # a "when_settled" leg is next
            if self._agreed(k, peers):
                self._begin(nxt, t_s)
                self._enter(nxt, t_s)
                return
            leg = self.legs[nxt]
            assert leg.settle_tolerance_m is not None and leg.settle_hold_s is not None
            if not self._status.settled:
                seg = self._segments[k]
                err = float(np.linalg.norm(pos_enu_m - self.slot_enu_m(self.vehicle_id, t_s)))
                if t_s >= seg.t0_s + seg.ramp_s and err <= leg.settle_tolerance_m:
                    self._since_s = t_s if self._since_s is None else self._since_s
                    if t_s - self._since_s >= leg.settle_hold_s - 1e-9:
                        self._status = replace(self._status, settled=True)
                else:
                    self._since_s = None

    def _agreed(self, k: int, peers: Mapping[int, LegPeer]) -> bool:
        others = [v for v in self._ids if v != self.vehicle_id]
        heard = [peers[v] for v in others if v in peers]
        if any(p.leg_index > k for p in heard):
            return True
        if not self._status.settled or len(heard) < len(others):
            return False
        return all(p.leg_index > k or (p.leg_index == k and p.leg_settled) for p in heard)

    def _enter(self, k: int, t_s: float) -> None:
        self._status = LegStatus(k, False)
        self._since_s = None
        self.history.append((k, t_s))


def _structure(trajectory: StructureTrajectory) -> VirtualStructure:
    """The structure's motion alone (pose); offsets are LegReference's."""
    return VirtualStructure(replace(Formation(), trajectory=trajectory))


def agent_reference(
    formation: Formation,
    legs: tuple[Leg, ...],
    vehicle_id: int,
    shared: VirtualStructure | None = None,
) -> VirtualStructure | LegReference:
    """What an agent follows: its own LegReference with legs, else the (shared) structure."""
    if legs:
        return LegReference(formation.trajectory, legs, vehicle_id)
    return shared if shared is not None else VirtualStructure(formation)
