"""A swarm's samples as a rerun recording (entity paths, units, frames: ``paths``, docs/view.md).

Samples are buffered and sent as columns (``rr.send_columns``) every ``flush_every`` samples: a
log call per item would cross rerun's Python layer ~15 times per vehicle per step, a column of
a few hundred rows costs about one call. Static parts (frame, geometry, slots, blueprint) go
out once.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray

from mavformation.core.formation import VirtualStructure
from mavformation.core.frames import ned_to_enu
from mavformation.scenario.airframes import to_plant_disturbance
from mavformation.scenario.schema import Scenario
from mavformation.view import paths as P
from mavformation.view.samples import VehicleSample, tilt_deg_of
from sim_vehicles.physics.disturbance import Disturbance, force_at

F64 = NDArray[np.float64]
PALETTE = [(230, 80, 60), (60, 140, 230), (80, 190, 90), (230, 170, 40), (170, 90, 210),
           (40, 190, 190), (220, 110, 170), (140, 140, 140)]  # fmt: skip
ARM_M = 0.25  # drawn arm length (X quad), m


def colour(vid: int) -> tuple[int, int, int]:
    return PALETTE[(vid - 1) % len(PALETTE)]


def _times(t: list[float]) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(P.TIMELINE, duration=np.asarray(t, dtype=np.float64))]


def blueprint(scenario: Scenario) -> rrb.Blueprint:
    """3D swarm on the left; separation vs D, tilt vs the cone and thrust on the right."""
    ids = [v.vehicle_id for v in scenario.vehicles]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                origin=P.WORLD,
                name="swarm (ENU, m)",
                # The camera follows the formation: behind-left of the structure, looking at it.
                eye_controls=rrb.EyeControls3D(
                    position=[-3.0, -4.0, 4.0],
                    look_target=[0.0, 0.0, 0.0],
                    eye_up=[0.0, 0.0, 1.0],
                    tracking_entity=P.STRUCTURE,
                ),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="plots/pairs", name="pair separation vs D (m)"),
                rrb.TimeSeriesView(
                    origin="plots/vehicles",
                    contents=[f"+ plots/vehicles/{vid}/tilt_deg/**" for vid in ids],
                    name="tilt vs cone (deg)",
                ),
                rrb.TimeSeriesView(
                    origin="plots/vehicles",
                    contents=[f"+ plots/vehicles/{vid}/thrust_n/**" for vid in ids],
                    name="thrust (N)",
                ),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=P.TIMELINE),
        collapse_panels=True,
    )


@dataclass
class _Buffer:
    t: list[float] = field(default_factory=list)
    samples: list[VehicleSample] = field(default_factory=list)
    segments: list[list[F64]] = field(default_factory=list)  # to each constraining neighbour
    trail_t: list[float] = field(default_factory=list)
    trail: list[F64] = field(default_factory=list)


class SwarmRecorder:
    """Writes samples of any subset of a scenario's vehicles (one agent's, or all of them)."""

    def __init__(
        self, rec: rr.RecordingStream, scenario: Scenario, *, flush_every: int = 500
    ) -> None:
        self.rec = rec
        self.scenario = scenario
        self.flush_every = flush_every
        c = scenario.controller
        self._phi_max_deg, self._f_min, self._f_max = c.phi_max_deg, c.f_min_n, c.f_max_n
        self._structure = VirtualStructure(scenario.formation)
        self._dist: dict[int, list[Disturbance]] = {
            v.vehicle_id: [
                to_plant_disturbance(d) for d in scenario.disturbances
                if d.vehicle_id == v.vehicle_id
            ]
            for v in scenario.vehicles
        }  # fmt: skip
        self._d_pair = pair_distances(scenario)
        self._buf: dict[int, _Buffer] = {}
        self._history: dict[int, deque[tuple[float, F64]]] = {}
        self._pairs: dict[tuple[int, int], tuple[list[float], list[F64]]] = {}
        self._pending = 0
        self._drawn: set[str] = set()  # entities with data (an empty row must clear them)
        self.samples = 0

    # --- static ----------------------------------------------------------------------------

    def log_static(self) -> None:
        rec, sc = self.rec, self.scenario
        rec.send_blueprint(blueprint(sc))
        rec.log(P.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        offsets = np.array([s.offset_m for s in sc.formation.slots], dtype=np.float64)
        if offsets.size:
            rec.log(
                P.SLOTS,
                rr.Points3D(offsets, radii=0.03, colors=[colour(s.vehicle_id)
                            for s in sc.formation.slots],
                            labels=[f"slot {s.vehicle_id}" for s in sc.formation.slots]),
                static=True,
            )  # fmt: skip
        rec.log(P.STRUCTURE, rr.TransformAxes3D(0.5), static=True)
        a = ARM_M / math.sqrt(2.0)
        arms = [[[-a, -a, 0.0], [a, a, 0.0]], [[-a, a, 0.0], [a, -a, 0.0]]]
        for v in sc.vehicles:
            vid, col = v.vehicle_id, colour(v.vehicle_id)
            rec.log(P.body(vid), rr.LineStrips3D(arms, colors=col, radii=0.015), static=True)
            rec.log(
                P.body(vid) + "/protection",
                rr.Ellipsoids3D(half_sizes=[[sc.protection_radius_m] * 3], colors=col,
                                fill_mode="majorwireframe"),
                static=True,
            )  # fmt: skip
            rec.log(P.body(vid) + "/thrust_axis",
                    rr.Arrows3D(vectors=[[0.0, 0.0, 0.3]], colors=col), static=True)  # fmt: skip
            styles = (
                (P.plan(vid), rr.LineStrips3D.from_fields(colors=col, radii=0.01)),
                (P.trail(vid), rr.LineStrips3D.from_fields(colors=col, radii=0.005)),
                (P.reference(vid), rr.Points3D.from_fields(colors=col, radii=0.04)),
                (P.band(vid), rr.Boxes3D.from_fields(colors=col, fill_mode="majorwireframe")),
                (P.constraints(vid), rr.LineStrips3D.from_fields(colors=(250, 250, 80))),
                (P.disturbance(vid), rr.Arrows3D.from_fields(colors=(255, 60, 60))),
            )
            for path, style in styles:
                rec.log(path, style, static=True)
        for vid in (v.vehicle_id for v in sc.vehicles):
            for name, path in ((f"{vid} tilt", P.tilt(vid, "commanded")),
                               (f"{vid} tilt (vehicle)", P.tilt(vid, "actual")),
                               (f"{vid} thrust", P.thrust(vid, "commanded"))):  # fmt: skip
                rec.log(path, rr.SeriesLines(colors=colour(vid), names=name), static=True)
        for (i, j), d in self._d_pair.items():
            rec.log(P.pair(i, j, "distance"), rr.SeriesLines(names=f"|r{i} - r{j}|"),
                    static=True)  # fmt: skip
            for a in np.flatnonzero(d > 0).tolist():
                ax = P.AXES[a]
                rec.log(
                    P.pair(i, j, f"D_{ax}"),
                    rr.SeriesLines(names=f"D_{ax} {i}-{j}", widths=2.0),
                    static=True,
                )

    # --- samples ---------------------------------------------------------------------------

    def add(self, s: VehicleSample, others_enu_m: Mapping[int, F64] | None = None) -> None:
        """One vehicle's step; ``others_enu_m``: the other vehicles' positions at this step as
        this sample's source knows them (every vehicle offline; an agent's heard neighbours)."""
        vid = s.vehicle_id
        buf = self._buf.setdefault(vid, _Buffer())
        buf.t.append(s.t_s)
        buf.samples.append(s)
        others = others_enu_m or {}
        buf.segments.append([others[j] for j in s.constrained_by if j in others])
        hist = self._history.setdefault(vid, deque())
        if not hist or s.t_s - hist[-1][0] >= P.TRAIL_EVERY_S - 1e-9:
            hist.append((s.t_s, s.pos_enu_m))
            while s.t_s - hist[0][0] > P.TRAIL_S:
                hist.popleft()
            buf.trail_t.append(s.t_s)
            buf.trail.append(np.array([p for _, p in hist], dtype=np.float64))
        for j, pos_j in others.items():
            if j > vid:
                ts, rel = self._pairs.setdefault((vid, j), ([], []))
                ts.append(s.t_s)
                rel.append(np.asarray(s.pos_enu_m) - np.asarray(pos_j))
        self.samples += 1
        self._pending += 1
        if self._pending >= self.flush_every:
            self.flush()

    def add_step(self, samples: list[VehicleSample]) -> None:
        """Every vehicle's sample of one step (offline): each sees all the others."""
        pos = {s.vehicle_id: s.pos_enu_m for s in samples}
        for s in samples:
            self.add(s, {j: p for j, p in pos.items() if j != s.vehicle_id})

    def flush(self) -> None:
        times = sorted({t for b in self._buf.values() for t in b.t})
        if times:
            self._send_structure(times)
        for vid, buf in self._buf.items():
            if buf.t:
                self._send_vehicle(vid, buf)
        self._buf.clear()
        for key, (ts, rel) in self._pairs.items():
            if ts:
                self._send_pair(key, ts, rel)
        self._pairs.clear()
        self._pending = 0

    def close(self, timeout_s: float = 60.0) -> None:
        """Send the rest and wait (bounded) until the sinks have it."""
        self.flush()
        self.rec.flush(timeout_sec=timeout_s)

    # --- columns ---------------------------------------------------------------------------

    def _send_vehicle(self, vid: int, b: _Buffer) -> None:
        rec, s_all, t = self.rec, b.samples, b.t
        n = len(t)
        pos = np.array([s.pos_enu_m for s in s_all], dtype=np.float64).reshape(n, 3)
        ref = np.array([s.ref_enu_m for s in s_all], dtype=np.float64).reshape(n, 3)
        q = np.array(
            [s.q_enu_flu if s.q_enu_flu is not None else
             (s.q_cmd_enu_flu if s.q_cmd_enu_flu is not None else (1.0, 0.0, 0.0, 0.0))
             for s in s_all], dtype=np.float64,
        ).reshape(n, 4)  # fmt: skip
        send = rec.send_columns
        send(
            P.body(vid),
            _times(t),
            rr.Transform3D.columns(translation=pos, quaternion=q[:, [1, 2, 3, 0]]),
        )  # xyzw
        send(P.reference(vid), _times(t),
             rr.Points3D.columns(positions=ref).partition([1] * n))  # fmt: skip
        has_plan = [k for k, s in enumerate(s_all) if s.plan_enu_m is not None]
        if has_plan:
            plans: list[F64] = [s_all[k].plan_enu_m for k in has_plan]  # type: ignore[misc]
            send(
                P.plan(vid),
                _times([t[k] for k in has_plan]),
                rr.LineStrips3D.columns(strips=plans).partition([1] * len(plans)),
            )
        self._send_bands(vid, t, s_all, pos)
        seg_n = [len(g) for g in b.segments]
        if any(seg_n) or P.constraints(vid) in self._drawn:
            strips: list[F64] = [np.array([pos[k], p]) for k, g in enumerate(b.segments)
                                 for p in g]  # fmt: skip
            send(
                P.constraints(vid),
                _times(t),
                rr.LineStrips3D.columns(strips=strips).partition(seg_n),
            )
            self._drawn.add(P.constraints(vid))
        if b.trail:
            send(
                P.trail(vid),
                _times(b.trail_t),
                rr.LineStrips3D.columns(strips=b.trail).partition([1] * len(b.trail)),
            )
        self._send_disturbance(vid, t, pos)
        tilt_cmd = np.array([s.tilt_cmd_deg for s in s_all])
        send(P.tilt(vid, "commanded"), _times(t), rr.Scalars.columns(scalars=tilt_cmd))
        known = [k for k, s in enumerate(s_all) if s.q_enu_flu is not None]
        if known:
            act = [tilt_deg_of(s_all[k].q_enu_flu) for k in known]  # type: ignore[arg-type]
            send(
                P.tilt(vid, "actual"),
                _times([t[k] for k in known]),
                rr.Scalars.columns(scalars=np.array(act)),
            )
        send(
            P.tilt(vid, "limit"),
            _times(t),
            rr.Scalars.columns(scalars=np.full(n, self._phi_max_deg)),
        )
        send(
            P.thrust(vid, "commanded"),
            _times(t),
            rr.Scalars.columns(scalars=np.array([s.thrust_n for s in s_all])),
        )
        send(P.thrust(vid, "min"), _times(t), rr.Scalars.columns(scalars=np.full(n, self._f_min)))
        send(P.thrust(vid, "max"), _times(t), rr.Scalars.columns(scalars=np.full(n, self._f_max)))
        send(
            P.tracking_error(vid),
            _times(t),
            rr.Scalars.columns(scalars=np.linalg.norm(pos - ref, axis=1)),
        )

    def _send_bands(self, vid: int, t: list[float], s_all: list[VehicleSample], pos: F64) -> None:
        centers: list[F64] = []
        halves: list[F64] = []
        lengths: list[int] = []
        for k, s in enumerate(s_all):
            lo, hi = s.safe_lo_enu_m, s.safe_hi_enu_m
            if lo is None or hi is None or not (np.isfinite(lo).any() or np.isfinite(hi).any()):
                lengths.append(0)
                continue
            span = P.BAND_SPAN_M
            a = np.where(np.isfinite(lo), lo, pos[k] - span)
            z = np.where(np.isfinite(hi), hi, pos[k] + span)
            centers.append(0.5 * (a + z))
            halves.append(np.abs(0.5 * (z - a)))
            lengths.append(1)
        if not any(lengths) and P.band(vid) not in self._drawn:
            return
        self._drawn.add(P.band(vid))
        self.rec.send_columns(
            P.band(vid), _times(t),
            rr.Boxes3D.columns(centers=np.array(centers).reshape(-1, 3),
                               half_sizes=np.array(halves).reshape(-1, 3)).partition(lengths),
        )  # fmt: skip

    def _send_disturbance(self, vid: int, t: list[float], pos: F64) -> None:
        dist = self._dist.get(vid, [])
        if not dist:
            return
        f = np.array([ned_to_enu(force_at(dist, tk)) for tk in t]).reshape(-1, 3)
        on = np.linalg.norm(f, axis=1) > 0.0
        self.rec.send_columns(
            P.disturbance(vid), _times(t),
            rr.Arrows3D.columns(origins=pos[on], vectors=P.ARROW_M_PER_N * f[on])
            .partition(on.astype(int).tolist()),
        )  # fmt: skip

    def _send_structure(self, t: list[float]) -> None:
        """The virtual structure's frame: origin and heading psi about z (40)-(42)."""
        pos, psi = self._structure.pose(np.asarray(t, dtype=np.float64))
        half = 0.5 * psi
        zeros = np.zeros_like(half)
        q_xyzw = np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=1)
        self.rec.send_columns(
            P.STRUCTURE, _times(t), rr.Transform3D.columns(translation=pos, quaternion=q_xyzw)
        )

    def _send_pair(self, key: tuple[int, int], ts: list[float], rel: list[F64]) -> None:
        i, j = key
        r = np.array(rel, dtype=np.float64).reshape(-1, 3)
        send = self.rec.send_columns
        send(
            P.pair(i, j, "distance"),
            _times(ts),
            rr.Scalars.columns(scalars=np.linalg.norm(r, axis=1)),
        )
        d = self._d_pair.get(key)
        if d is None:
            return
        for a in np.flatnonzero(d > 0).tolist():
            ax = P.AXES[a]
            send(
                P.pair(i, j, f"axis_{ax}"), _times(ts), rr.Scalars.columns(scalars=np.abs(r[:, a]))
            )
            send(
                P.pair(i, j, f"D_{ax}"),
                _times(ts),
                rr.Scalars.columns(scalars=np.full(len(ts), d[a])),
            )


def pair_distances(scenario: Scenario) -> dict[tuple[int, int], F64]:
    """D per pair (i < j), per axis: the larger of the two vehicles' enabled rules (m)."""
    out: dict[tuple[int, int], F64] = {}
    for v in scenario.vehicles:
        for rule in v.collision:
            if not rule.enabled:
                continue
            key = (min(v.vehicle_id, rule.neighbour_id), max(v.vehicle_id, rule.neighbour_id))
            d = np.asarray(rule.d_m, dtype=np.float64)
            out[key] = np.maximum(out[key], d) if key in out else d
    return out


def all_pairs(scenario: Scenario) -> list[tuple[int, int]]:
    return list(itertools.combinations(sorted(v.vehicle_id for v in scenario.vehicles), 2))
