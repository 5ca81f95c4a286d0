"""Frozen, validated parameters of the paper's controller and formation (units in names).

Loaded from TOML only in ``mavformation/scenario/load.py``; defaults are the paper's (Section IV).
Each ``__post_init__`` raises ``ValueError("<field>: <rule>")`` so the loader can name the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

Triple = tuple[float, float, float]


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{name}: must be finite, got {v!r}")


@dataclass(frozen=True)
class MpcConfig:
    """Problem 1 and 2 settings; defaults from Section IV of the paper."""

    ts_s: float = 0.02  # sample time Ts (19)
    horizon_n: int = 80  # prediction horizon N (27)
    control_horizon_m: int = 5  # control horizon M (27)
    eta: float = 1.0  # output weight, Q = eta I (35)
    rho: float = 0.01  # input-increment weight, R = rho I (35)
    mass_kg: float = 1.0  # m (13), the controller's model of the vehicle
    g_m_s2: float = 9.81
    phi_max_deg: float = 10.0  # tilt limit (2), Problem 1
    f_min_n: float = 2.0  # thrust magnitude limits, Problem 1
    f_max_n: float = 20.0
    pyramid_faces: int = 8  # faces of the pyramid inscribed in the thrust cone
    # Position box of Problem 1 (soft rows). The paper gives no values: off by default (+-1 km);
    # a scenario sets a real one, e.g. a floor z >= 0.5.
    r_min_enu_m: Triple = (-1000.0, -1000.0, -1000.0)
    r_max_enu_m: Triple = (1000.0, 1000.0, 1000.0)
    # Soft safety rows (position box + collision): exact L-inf penalty, cost per metre of violation
    # per axis. It must exceed the rows' multipliers (about 2 eta N |y - r|, ~160 for a 1 m push at
    # the paper's settings) to be exact; far larger values slow OSQP down (see docs/mpc.md). The
    # half-space rows take the larger of it and a weight derived each step from the tracking
    # error (core/separation.py, exact_penalty_per_m2).
    slack_weight_per_m: float = 1.0e3
    # Quadratic slack weight (per m^2); > 0 keeps the QP strictly convex.
    slack_quad_weight: float = 1.0
    # QP solver: "osqp" (the default named by the product brief) or "daqp" (dual active-set,
    # dense, optional package `daqp`; see docs/mpc.md for when it pays).
    solver: Literal["osqp", "daqp"] = "osqp"
    # With OSQP: the exact solver that re-solves a step whose ADMM stopped early (MAX_ITER,
    # INACCURATE, TIME_LIMIT), as happens on steps with many active collision rows; "none" flies
    # OSQP's stopped iterate instead (docs/mpc.md).
    rescue_solver: Literal["daqp", "none"] = "daqp"
    # Axes with d_a = 0: "ignore" (default, no constraint) or "order" (the literal rule (4)-(12):
    # keeps the current ordering along that axis, i.e. forbids overtaking).
    zero_axis_rule: Literal["ignore", "order"] = "ignore"
    # Which axes of D a pair is separated on: "all" (the paper: every axis with d_a > 0) or
    # "dominant" (only the axis where the pair is farthest apart relative to d_a, chosen each
    # step: rotation robust, for large turning formations).
    collision_axes: Literal["all", "dominant"] = "all"
    # The separation rule (docs/mpc.md): "paper" (the per-axis rows (4)-(12), merged) or
    # "halfspace" (rotation invariant: per neighbour and per predicted step a half-space whose
    # normal follows the line between the pair, D read as the ellipsoid's semi-axes;
    # core/separation.py). With "halfspace", collision_axes and zero_axis_rule do not apply.
    separation_rule: Literal["paper", "halfspace"] = "paper"
    separation_rows_per_neighbour: int = 20  # S: half-spaces per neighbour, every N/S-th step
    # The slack sigma_j relaxes the row at step k+s by (s/N)^p sigma_j (docs/mpc.md, "One slack
    # per neighbour, growing with the lookahead"): 2, a neighbour's unmodelled acceleration;
    # 0, every row by sigma_j alike (a far row that cannot be met then licenses violation now).
    separation_slack_exponent: float = 2.0
    # The Delta u bound (m/s^2 per step) on steps where the vehicle's previous plan lies on one
    # of its half-space rows (docs/mpc.md, "Reaction ramp while the rule binds"); 0 = off:
    # delta_u_max_m_s2 on every step (the rows of 08917bc bit for bit).
    separation_delta_u_max_m_s2: float = 0.0
    # Half-space rule with "constant_velocity": a neighbour's velocity away from the vehicle
    # (along the line between the pair) is not extrapolated, only its approach (docs/mpc.md,
    # "Counting on a neighbour's retreat"); False: the whole velocity (08917bc).
    separation_approach_only: bool = False
    # Deadlock rule of "halfspace" (docs/mpc.md, "Deadlock"): while a neighbour's rows bind and
    # the vehicle has not come deadlock_progress_m closer to its slot for deadlock_after_s, its
    # reference horizon is turned deadlock_turn_deg to the right about the vehicle (the
    # right-hand rule), until it is back within deadlock_release_m of its slot or the rows stop
    # binding.
    deadlock_after_s: float = 2.0
    deadlock_turn_deg: float = 60.0
    deadlock_progress_m: float = 0.05
    deadlock_release_m: float = 0.1
    # Altitude first (m, 0 = off, the paper): every predicted height is held within this band
    # of its reference by a soft row (the z slack), so that lateral demand at the thrust cone's
    # edge cannot buy lateral force with climb (docs/mpc.md, "Altitude first").
    altitude_band_m: float = 0.0
    # Bound on each input increment |Delta u_a| per step (m/s^2), hard rows on Delta U; 0 = off,
    # the paper's literal problem. Our one departure from it: the paper's high-gain weights drive
    # a limit cycle through the torque-limited attitude loop without it (docs/inner_loop.md).
    delta_u_max_m_s2: float = 0.2
    # How a neighbour moves over the horizon in the collision rows: "hold" (the paper: at its
    # measured position) or "constant_velocity" (extrapolated with its broadcast velocity, at most
    # neighbour_extrapolation_s ahead of its measurement).
    # "shared_plan" (half-space rule only): along the plan the neighbour shares (payload v3),
    # at its velocity while it shares none.
    neighbour_prediction: Literal["hold", "constant_velocity", "shared_plan"] = "hold"
    neighbour_extrapolation_s: float = 1.0
    # [r_d]_N of (35) from the structure's future (False: r_d(k) held over the horizon).
    reference_preview: bool = True
    # The chosen heading for (38); 0 = the paper's zero heading (body x East).
    heading_enu_rad: float = 0.0
    # The vehicle's inner loop in the prediction (docs/mpc.md): the realised acceleration of each
    # ENU axis (x, y, z) follows the command through a first-order lag of this time constant, s,
    # after a pure delay of inner_loop_delay_steps control steps. 0 and 0: the paper's model.
    inner_loop_tau_s: Triple = (0.0, 0.0, 0.0)
    inner_loop_delay_steps: int = 0
    # r, v of (23) observed from the vehicle's reported position through the model, both poles
    # of the observer at exp(-Ts / this), s (core/state_filter.py); 0 = the vehicle's own r, v.
    velocity_from_position_tau_s: float = 0.0
    # An unseen acceleration per axis estimated from the reported position and held over the
    # horizon as a known input (offset-free MPC, core/disturbance.py): the observer's three
    # poles at exp(-Ts / this), s; it then also gives r, v of (23). 0 = off (the paper's).
    disturbance_observer_tau_s: float = 0.0
    osqp_eps_abs: float = 1.0e-4
    osqp_eps_rel: float = 1.0e-4
    osqp_max_iter: int = 1000  # ~8.5 ms worst case here (without a rescue solver)
    # With a rescue solver, OSQP hands a step over after this many iterations (~1.7 ms): past it
    # ADMM rarely converges on this QP, and the rescue's exact solve is cheaper than waiting.
    rescue_after_iter: int = 200

    def __post_init__(self) -> None:
        _finite("ts_s", self.ts_s)
        if self.ts_s <= 0:
            raise ValueError(f"ts_s: must be > 0, got {self.ts_s}")
        if self.control_horizon_m < 1:
            raise ValueError(f"control_horizon_m: must be >= 1, got {self.control_horizon_m}")
        if self.horizon_n < self.control_horizon_m:
            raise ValueError(
                f"horizon_n: must be >= control_horizon_m (N >= M), got N={self.horizon_n}, "
                f"M={self.control_horizon_m}"
            )
        if self.collision_axes not in ("all", "dominant"):
            raise ValueError(
                f"collision_axes: must be 'all' or 'dominant', got {self.collision_axes!r}"
            )
        if self.separation_rule not in ("paper", "halfspace"):
            raise ValueError(
                f"separation_rule: must be 'paper' or 'halfspace', got {self.separation_rule!r}"
            )
        if self.separation_rows_per_neighbour < 1:
            raise ValueError(
                "separation_rows_per_neighbour: must be >= 1, "
                f"got {self.separation_rows_per_neighbour}"
            )
        _finite("separation_slack_exponent", self.separation_slack_exponent)
        if not 0.0 <= self.separation_slack_exponent <= 4.0:
            raise ValueError(
                "separation_slack_exponent: must be in [0, 4], "
                f"got {self.separation_slack_exponent}"
            )
        _finite("separation_delta_u_max_m_s2", self.separation_delta_u_max_m_s2)
        if self.separation_delta_u_max_m_s2 < 0:
            raise ValueError(
                "separation_delta_u_max_m_s2: must be >= 0 (0 = off), "
                f"got {self.separation_delta_u_max_m_s2}"
            )
        for name in ("deadlock_after_s", "deadlock_progress_m", "deadlock_release_m"):
            v = getattr(self, name)
            _finite(name, v)
            if v < 0:
                raise ValueError(f"{name}: must be >= 0, got {v}")
        _finite("deadlock_turn_deg", self.deadlock_turn_deg)
        if not -180.0 < self.deadlock_turn_deg < 180.0:
            raise ValueError(
                f"deadlock_turn_deg: must be in (-180, 180) deg, got {self.deadlock_turn_deg}"
            )
        if self.solver not in ("osqp", "daqp"):
            raise ValueError(f"solver: must be 'osqp' or 'daqp', got {self.solver!r}")
        if self.rescue_solver not in ("daqp", "none"):
            raise ValueError(f"rescue_solver: must be 'daqp' or 'none', got {self.rescue_solver!r}")
        for name in ("eta", "mass_kg", "g_m_s2", "slack_weight_per_m", "slack_quad_weight"):
            v = getattr(self, name)
            _finite(name, v)
            if v <= 0:
                raise ValueError(f"{name}: must be > 0, got {v}")
        _finite("altitude_band_m", self.altitude_band_m)
        if self.altitude_band_m < 0:
            raise ValueError(
                f"altitude_band_m: must be >= 0 m (0 = off), got {self.altitude_band_m}"
            )
        _finite("rho", self.rho)
        if self.rho < 0:
            raise ValueError(f"rho: must be >= 0, got {self.rho}")
        _finite("phi_max_deg", self.phi_max_deg)
        if not 0.0 < self.phi_max_deg < 90.0:
            raise ValueError(f"phi_max_deg: must be in (0, 90) deg, got {self.phi_max_deg}")
        _finite("f_min_n", self.f_min_n, self.f_max_n)
        if self.f_min_n < 0:
            raise ValueError(f"f_min_n: must be >= 0, got {self.f_min_n}")
        if self.f_min_n >= self.f_max_n:
            raise ValueError(f"f_min_n: must be < f_max_n, got {self.f_min_n} >= {self.f_max_n}")
        if self.f_max_n * math.cos(math.radians(self.phi_max_deg)) <= self.mass_kg * self.g_m_s2:
            raise ValueError(
                "f_max_n: f_max cos(phi_max) must exceed m g, or the vehicle cannot hover "
                f"(f_max={self.f_max_n} N, m g={self.mass_kg * self.g_m_s2:.3f} N)"
            )
        if self.f_min_n >= self.mass_kg * self.g_m_s2:
            raise ValueError(f"f_min_n: must be below m g to allow hover, got {self.f_min_n}")
        if self.pyramid_faces < 3:
            raise ValueError(f"pyramid_faces: must be >= 3, got {self.pyramid_faces}")
        for name in ("r_min_enu_m", "r_max_enu_m"):
            v = getattr(self, name)
            if len(v) != 3:
                raise ValueError(f"{name}: must have 3 components (x, y, z), got {len(v)}")
            _finite(name, *v)
        for a in range(3):
            if self.r_min_enu_m[a] >= self.r_max_enu_m[a]:
                raise ValueError(f"r_min_enu_m: component {a} must be < r_max_enu_m's")
        if self.zero_axis_rule not in ("ignore", "order"):
            raise ValueError(
                f"zero_axis_rule: must be 'ignore' or 'order', got {self.zero_axis_rule!r}"
            )
        _finite("heading_enu_rad", self.heading_enu_rad)
        if self.neighbour_prediction not in ("hold", "constant_velocity", "shared_plan"):
            raise ValueError(
                "neighbour_prediction: must be 'hold', 'constant_velocity' or 'shared_plan', "
                f"got {self.neighbour_prediction!r}"
            )
        if self.neighbour_prediction == "shared_plan" and self.separation_rule != "halfspace":
            raise ValueError(
                "neighbour_prediction: 'shared_plan' needs separation_rule = 'halfspace' "
                "(the paper's merged rows take no per-step neighbour positions)"
            )
        _finite("neighbour_extrapolation_s", self.neighbour_extrapolation_s)
        if self.neighbour_extrapolation_s < 0:
            raise ValueError("neighbour_extrapolation_s: must be >= 0")
        _finite("delta_u_max_m_s2", self.delta_u_max_m_s2)
        if self.delta_u_max_m_s2 < 0:
            raise ValueError(
                f"delta_u_max_m_s2: must be >= 0 (0 = off), got {self.delta_u_max_m_s2}"
            )
        n_tau = len(self.inner_loop_tau_s)
        if n_tau != 3:
            raise ValueError(f"inner_loop_tau_s: must have 3 components (x, y, z), got {n_tau}")
        _finite("inner_loop_tau_s", *self.inner_loop_tau_s)
        t_h = self.horizon_n * self.ts_s
        for a, tau in enumerate(self.inner_loop_tau_s):
            if not 0.0 <= tau < t_h:
                raise ValueError(
                    f"inner_loop_tau_s: component {a} must be in [0, horizon_n ts_s = {t_h:g}) s "
                    f"(the prediction must see the response settle), got {tau}"
                )
        d = self.inner_loop_delay_steps
        if not 0 <= d < self.horizon_n - self.control_horizon_m:
            raise ValueError(
                f"inner_loop_delay_steps: must be in [0, horizon_n - control_horizon_m = "
                f"{self.horizon_n - self.control_horizon_m}) steps, got {d}"
            )
        _finite("velocity_from_position_tau_s", self.velocity_from_position_tau_s)
        if not 0.0 <= self.velocity_from_position_tau_s < t_h:
            raise ValueError(
                f"velocity_from_position_tau_s: must be in [0, horizon_n ts_s = {t_h:g}) s "
                f"(0 = off), got {self.velocity_from_position_tau_s}"
            )
        _finite("disturbance_observer_tau_s", self.disturbance_observer_tau_s)
        if not 0.0 <= self.disturbance_observer_tau_s < t_h:
            raise ValueError(
                f"disturbance_observer_tau_s: must be in [0, horizon_n ts_s = {t_h:g}) s "
                f"(0 = off), got {self.disturbance_observer_tau_s}"
            )
        for name in ("osqp_eps_abs", "osqp_eps_rel"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0")
        if self.osqp_max_iter < 1:
            raise ValueError("osqp_max_iter: must be >= 1")
        if self.rescue_after_iter < 1:
            raise ValueError("rescue_after_iter: must be >= 1")


@dataclass(frozen=True)
class CollisionRule:
    """Collision constraint (4)-(12), (30)-(34) of one vehicle against one neighbour."""

    neighbour_id: int
    d_m: Triple  # D = [dx dy dz] (30), per axis, metres
    enabled: bool = True
    active_from_s: float = 0.0  # the rows enter the QP from this time on (scenario clock)

    def __post_init__(self) -> None:
        if self.neighbour_id < 1:
            raise ValueError(f"neighbour_id: must be >= 1, got {self.neighbour_id}")
        if len(self.d_m) != 3:
            raise ValueError(f"d_m: must have 3 components, got {len(self.d_m)}")
        _finite("d_m", *self.d_m)
        if any(d < 0 for d in self.d_m):
            raise ValueError(f"d_m: every component must be >= 0, got {self.d_m}")
        _finite("active_from_s", self.active_from_s)


@dataclass(frozen=True)
class StructureTrajectory:
    """Virtual structure of eq (39), generalised by a turn.

    r_d(t) = origin + integral of speed * [cos psi(t), sin psi(t), 0] + climb, with
    psi(t) = heading0 + yaw_rate * max(0, t - turn_start_s): straight until turn_start_s, then
    a constant-rate turn. With yaw_rate = 0 and heading0 = 0 this is (39):
    r_d(t) = [lambda t, r_y1, h].
    """

    origin_enu_m: Triple = (0.0, 2.0, 2.0)  # r_d(0) = [0, r_y1, h]
    speed_m_s: float = 0.5  # lambda
    heading0_enu_rad: float = 0.0  # direction of travel at t = 0 (0 = East = +x)
    yaw_rate_rad_s: float = 0.0  # 0 = straight line
    climb_rate_m_s: float = 0.0
    turn_start_s: float = 0.0  # the turn (yaw_rate) begins here; straight before

    def __post_init__(self) -> None:
        if len(self.origin_enu_m) != 3:
            raise ValueError("origin_enu_m: must have 3 components")
        _finite("origin_enu_m", *self.origin_enu_m)
        for name in (
            "speed_m_s",
            "heading0_enu_rad",
            "yaw_rate_rad_s",
            "climb_rate_m_s",
            "turn_start_s",
        ):
            _finite(name, getattr(self, name))
        if self.turn_start_s < 0:
            raise ValueError(f"turn_start_s: must be >= 0, got {self.turn_start_s}")
        if self.speed_m_s < 0:
            raise ValueError(f"speed_m_s: must be >= 0, got {self.speed_m_s}")


@dataclass(frozen=True)
class FormationSlot:
    """A vehicle's offset rho_d of (40)-(42), in the structure's frame (x along travel, y left)."""

    vehicle_id: int
    offset_m: Triple

    def __post_init__(self) -> None:
        if self.vehicle_id < 1:
            raise ValueError(f"vehicle_id: must be >= 1, got {self.vehicle_id}")
        if len(self.offset_m) != 3:
            raise ValueError("offset_m: must have 3 components")
        _finite("offset_m", *self.offset_m)


@dataclass(frozen=True)
class Formation:
    trajectory: StructureTrajectory = field(default_factory=StructureTrajectory)
    slots: tuple[FormationSlot, ...] = ()

    def __post_init__(self) -> None:
        ids = [s.vehicle_id for s in self.slots]
        if len(set(ids)) != len(ids):
            raise ValueError(f"slots: duplicate vehicle ids {sorted(ids)}")
