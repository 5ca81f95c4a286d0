"""Rotation-invariant separation rule (``separation_rule = "halfspace"``, docs/mpc.md).

An alternative to the paper's per-axis rows (4)-(12): for neighbour j and each of S predicted
steps k+s, one half-space whose normal follows the line between the pair (the linearised
separating hyperplane of BVC / LSC):

    nu_s^T (y_i(k+s) - p_j(k+s)) >= delta_s - c_s sigma_j,   sigma_j >= 0,

- E = diag(1/d_a) over the axes with d_a > 0 (0 elsewhere): D = [d, d, 0] is a vertical
  cylinder of radius d, D = [0, d, 0] the paper's slab |y_i - y_j| >= d; the rule keeps the
  pair outside the ellipsoid |E (y_i - p_j)| >= 1.
- rel_s = ybar_i(k+s) - p_j(k+s): the own previous plan (shifted one step) against the
  neighbour's predicted position (held, or at its measured velocity: ``neighbour_prediction``);
  m_s = E rel_s / |E rel_s| and the row's unit normal and distance in metres are
  nu_s = E m_s / |E m_s|, delta_s = 1 / |E m_s| (= d for a cylinder).
- Since |E x| >= m^T E x for a unit m, every point of the half-space is outside the ellipsoid:
  the linearisation is conservative (LSC's argument).
- sigma_j is one slack per neighbour with the soft rows' exact L-inf penalty; it relaxes the row
  at step k+s by c_s sigma_j, c_s = (s/N)^p (``slack_coefficients``): the near rows hardly.

Deadlock (docs/mpc.md, "Deadlock"): when rows of a neighbour are binding with the slot beyond them
(and the rule's ellipsoid has a way round: two constrained axes or more), and the vehicle has made
no progress toward its slot for ``deadlock_after_s``, its reference horizon is turned by
``deadlock_turn_deg`` to the right (clockwise seen from above) about the vehicle: the right-hand
rule of BVC, which moves the goal, not the rows (a turned row would no longer contain the
vehicle, and its slack would let the pair collide). Both vehicles of a blocked pair slide along
their half-spaces to their own right and pass. The turn is released once the vehicle is closer to
its slot, by ``deadlock_progress_m``, than when it was stuck (it is past the block), or within
``deadlock_release_m`` of it.

The QP keeps its structure: a fixed budget of S rows and one slack per neighbour (the vehicle's
rule count), rows of absent or inactive neighbours parked at -inf; each step writes the rows'
coefficients (A values, same sparsity) and bounds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from mavformation.core.separation_predict import approach_velocity as approach_velocity
from mavformation.core.separation_predict import plan_positions as plan_positions

F64 = NDArray[np.float64]
_TINY = 1e-9
# A vehicle held between two neighbours whose rows' normals lie +-theta off its pull carries
# Lambda e / (2 cos theta) on each slack (docs/mpc.md, "Exact penalty"): 2 covers theta <= 75.5 deg.
WEDGE_COVER = 2.0
# The deadlock turn leaves the blocking rows' cone by this much at least: the turned pull then
# has sin(15 deg) = 26 % of its length along the free side of the row it slides on.
ESCAPE_MARGIN_RAD = math.radians(15.0)
HELD_TOL = 1e-6  # the NNLS residual below which a unit pull lies in the rows' cone


PLAN_STRIDE_STEPS = 8  # a shared plan carries every 8th predicted position (N = 80: 9 points)


def exact_penalty_per_m2(eta: float, horizon_n: int) -> float:
    """The half-space slack weight per metre of tracking error that keeps the rows exact:
    WEDGE_COVER 2 eta N (docs/mpc.md, "Exact penalty of the half-space rows")."""
    return WEDGE_COVER * 2.0 * eta * horizon_n


def slack_coefficients(steps: NDArray[np.int64], horizon_n: int, exponent: float) -> F64:
    """c_s = (s / N)^p: how much of sigma_j relaxes the row at step k+s (docs/mpc.md, "One slack
    per neighbour, growing with the lookahead"). p = 2: sigma_j is the violation at the horizon's
    end of a neighbour that leaves its predicted motion with a constant acceleration, a t^2 / 2,
    so a far row that cannot be met (a neighbour predicted at its velocity, that turns away in
    turn) no longer licenses the same violation at the first steps. p = 0: c_s = 1."""
    out: F64 = (steps.astype(np.float64) / horizon_n) ** exponent
    return out


def step_indices(horizon_n: int, rows_per_neighbour: int) -> NDArray[np.int64]:
    """Predicted steps (1-based, k+s) that carry a half-space: every N/S-th, ending at N."""
    s = min(rows_per_neighbour, horizon_n)
    return np.unique(np.round(np.linspace(horizon_n / s, horizon_n, s)).astype(np.int64))


def ellipsoid_scale(d_m: F64) -> F64:
    """(K, 3) -> (K, 3): the diagonal of E = diag(1/d_a), 0 where d_a = 0."""
    with np.errstate(divide="ignore"):
        return np.where(d_m > 0.0, 1.0 / np.where(d_m > 0.0, d_m, 1.0), 0.0)


def halfspaces(rel_enu_m: F64, fallback_enu_m: F64, scale: F64) -> tuple[F64, F64]:
    """Unit normals nu (K, S, 3) and distances delta (K, S) of the linearised rule.

    rel_enu_m (K, S, 3): own planned minus neighbour predicted positions; fallback_enu_m (K, 3):
    the measured relative position, used where rel has no component in the rule's axes; where
    neither has, the rule's first constrained axis."""
    e = scale[:, None, :]
    er = rel_enu_m * e
    norm = _norm(er, 2)
    if bool((norm > _TINY).all()):  # the usual case: no fallback needed (np.where's same bits)
        m = er / norm
    else:
        fb = fallback_enu_m * scale
        fb_norm = _norm(fb, 1)
        fb_unit = np.where(fb_norm > _TINY, fb / np.maximum(fb_norm, _TINY), _first_axis(scale))
        m = np.where(norm > _TINY, er / np.maximum(norm, _TINY), fb_unit[:, None, :])
    n = m * e  # E m
    n_norm = _norm(n, 2)
    return n / n_norm, 1.0 / n_norm[:, :, 0]


def _norm(x: F64, axis: int) -> F64:
    """``np.linalg.norm(x, axis=axis, keepdims=True)`` of a real array: its own arithmetic
    (sqrt of ``add.reduce`` of x * x), without its dispatch."""
    out: F64 = np.sqrt(np.add.reduce(x * x, axis=axis, keepdims=True))
    return out


def _first_axis(scale: F64) -> F64:
    """(K, 3): the unit vector of each rule's first constrained axis."""
    out = np.zeros_like(scale)
    a = np.argmax(scale > 0.0, axis=1)
    out[np.arange(scale.shape[0]), a] = 1.0
    return out


def rotate_z(v: F64, angle_rad: F64) -> F64:
    """Rotate (..., 3) vectors about +z by angle (broadcast over the leading axes)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    out = v.copy()
    out[..., 0] = c * v[..., 0] - s * v[..., 1]
    out[..., 1] = s * v[..., 0] + c * v[..., 1]
    return out


@dataclass(frozen=True)
class SeparationRows:
    """This step's half-spaces, one block of S rows per budgeted neighbour (K_max, S)."""

    normal_enu: F64  # (K_max, S, 3) unit normals nu_s
    rhs_m: F64  # (K_max, S): nu_s^T p_j(k+s) + delta_s; -inf where the row is idle
    active: NDArray[np.bool_]  # (K_max,) the neighbour's rows are in the QP
    # The slacks' weight this step, per m (the larger of it and slack_weight_per_m is used):
    # above the rows' multipliers, so the penalty is exact (docs/mpc.md, "Exact penalty").
    slack_weight_per_m: float = 0.0
    # The previous plan lies on one of the active rows (within ``binding_tol_m``): the step may
    # ramp its input at ``separation_delta_u_max_m_s2`` (docs/mpc.md, "Reaction ramp").
    binding: bool = False


@dataclass
class DeadlockState:
    """Per neighbour: since when the pair has been blocked, and whether its normals turn."""

    blocked_since_s: float | None = None
    rotated: bool = False
    best_err_m: float = math.inf  # the slot error when the block began (then its best)
    pivot_enu_m: F64 | None = None  # where the vehicle was stuck: the turn's centre
    turn_rad: float = 0.0  # how far its goal is turned (right)


@dataclass
class SeparationPlanner:
    """Builds each step's :class:`SeparationRows` for one vehicle (stateful: its previous plan
    and the deadlock monitor). ``neighbour_ids`` fixes the row budget and the blocks' order."""

    neighbour_ids: tuple[int, ...]
    horizon_n: int
    ts_s: float
    rows_per_neighbour: int
    deadlock_after_s: float
    deadlock_turn_rad: float
    deadlock_progress_m: float
    deadlock_release_m: float
    # The slack weight per metre of the largest tracking error over the horizon
    # (``exact_penalty_per_m2``); 0: the MPC's slack_weight_per_m alone.
    weight_per_m2: float = 0.0
    # "shared_plan": neighbours' shared plans predict them, and shared_plan() gives this one's.
    share_plans: bool = False
    binding_tol_m: float = 0.02
    # ``separation_approach_only``: a neighbour's velocity is extrapolated only as far as it
    # comes toward the vehicle (or across); its retreat is not counted on (docs/mpc.md).
    approach_only: bool = False
    steps: NDArray[np.int64] = field(init=False)
    _prev_plan: F64 | None = field(init=False, default=None)
    _waypoint_enu_m: F64 | None = field(init=False, default=None)
    _ref_prev: F64 | None = field(init=False, default=None)  # the last step's reference horizon
    _deadlock: dict[int, DeadlockState] = field(init=False, default_factory=dict)
    _steps_s: F64 = field(init=False)  # (1, S) the rows' steps ahead, s
    _plan_idx: NDArray[np.int64] = field(init=False)  # plan points at the rows' steps
    _plan_n: int = field(init=False, default=0)
    _scales: dict[bytes, tuple[F64, NDArray[np.bool_]]] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.steps = step_indices(self.horizon_n, self.rows_per_neighbour)
        self._steps_s = np.multiply(self.steps[None, :], self.ts_s, dtype=np.float64)
        self._plan_idx = np.zeros(0, dtype=np.int64)
        self._deadlock = {j: DeadlockState() for j in self.neighbour_ids}

    @property
    def n_rows(self) -> int:
        return len(self.neighbour_ids) * int(self.steps.size)

    def remember_plan(self, predicted_y_enu_m: F64) -> None:
        """The plan just solved (N, 3): next step's normals follow it, shifted by one step."""
        self._prev_plan = predicted_y_enu_m

    def shared_plan(self) -> tuple[float, F64] | None:
        """(plan_dt_s, (P, 3)) of the last plan for payload v3: its every ``PLAN_STRIDE_STEPS``-th
        position, point j at j PLAN_STRIDE_STEPS Ts after the state it is sent with (the plan was
        solved one step before that state: its point i lies at i Ts after it). None before the
        first plan."""
        if self._prev_plan is None or not self.share_plans:
            return None
        n = self._prev_plan.shape[0]
        idx = np.arange(PLAN_STRIDE_STEPS, n, PLAN_STRIDE_STEPS)
        if idx.size == 0:
            return None
        pts: F64 = self._prev_plan[idx].copy()
        return PLAN_STRIDE_STEPS * self.ts_s, pts

    def rotated(self) -> tuple[int, ...]:
        """Neighbours the deadlock rule is steering round this step."""
        return tuple(j for j, st in self._deadlock.items() if st.rotated)

    def steer(self, ref_enu_m: F64) -> F64:
        """The reference horizon (N, 3), turned right by ``deadlock_turn_rad`` (horizontal
        plane) about where the vehicle got stuck, while a neighbour is in deadlock: a waypoint
        to the right of the block, as far from it as the slot. Else unchanged."""
        turned = next((st for st in self._deadlock.values() if st.rotated), None)
        pivot = None if turned is None else turned.pivot_enu_m
        if turned is None or pivot is None:
            self._ref_prev = ref_enu_m
            return ref_enu_m
        out: F64 = pivot + rotate_z(ref_enu_m - pivot, np.asarray(-turned.turn_rad))
        self._waypoint_enu_m = out[0]
        self._ref_prev = out
        return out

    def tracking_error_m(self, own_pos_enu_m: F64, slot_enu_m: F64) -> float:
        """The largest distance from the vehicle to its reference over the horizon: the slot now
        and the reference horizon the QP was given the step before (the same points, one step
        on, bar the last)."""
        return self._tracking_error(own_pos_enu_m, slot_enu_m)

    def _tracking_error(
        self, own_pos_enu_m: F64, slot_enu_m: F64, err_now_m: float | None = None
    ) -> float:
        err = _dist(own_pos_enu_m, slot_enu_m) if err_now_m is None else err_now_m
        if self._ref_prev is not None:
            d = self._ref_prev - own_pos_enu_m  # the largest norm is the root of the largest sum
            err = max(err, math.sqrt(float(np.add.reduce(d * d, axis=1).max())))
        return err

    def rows(
        self,
        t_s: float,
        own_pos_enu_m: F64,
        slot_enu_m: F64,
        ids: tuple[int, ...],
        nb_pos_enu_m: F64,
        nb_vel_enu_m_s: F64,
        age_s: F64,
        d_m: F64,
        extrapolation_s: float,
        plans: Sequence[tuple[float, F64 | None]] | None = None,
    ) -> SeparationRows:
        """Rows against the active neighbours ``ids`` (a subset of the budget, in any order),
        each (K, 3) / (K,) as the paper's rows take them; ``nb_vel`` zero for the hold rule;
        ``slot_enu_m`` the vehicle's reference now (for the deadlock rule); ``plans``: per
        neighbour (plan_dt_s, (P, 3) or None) of its state; with ``share_plans`` a neighbour
        with a plan is predicted along it, one without at its velocity."""
        k_max, n_s = len(self.neighbour_ids), int(self.steps.size)
        if not ids:
            normal = np.zeros((k_max, n_s, 3))
            normal[:, :, 0] = 1.0  # idle rows keep a fixed, harmless pattern
            rhs = np.full((k_max, n_s), -np.inf)
            active = np.zeros(k_max, dtype=bool)
            weight = self.weight_per_m2 * self._tracking_error(own_pos_enu_m, slot_enu_m)
            return SeparationRows(normal, rhs, active, weight)
        t = np.minimum(np.maximum(age_s[:, None] + self._steps_s, 0.0), extrapolation_s)  # clip
        if self.approach_only:
            nb_vel_enu_m_s = approach_velocity(
                own_pos_enu_m - nb_pos_enu_m, nb_vel_enu_m_s, self._scale(d_m)[0]
            )
        p_j = nb_pos_enu_m[:, None, :] + nb_vel_enu_m_s[:, None, :] * t[:, :, None]
        for i, (dt_s, plan) in enumerate(plans if self.share_plans and plans else ()):
            if plan is not None:  # along the neighbour's own plan, from its state's time
                t_plan = age_s[i] + self.steps * self.ts_s
                p_j[i] = plan_positions(nb_pos_enu_m[i], dt_s, plan, t_plan)
        own_plan = self._own_plan(own_pos_enu_m)  # (S, 3)
        rel = own_plan[None, :, :] - p_j
        scale, round_ = self._scale(d_m)
        nu, delta = halfspaces(rel, own_pos_enu_m - nb_pos_enu_m, scale)
        b = np.einsum("ksa,ksa->ks", nu, p_j) + delta
        if ids == self.neighbour_ids:  # every budgeted neighbour, in the budget's order
            normal, rhs, active = nu, b, np.ones(k_max, dtype=bool)
        else:
            normal = np.zeros((k_max, n_s, 3))
            normal[:, :, 0] = 1.0  # idle rows keep a fixed, harmless pattern
            rhs = np.full((k_max, n_s), -np.inf)
            active = np.zeros(k_max, dtype=bool)
            slot = np.array([self.neighbour_ids.index(j) for j in ids])
            normal[slot], rhs[slot], active[slot] = nu, b, True
        # A neighbour blocks the way when the previous plan lies on one of its rows, the slot
        # is beyond that row's plane (the row, not a push, keeps the vehicle from it), and
        # its ellipsoid has a way round (two or more constrained axes; a slab has none).
        margin = np.einsum("ksa,sa->ks", nu, own_plan) - b  # the previous plan's slack
        pull = slot_enu_m - own_pos_enu_m
        beyond = nu[:, 0, :] @ pull < 0.0
        blocks = (margin.min(axis=1) <= self.binding_tol_m) & beyond & round_
        err = _dist(own_pos_enu_m, slot_enu_m)
        self._monitor(t_s, own_pos_enu_m, err, ids, blocks, nu[:, 0, :], pull)
        weight = self.weight_per_m2 * self._tracking_error(own_pos_enu_m, slot_enu_m, err)
        binding = bool(margin.min() <= self.binding_tol_m)
        return SeparationRows(normal, rhs, active, weight, binding)

    def _scale(self, d_m: F64) -> tuple[F64, NDArray[np.bool_]]:
        """``ellipsoid_scale(d_m)`` and whether each rule has a way round (two or more
        constrained axes), kept per distinct D (a vehicle's rules rarely change)."""
        key = d_m.tobytes()
        hit = self._scales.get(key)
        if hit is None or hit[0].shape != d_m.shape:
            hit = (ellipsoid_scale(d_m), (d_m > 0.0).sum(axis=1) >= 2)
            if len(self._scales) < 64:
                self._scales[key] = hit
        return hit

    def _own_plan(self, own_pos_enu_m: F64) -> F64:
        """ybar_i at the rows' steps: the previous plan shifted by one step (its last point held),
        or the own position before the first plan."""
        if self._prev_plan is None:
            return np.repeat(own_pos_enu_m[None, :], self.steps.size, axis=0)
        n = self._prev_plan.shape[0]
        if self._plan_idx.size == 0 or n != self._plan_n:
            self._plan_idx, self._plan_n = np.minimum(self.steps, n - 1), n
        out: F64 = self._prev_plan[self._plan_idx]
        return out

    def _monitor(
        self,
        t_s: float,
        own_pos_enu_m: F64,
        slot_err_m: float,
        ids: tuple[int, ...],
        blocks: NDArray[np.bool_],
        normals_enu: F64,
        pull_enu: F64,
    ) -> None:
        """The deadlock rule's clock: a blocking neighbour and no progress toward the slot."""
        for j, binding in zip(ids, blocks.tolist(), strict=True):
            st = self._deadlock[j]
            if st.rotated:  # released once past the block (closer to the slot than when stuck)
                past = slot_err_m <= st.best_err_m - self.deadlock_progress_m
                wp = self._waypoint_enu_m
                reached = wp is not None and _dist(own_pos_enu_m, wp) <= self.deadlock_release_m
                if past or reached or slot_err_m <= self.deadlock_release_m:
                    self._deadlock[j] = DeadlockState()
                    self._waypoint_enu_m = None
                continue
            if not binding or slot_err_m <= self.deadlock_release_m:
                st.blocked_since_s, st.best_err_m = None, math.inf
                continue
            if st.blocked_since_s is None or slot_err_m < st.best_err_m - self.deadlock_progress_m:
                st.blocked_since_s, st.best_err_m = t_s, min(slot_err_m, st.best_err_m)
            elif t_s - st.blocked_since_s >= self.deadlock_after_s:
                st.rotated, st.pivot_enu_m = True, own_pos_enu_m.copy()
                st.turn_rad = self._turn_rad(pull_enu, normals_enu[blocks])

    def _turn_rad(self, pull_enu: F64, normals_enu: F64) -> float:
        """The goal's turn: ``deadlock_turn_deg``, or more where the turned pull would still be
        held by the blocking rows (a wedge of two neighbours). A pull p is held where it lies in
        the cone of the rows' inward normals, p = -sum_i lambda_i nu_i with lambda >= 0 (KKT of
        the rows alone); the least clockwise turn out of that cone, plus ``ESCAPE_MARGIN_RAD``,
        lets the vehicle slide along one row's plane, past the other."""
        from scipy.optimize import nnls  # slow to import: only a deadlock's turn needs it

        p = pull_enu[:2] / max(float(np.linalg.norm(pull_enu[:2])), _TINY)
        cone = -normals_enu[:, :2].T  # (2, K)
        for deg in range(181):
            t = math.radians(deg)
            c, s_ = math.cos(t), math.sin(t)
            turned = np.array([c * p[0] + s_ * p[1], -s_ * p[0] + c * p[1]])  # clockwise
            if nnls(cone, turned)[1] > HELD_TOL:  # outside the cone: not held
                return max(self.deadlock_turn_rad, t + ESCAPE_MARGIN_RAD)
        return self.deadlock_turn_rad  # surrounded: no turn leaves the cone


def _dist(a: F64, b: F64) -> float:
    return float(np.linalg.norm(a - b))
