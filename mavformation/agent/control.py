"""One vehicle's formation controller, written against ports (see ports.py).

``FormationAgent.step`` is the control law: measured own state + neighbours' states -> MPC ->
attitude/thrust setpoint. ``AgentLoop`` wires it to a VehicleLink and a NeighbourBus; the offline
runner, the lockstep SIL and the real-time SIL all run this same code.

Neighbour policy (conservative): a neighbour that has been heard from is avoided for as long as
the agent runs, however old its last state (it may still be near). A late state (network delay,
loss) is dead-reckoned with its velocity for its age, up to ``neighbour_stale_after_s`` (with
``neighbour_prediction = "constant_velocity"`` the horizon's extrapolation covers the age); once it
is older than that, its D grows by how far it may have moved since (at most
``stale_margin_max_m``). Staleness is reported, never a reason to drop the constraint.
A neighbour never heard from is not avoided (nothing is known about it) and is reported missing.

Solver failure policy: if the QP's status is not usable, or its increments break the hard thrust
rows by more than ``HARD_TOL_N``, the agent applies the previous plan's next input (u(k-1) plus the
next planned increment), or holds u(k-1) when no plan is left; the command is then saturated into
the true thrust cone. A stopped iterate whose increments exceed the hard Delta u bound is
clipped to it (reported as saturated). No NaN is ever sent.

Inner loop (docs/mpc.md): with ``inner_loop_tau_s`` / ``inner_loop_delay_steps`` the MPC's state
also holds the vehicle's lagged accelerations and delayed commands. ``FormationAgent.inner_loop``
(an ``InnerLoopObserver``) derives them from the commands this agent returned, so it assumes the
vehicle flew each of them (and held the last one through lost states). It starts at hover.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mavformation.agent.hold_rows import hold_rows
from mavformation.agent.loop import AgentLoop
from mavformation.agent.ports import (
    AttitudeThrustSetpoint,
    NeighbourState,
    OwnState,
)
from mavformation.agent.step_types import PendingStep, StepReport
from mavformation.core.constraints import dominant_axes, merged_bounds, merged_motion_bounds
from mavformation.core.disturbance import DisturbanceObserver
from mavformation.core.formation import VirtualStructure
from mavformation.core.inner_loop import InnerLoopObserver
from mavformation.core.leg_reference import LegReference
from mavformation.core.model import incremental_state_floats
from mavformation.core.mpc import FormationMpc, MpcStep, SolveStatus
from mavformation.core.params import CollisionRule, MpcConfig
from mavformation.core.separation import SeparationPlanner, SeparationRows, exact_penalty_per_m2
from mavformation.core.state_filter import PositionObserver
from mavformation.core.thrust import saturate_floats, thrust_and_quat

__all__ = [
    "HARD_TOL_N", "AgentConfig", "AgentLoop", "FormationAgent", "PendingStep", "StepReport",
    "dominant_axis",
]  # fmt: skip

F64 = NDArray[np.float64]
HARD_TOL_N = 1e-2  # tolerated thrust-row violation of a solution, N
DELTA_U_TOL_M_S2 = 1e-3  # tolerated excess of |Delta u| over delta_u_max, m/s^2
# Missed steps the inner-loop observer replays with the held command: past ~5 s of silence every
# lag of the presets has settled to the held command, so more steps change nothing.
MAX_HELD_STEPS = 250
# Sample intervals within this of Ts count as one step (vehicle clocks tick in ms; lockstep and
# the offline runner give Ts exactly, up to the float sum of their clocks).
GAP_TOL_S = 2.5e-4


@dataclass(frozen=True)
class AgentConfig:
    vehicle_id: int
    mpc: MpcConfig
    collision: tuple[CollisionRule, ...] = ()
    neighbour_stale_after_s: float = 0.5  # older states are flagged stale (still avoided)
    # A stale neighbour's D grows by how far it may have gone since: |v| t + a t^2 / 2 per axis
    # (t past the stale threshold, a = the lateral authority g tan(phi_max)), at most this much.
    stale_margin_max_m: float = 1.0


def dominant_axis(rel_enu_m: F64, d_m: F64) -> F64:
    """D kept on one axis only: the one (among d_a > 0) where the pair is farthest apart
    relative to d_a. The paper's rule separates on every axis with d_a > 0 at once, which is not
    rotation invariant: a formation that turns 90 deg swaps its pairs' axes."""
    out = np.zeros(3)
    cand = [a for a in range(3) if d_m[a] > 0.0]
    if cand:
        a = max(cand, key=lambda k: abs(float(rel_enu_m[k])) / float(d_m[k]))
        out[a] = d_m[a]
    return out


def _separation_planner(cfg: AgentConfig) -> SeparationPlanner | None:
    """The half-space rule's planner (``separation_rule = "halfspace"``), budgeted for every
    enabled rule of this vehicle; None with the paper's rule or without rules."""
    mpc = cfg.mpc
    ids = tuple(dict.fromkeys(r.neighbour_id for r in cfg.collision if r.enabled))
    if mpc.separation_rule != "halfspace" or not ids:
        return None
    return SeparationPlanner(
        ids, mpc.horizon_n, mpc.ts_s, mpc.separation_rows_per_neighbour,
        mpc.deadlock_after_s, math.radians(mpc.deadlock_turn_deg), mpc.deadlock_progress_m,
        mpc.deadlock_release_m, exact_penalty_per_m2(mpc.eta, mpc.horizon_n),
        mpc.neighbour_prediction == "shared_plan", approach_only=mpc.separation_approach_only,
    )  # fmt: skip


class FormationAgent:
    def __init__(self, cfg: AgentConfig, structure: VirtualStructure | LegReference) -> None:
        self.cfg = cfg
        # The references (39)-(42); a scenario with [[legs]]: this agent's own view of the
        # current leg (core/leg_reference.py), whose status/observe a VirtualStructure no-ops.
        self.structure = structure
        self.separation = _separation_planner(cfg)  # None with the paper's rule
        budget = 0 if self.separation is None else len(self.separation.neighbour_ids)
        self.mpc = FormationMpc(cfg.mpc, budget)
        self._sep_rows: SeparationRows | None = None
        # The enabled rules (neighbour, D, active from) and their D stacked (K, 3), read-only.
        self._rules = tuple(
            (r.neighbour_id, r.d_m, r.active_from_s) for r in cfg.collision if r.enabled
        )
        self._d_rules = np.array([r[1] for r in self._rules], dtype=np.float64).reshape(-1, 3)
        self._d_rules.flags.writeable = False
        self._slot_enu_m = np.zeros(3)  # r_d(k), for the deadlock rule
        n = cfg.mpc.horizon_n
        self._times = cfg.mpc.ts_s * np.arange(0, n + 1, dtype=np.float64)  # k, k+1..k+N
        self._preview = self._times[1:]  # k+1..k+N
        self._u_prev = np.zeros(3)  # u*(k-1): hover (f = m g e3) before the first step
        self._prev: OwnState | None = None
        # The last plan Delta U (3M,) and its next unflown increment (the failure policy's).
        self._plan: F64 = np.zeros(3 * cfg.mpc.control_horizon_m)
        self._plan_next = cfg.mpc.control_horizon_m  # none left before the first plan
        # The inner loop's states of the augmented x (lagged accelerations, delayed commands),
        # from this agent's own commands (none for the paper's model).
        self.inner_loop = InnerLoopObserver(
            cfg.mpc.ts_s, cfg.mpc.inner_loop_tau_s, cfg.mpc.inner_loop_delay_steps
        )
        # r, v of (23): the vehicle's, or observed from its position (core.state_filter).
        self.observer = PositionObserver(
            cfg.mpc.ts_s, cfg.mpc.inner_loop_tau_s, cfg.mpc.inner_loop_delay_steps,
            cfg.mpc.velocity_from_position_tau_s,
        )  # fmt: skip
        # r, v and an unseen acceleration d held over the horizon (core.disturbance), if on.
        self.disturbance = DisturbanceObserver(
            cfg.mpc.ts_s, cfg.mpc.inner_loop_tau_s, cfg.mpc.inner_loop_delay_steps,
            cfg.mpc.disturbance_observer_tau_s,
        )  # fmt: skip
        self._pos_prev, self._vel_prev = [0.0] * 3, [0.0] * 3  # r, v of x(k-1), floats
        self._inner_n = self.inner_loop.size
        # The hold prediction's rows are formed on floats (``_hold_rows``); the rest on arrays.
        self._float_rows = cfg.mpc.neighbour_prediction == "hold" and self.separation is None
        self.failures = 0

    def _stale_margin_m(self, vel_enu_m_s: F64, age_s: float) -> F64:
        """Conservative growth of D for a neighbour silent for ``age_s`` (see AgentConfig)."""
        t = age_s - self.cfg.neighbour_stale_after_s
        a = self.cfg.mpc.g_m_s2 * math.tan(math.radians(self.cfg.mpc.phi_max_deg))
        grow = np.abs(vel_enu_m_s) * t + 0.5 * a * t * t
        return np.minimum(grow, self.cfg.stale_margin_max_m)

    def reference_horizon(self, t_s: float) -> F64:
        """[r_d]_N of (35): (N, 3) references for k+1..k+N (or r_d(k) held, without preview)."""
        return self._references(t_s)[1:]

    def _references(self, t_s: float) -> F64:
        """r_d(k) and [r_d]_N in one evaluation: (N + 1, 3), row 0 the current reference."""
        vid = self.cfg.vehicle_id
        if self.cfg.mpc.reference_preview:
            return self.structure.reference_enu_m(vid, t_s + self._times)
        r = self.structure.reference_enu_m(vid, np.array([t_s]))
        return np.repeat(r, self.cfg.mpc.horizon_n + 1, axis=0)

    def leg_status(self) -> tuple[int, bool]:
        """(current leg index, settled in it) as published with the own state."""
        st = self.structure.status()
        return (st.index, st.settled)

    def _collision_rows(
        self, own: OwnState, neighbours: Mapping[int, NeighbourState]
    ) -> tuple[F64, F64, tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
        if self._float_rows:
            rows = self._hold_rows(own, neighbours)
            if rows is not None:
                return rows
        ids: list[int] = []
        stale: list[int] = []
        missing: list[int] = []
        heard: list[NeighbourState] = []
        pos_rows: list[F64] = []
        d_rows: list[tuple[float, ...] | F64] = []
        hold = self.cfg.mpc.neighbour_prediction == "hold"
        stale_after_s = self.cfg.neighbour_stale_after_s
        t_s = own.t_s
        for nid, d_m, active_from_s in self._rules:
            if t_s < active_from_s:
                continue
            nb = neighbours.get(nid)
            if nb is None:
                missing.append(nid)
                continue
            age_s = t_s - nb.t_s
            d_row: tuple[float, ...] | F64 = d_m
            pos_j = nb.pos_enu_m
            if hold and age_s > 0.0:
                # A late state (network delay, loss): hold r_j(k) of (4)-(12), dead-reckoned
                # from the last state for its age (up to the stale threshold; D grows beyond).
                pos_j = nb.pos_enu_m + nb.vel_enu_m_s * min(age_s, stale_after_s)
            if age_s > stale_after_s:
                stale.append(nid)
                d_arr = np.asarray(d_m, dtype=float)
                d_row = d_arr + (d_arr > 0) * self._stale_margin_m(nb.vel_enu_m_s, age_s)
            ids.append(nid)
            heard.append(nb)
            pos_rows.append(pos_j)
            d_rows.append(d_row)
        mpc = self.cfg.mpc
        k = len(heard)
        if k == 0:  # nothing to avoid: the bounds the batched functions give for K = 0
            shape = (mpc.horizon_n, 3) if mpc.neighbour_prediction == "constant_velocity" else 3
            return np.full(shape, -np.inf), np.full(shape, np.inf), (), tuple(stale), tuple(missing)
        # The active neighbours stacked (K, 3): the batched bounds of core.constraints.
        pos = np.array(pos_rows, dtype=np.float64).reshape(k, 3)
        if k == len(self._rules) and not stale:  # every rule's D as configured
            d = self._d_rules
        else:
            d = np.array(d_rows, dtype=np.float64).reshape(k, 3)
        if self.separation is not None:  # the rotation-invariant rule: its own rows
            vel = np.array([nb.vel_enu_m_s for nb in heard], dtype=np.float64).reshape(k, 3)
            if hold:
                vel = np.zeros_like(vel)
            age = np.array([max(0.0, own.t_s - nb.t_s) for nb in heard], dtype=np.float64)
            self._sep_rows = self.separation.rows(
                own.t_s, own.pos_enu_m, self._slot_enu_m, tuple(ids), pos, vel,
                age if not hold else np.zeros(k), d, mpc.neighbour_extrapolation_s,
                [(nb.plan_dt_s, nb.plan_enu_m) for nb in heard],
            )  # fmt: skip
            return np.full(3, -np.inf), np.full(3, np.inf), tuple(ids), tuple(stale), tuple(missing)
        if mpc.collision_axes == "dominant":
            d = dominant_axes(own.pos_enu_m - pos, d)
        rule_zero = "ignore" if mpc.collision_axes == "dominant" else mpc.zero_axis_rule
        if mpc.neighbour_prediction == "constant_velocity":
            vel = np.array([nb.vel_enu_m_s for nb in heard], dtype=np.float64).reshape(k, 3)
            age = np.array([max(0.0, own.t_s - nb.t_s) for nb in heard], dtype=np.float64)
            lo, hi = merged_motion_bounds(
                own.pos_enu_m, pos, d, vel, age, self._preview, mpc.neighbour_extrapolation_s,
                rule_zero,
            )  # fmt: skip
        else:
            lo, hi = merged_bounds(own.pos_enu_m, pos, d, rule_zero)
        return lo, hi, tuple(ids), tuple(stale), tuple(missing)

    def published(self, own: OwnState) -> NeighbourState:
        """What this agent shares with its state: its leg and, with "shared_plan", its plan."""
        plan = None if self.separation is None else self.separation.shared_plan()
        return NeighbourState.of(self.cfg.vehicle_id, own, self.leg_status(), plan)

    def _hold_rows(
        self, own: OwnState, neighbours: Mapping[int, NeighbourState]
    ) -> tuple[F64, F64, tuple[int, ...], tuple[int, ...], tuple[int, ...]] | None:
        """``_collision_rows`` of the hold prediction on floats (agent/hold_rows.py)."""
        c = self.cfg
        return hold_rows(
            c.mpc, c.neighbour_stale_after_s, c.stale_margin_max_m, self._rules, own, neighbours
        )

    def step(
        self, own: OwnState, neighbours: Mapping[int, NeighbourState]
    ) -> tuple[AttitudeThrustSetpoint, StepReport]:
        """One control step: ``begin``, the MPC's solve, ``finish``."""
        pending = self.begin(own, neighbours)
        return self.finish(pending, self.mpc.solve(*pending.qp_args()))

    def begin(self, own: OwnState, neighbours: Mapping[int, NeighbourState]) -> PendingStep:
        """The step up to its QP: the incremental state (23), references and collision bounds.
        The offline runner solves the QPs of all its agents together (core.mpc_batch)."""
        cfg = self.cfg.mpc
        prev = self._prev
        gap_s = 0.0 if prev is None else own.t_s - prev.t_s
        offset_free = self.disturbance.enabled
        est = self.disturbance if offset_free else self.observer
        if est.enabled:  # r, v (and d) of (23) from its position (core.disturbance, state_filter)
            pos_a, vel_a = est.update(
                own.pos_enu_m, own.vel_enu_m_s, self.inner_loop.previous(), self._u_prev, gap_s
            )
            pos, vel = pos_a.tolist(), vel_a.tolist()
        else:  # the vehicle's r, v
            pos = np.asarray(own.pos_enu_m, dtype=np.float64).tolist()
            vel = np.asarray(own.vel_enu_m_s, dtype=np.float64).tolist()
        ts = cfg.ts_s
        if prev is None:  # first step: x(k-1) from the velocity, as if it had been steady
            prev_pos = [pos[a] - vel[a] * ts for a in range(3)]
            prev_vel = vel
        else:
            prev_pos, prev_vel = self._pos_prev, self._vel_prev
            if gap_s > 0.0 and abs(gap_s - ts) > GAP_TOL_S:
                # Delta x of (23) is one step's increment: take the mean rate over the
                # vehicle's own sample interval (x(k) - x(k-1)) Ts / gap, be the gap a lost
                # state or the jitter of the vehicle's stream (PX4 SIH: 16-24 ms samples).
                f = ts / gap_s
                prev_pos = [pos[a] - f * (pos[a] - prev_pos[a]) for a in range(3)]
                prev_vel = [vel[a] - f * (vel[a] - prev_vel[a]) for a in range(3)]
            if gap_s > 1.5 * ts:
                # The vehicle flew u(k-1) through the missed steps; so does the observer.
                missed = min(int(round(gap_s / ts)) - 1, MAX_HELD_STEPS)
                self.inner_loop.hold(missed, self._u_prev)
            if offset_free:  # x(k-1) that the model with d_hat maps onto x_hat(k) in one Ts
                prev_pos, prev_vel = self.disturbance.virtual_previous(
                    self.inner_loop.previous(), self._u_prev
                )
        inner = self.inner_loop.increment() if self._inner_n else None
        xi = incremental_state_floats(pos, vel, prev_pos, prev_vel, inner)  # (23)
        self._pos_prev, self._vel_prev = pos, vel
        if est.enabled:
            # y(k): the reported position (the observed one lags a constant unmodelled
            # acceleration c by lambda^2 c gap^2 / b, core.state_filter; its increments do not)
            xi[-3:] = own.pos_enu_m
        # The leg may change this step (only the references move).
        self.structure.observe(own.t_s, own.pos_enu_m, neighbours)
        refs = self._references(own.t_s)
        ref = refs[1:]
        self._slot_enu_m = refs[0]
        self._sep_rows = None
        lo, hi, ids, stale, missing = self._collision_rows(own, neighbours)
        if self.separation is not None:  # the deadlock rule's right-hand turn (else unchanged)
            ref = self.separation.steer(ref)
        return PendingStep(
            own, xi, self._u_prev, ref, refs[0], lo, hi, self._sep_rows, ids, stale, missing
        )

    def finish(self, p: PendingStep, res: MpcStep) -> tuple[AttitudeThrustSetpoint, StepReport]:
        """The step from its QP's solution: the failure policy, saturation and (36)-(38)."""
        cfg = self.cfg.mpc
        own = p.own
        # A MAX_ITER / TIME_LIMIT iterate is used when it keeps the hard thrust rows: ADMM's
        # iterate is then close to optimal (soft rows are reported, and bounded by the slack).
        acceptable = res.status.usable or res.status in (
            SolveStatus.MAX_ITER,
            SolveStatus.TIME_LIMIT,
        )
        ok = acceptable and res.hard_violation_n <= HARD_TOL_N and res.delta_u_finite
        du_clipped = False
        up = self._u_prev.tolist()
        if ok:
            du = res.delta_u
            if res.delta_u_violation_m_s2 > DELTA_U_TOL_M_S2:  # a stopped iterate: project it
                du_max = self.mpc.delta_u_max_now_m_s2  # this step's bound
                du = np.clip(du, -du_max, du_max)
                du_clipped = True
            step = du[:3].tolist()
            self._plan, self._plan_next = du, 1  # Delta u(k+1..k+M-1) remain
            if self.separation is not None:
                self.separation.remember_plan(res.predicted_y_enu_m)
        else:
            self.failures += 1
            j = self._plan_next
            if j < cfg.control_horizon_m:
                step = self._plan[3 * j : 3 * j + 3].tolist()
                self._plan_next = j + 1
            else:
                step = [0.0, 0.0, 0.0]
        # u*(k) = u*(k-1) + Delta u*(k), saturated into the true cone; (36)-(38)
        ux, uy, uz, saturated = saturate_floats(
            up[0] + step[0], up[1] + step[1], up[2] + step[2], cfg.mass_kg, cfg.g_m_s2,
            math.radians(cfg.phi_max_deg), cfg.f_min_n, cfg.f_max_n,
        )  # fmt: skip
        thrust_n, tilt_rad, q = thrust_and_quat(
            ux, uy, uz, cfg.mass_kg, cfg.g_m_s2, cfg.heading_enu_rad
        )
        u = np.array([ux, uy, uz])
        self._u_prev = u
        if self._inner_n:
            self.inner_loop.advance(u)
        self._prev = own
        sp = AttitudeThrustSetpoint(own.t_s, thrust_n, np.array(q), own.seq)
        report = StepReport(
            t_s=own.t_s,
            pos_enu_m=own.pos_enu_m,
            vel_enu_m_s=own.vel_enu_m_s,
            ref_enu_m=p.ref_now_enu_m,
            u_enu_m_s2=u,
            thrust_n=thrust_n,
            tilt_deg=math.degrees(tilt_rad),
            status=res.status,
            iterations=res.iterations,
            solve_time_us=res.solve_time_us,
            max_violation_m=res.max_violation_m,
            rescued=res.rescued,
            fallback=not ok,
            saturated=saturated or du_clipped,
            constrained_by=p.ids,
            stale=p.stale,
            missing=p.missing,
            predicted_y_enu_m=res.predicted_y_enu_m if ok else None,
            safe_lo_enu_m=p.safe_lo_enu_m,
            safe_hi_enu_m=p.safe_hi_enu_m,
        )
        return sp, report
