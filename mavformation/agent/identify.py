"""`mavformation identify`: measure a connected vehicle's command-to-acceleration response.

Safety first: refused unless the vehicle is armed, at least ``min_height_m`` above its local
origin, hovering (speed below ``hover_speed_m_s`` for a second) and in a safe mode (PX4
AUTO.LOITER or OFFBOARD; ArduPilot LOITER, GUIDED or GUIDED_NOGPS). It then takes OFFBOARD
(GUIDED_NOGPS), holds its position and heading with a weak PD law of its own (accelerations
``kp (p0 - p) - kd v``, sent as SET_ATTITUDE_TARGET through eqs (36)-(38)), and adds small
doublets per axis: +-g tan(tilt_step_deg) on x (East) and y (North), +-thrust_step_m_s2 on z,
each ``step_s`` long. Any error (no state, link lost, left offboard, excursion beyond
``max_excursion_m`` or ``max_speed_m_s``, Ctrl-C) ends the steps and hands the vehicle back to
HOLD (PX4 AUTO.LOITER, ArduPilot LOITER) before the error is reported.

The recorded commands (time = the vehicle time of the state each answers) and velocities
(LOCAL_POSITION_NED, what the agent sees) are fitted per axis (identify_fit.py): first-order lag
tau and pure delay d from the state to the acceleration. Printed, never written into a
scenario: the ``[controller]`` keys of the lag-aware MPC (``inner_loop_tau_s`` per axis,
``inner_loop_delay_steps`` = the rounded mean delay in control steps, the rounding remainder
folded into each tau so that tau + d, the best-determined quantity, is kept).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from mavformation.adapters.mavlink.link import AutopilotKind, LinkError, MavlinkVehicleLink
from mavformation.adapters.mavlink.view import (
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_SUB_LOITER,
    px4_mode_is,
)
from mavformation.agent.identify_fit import AxisFit, FitBounds, FitError, fit_axis
from mavformation.agent.ports import AttitudeThrustSetpoint, OwnState
from mavformation.core.frames import quat_to_dcm
from mavformation.core.thrust import attitude_from_input

F64 = NDArray[np.float64]
AXES = ("x", "y", "z")
MSG_ATTITUDE_QUATERNION = 31
ARDUPILOT_SAFE_MODES = {5: "LOITER", 4: "GUIDED", 20: "GUIDED_NOGPS"}
# Plausible ranges of the results (a real multirotor's inner loop; outside: refuse to print)
TAU_MAX_S, DELAY_MAX_S, HOVER_RANGE = 0.6, 0.3, (0.1, 0.9)


class IdentifyRefused(RuntimeError):
    """The vehicle is not in a state where it may be excited; nothing was commanded."""


class IdentifyFailed(RuntimeError):
    """The identification did not succeed; the vehicle was handed back to hold. ``record``:
    what was flown, when the steps ran to the end (for a look at why the fit failed)."""

    def __init__(self, message: str, record: Record | None = None) -> None:
        super().__init__(message)
        self.record = record


@dataclass(frozen=True)
class IdentifyConfig:
    """Excitation and safety bounds (units in names), checked on construction."""

    tilt_step_deg: float = 3.0
    thrust_step_m_s2: float = 1.0
    step_s: float = 1.0
    repeats: int = 2
    settle_s: float = 1.5
    min_height_m: float = 1.0
    hover_speed_m_s: float = 0.3
    max_excursion_m: float = 2.5
    max_speed_m_s: float = 2.0
    kp_1_s2: float = 0.5  # position hold: slow next to any inner loop (stable with 0.3 s lag)
    kd_1_s: float = 1.2
    ts_s: float = 0.02  # the scenario's control period: delay in steps
    state_timeout_s: float = 0.5
    bounds: FitBounds = field(default_factory=FitBounds)

    def __post_init__(self) -> None:
        rules = {
            "tilt_step_deg": (0.5, 5.0),
            "thrust_step_m_s2": (0.1, 2.0),
            "step_s": (0.3, 2.0),
            "settle_s": (0.5, 5.0),
            "min_height_m": (0.5, 100.0),
            "hover_speed_m_s": (0.05, 1.0),
            "max_excursion_m": (0.5, 10.0),
            "max_speed_m_s": (0.5, 5.0),
            "kp_1_s2": (0.0, 2.0),
            "kd_1_s": (0.0, 4.0),
            "ts_s": (0.001, 0.1),
            "state_timeout_s": (0.05, 5.0),
        }
        for name, (lo, hi) in rules.items():
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name}: must be in [{lo:g}, {hi:g}], got {v!r}")
        if not (isinstance(self.repeats, int) and 1 <= self.repeats <= 4):
            raise ValueError(f"repeats: must be an integer in [1, 4], got {self.repeats!r}")

    def schedule(self, g_m_s2: float) -> list[tuple[int, float, float]]:
        """(axis, excitation [m/s^2], duration [s]) segments: settle, then doublets per axis."""
        lateral = g_m_s2 * math.tan(math.radians(self.tilt_step_deg))
        out = [(0, 0.0, self.settle_s)]
        for axis, amp in ((0, lateral), (1, lateral), (2, self.thrust_step_m_s2)):
            for r in range(self.repeats):
                a = amp if r % 2 == 0 else -amp
                out += [(axis, a, self.step_s), (axis, -a, self.step_s), (axis, 0.0, self.settle_s)]
        return out


@dataclass(frozen=True)
class Record:
    """Per control step: state time [s], command u [m/s^2, ENU], position, velocity (ENU),
    and the axis being excited (-1: the first settle)."""

    t_s: F64
    u_enu_m_s2: F64  # (n, 3)
    pos_enu_m: F64
    vel_enu_m_s: F64
    excited_axis: NDArray[np.int64]


@dataclass(frozen=True)
class IdentifyResult:
    kind: str
    fits: tuple[AxisFit, AxisFit, AxisFit]
    hover_thrust_norm: float  # measured: the thrust at which z acceleration is zero
    hover_thrust_assumed: float
    max_tilt_deg: float  # largest tilt the vehicle reported during the steps
    ts_s: float
    record: Record

    @property
    def delay_steps(self) -> int:
        return int(round(float(np.mean([f.delay_s for f in self.fits])) / self.ts_s))

    @property
    def tau_s(self) -> tuple[float, float, float]:
        """Per-axis tau with the delay rounding remainder folded in (tau + d kept)."""
        d = self.delay_steps * self.ts_s
        taus = (max(0.0, f.lag_sum_s - d) for f in self.fits)
        return tuple(round(t, 3) for t in taus)  # type: ignore[return-value]

    def controller_toml(self) -> str:
        taus = ", ".join(f"{t:g}" for t in self.tau_s)
        steps = self.delay_steps
        return f"[controller]\ninner_loop_tau_s = [{taus}]\ninner_loop_delay_steps = {steps}\n"

    def table(self) -> str:
        head = "axis  tau [s] (95 %)        delay [s] (95 %)      tau+d [s] (95 %)      K"
        lines = [head + "      drag [1/s]  noise [m/s]"]
        for name, f in zip(AXES, self.fits, strict=True):
            lines.append(
                f"{name}     {f.tau_s:.3f} ({f.tau_ci_s[0]:.3f}-{f.tau_ci_s[1]:.3f})   "
                f"{f.delay_s:.3f} ({f.delay_ci_s[0]:.3f}-{f.delay_ci_s[1]:.3f})   "
                f"{f.lag_sum_s:.3f} ({f.lag_sum_ci_s[0]:.3f}-{f.lag_sum_ci_s[1]:.3f})   "
                f"{f.gain:.3f}  {f.drag_1_s:6.3f}      {f.sigma_m_s:.4f}"
            )
        lines.append(
            f"hover thrust: {self.hover_thrust_norm:.4f} measured "
            f"({self.hover_thrust_assumed:.4f} from the vehicle's parameter); "
            f"max tilt seen {self.max_tilt_deg:.1f} deg"
        )
        return "\n".join(lines)


def _safe_mode(link: MavlinkVehicleLink, kind: AutopilotKind) -> str | None:
    mode = link.status().custom_mode
    if kind is AutopilotKind.PX4:
        if px4_mode_is(PX4_MAIN_AUTO, PX4_SUB_LOITER)(mode):
            return "AUTO.LOITER"
        return "OFFBOARD" if px4_mode_is(PX4_MAIN_OFFBOARD)(mode) else None
    return ARDUPILOT_SAFE_MODES.get(mode)


def _heading_enu_rad(q_enu_flu: F64) -> float:
    R = quat_to_dcm(q_enu_flu)
    return math.atan2(float(R[1, 0]), float(R[0, 0]))


def _tilt_deg(q_enu_flu: F64) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, float(quat_to_dcm(q_enu_flu)[2, 2])))))


def preflight(
    link: MavlinkVehicleLink, cfg: IdentifyConfig, say: Callable[[str], None]
) -> tuple[OwnState, float]:
    """Refuse unless armed, airborne, hovering and in a safe mode; -> (state, heading)."""
    info = link.info
    if info is None:
        raise IdentifyRefused("not connected")
    st = link.status()
    if not st.alive:
        raise IdentifyRefused("no HEARTBEAT from the vehicle")
    if not st.armed:
        raise IdentifyRefused("the vehicle is not armed (identify flies only an airborne vehicle)")
    mode = _safe_mode(link, info.kind)
    if mode is None:
        raise IdentifyRefused(
            f"the vehicle is not in a safe mode (custom_mode 0x{st.custom_mode:08x}); switch it "
            "to HOLD/LOITER (or OFFBOARD/GUIDED) and hover first"
        )
    if link.attitude_q_enu_flu() is None:
        result = link.request_message_rate(MSG_ATTITUDE_QUATERNION, 50.0)
        say(f"asking for ATTITUDE_QUATERNION: {result}")
    states: list[OwnState] = []
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        s = link.wait_state(cfg.state_timeout_s)
        if s is None:
            raise IdentifyRefused(f"no LOCAL_POSITION_NED for {cfg.state_timeout_s:g} s")
        states.append(s)
    q = link.attitude_q_enu_flu()
    if q is None:
        raise IdentifyRefused("the vehicle streams no ATTITUDE_QUATERNION: its heading is unknown")
    height = float(states[-1].pos_enu_m[2]) - info.origin_offset_enu_m[2]
    if height < cfg.min_height_m:
        raise IdentifyRefused(
            f"not airborne: {height:.2f} m above the local origin (need >= {cfg.min_height_m:g} m)"
        )
    speed = max(float(np.linalg.norm(s.vel_enu_m_s)) for s in states)
    if speed > cfg.hover_speed_m_s:
        raise IdentifyRefused(
            f"not hovering: speed up to {speed:.2f} m/s over the last second "
            f"(need < {cfg.hover_speed_m_s:g} m/s)"
        )
    say(f"preflight ok: armed, {mode}, {height:.2f} m up, speed <= {speed:.2f} m/s")
    return states[-1], _heading_enu_rad(q)


def excite(
    link: MavlinkVehicleLink,
    cfg: IdentifyConfig,
    mass_kg: float,
    g_m_s2: float,
    start: OwnState,
    heading_rad: float,
) -> tuple[Record, float]:
    """Take offboard, fly the schedule, return the record and the largest tilt seen. The
    caller hands the vehicle back to hold, whatever happens here."""
    p0 = np.array(start.pos_enu_m)

    def setpoint(u: F64, seq: int, t_s: float) -> AttitudeThrustSetpoint:
        ta = attitude_from_input(u, mass_kg, g_m_s2, heading_rad)
        return AttitudeThrustSetpoint(t_s, ta.thrust_n, ta.q_enu_flu, seq)

    link.start_offboard(setpoint(np.zeros(3), start.seq, start.t_s))
    segs = cfg.schedule(g_m_s2)
    bounds = np.cumsum([d for _, _, d in segs])
    ts, us, ps, vs, axes = [], [], [], [], []
    t0: float | None = None
    max_tilt = 0.0
    while True:
        s = link.wait_state(cfg.state_timeout_s)
        if s is None:
            raise IdentifyFailed(f"no LOCAL_POSITION_NED for {cfg.state_timeout_s:g} s")
        if link.in_offboard() is False:
            raise IdentifyFailed("the vehicle left offboard (pilot, failsafe or GCS)")
        t0 = s.t_s if t0 is None else t0
        k = int(np.searchsorted(bounds, s.t_s - t0, side="right"))
        if k >= len(segs):
            break
        dp, v = np.asarray(s.pos_enu_m) - p0, np.asarray(s.vel_enu_m_s)
        if float(np.linalg.norm(dp)) > cfg.max_excursion_m:
            raise IdentifyFailed(
                f"excursion {np.linalg.norm(dp):.2f} m > {cfg.max_excursion_m:g} m"
            )
        if float(np.linalg.norm(v)) > cfg.max_speed_m_s:
            raise IdentifyFailed(f"speed {np.linalg.norm(v):.2f} m/s > {cfg.max_speed_m_s:g} m/s")
        u = -cfg.kp_1_s2 * dp - cfg.kd_1_s * v
        axis, amp, _ = segs[k]
        u[axis] += amp
        link.send_setpoint(setpoint(u, s.seq, s.t_s))
        q = link.attitude_q_enu_flu()
        if q is not None:
            max_tilt = max(max_tilt, _tilt_deg(q))
        ts.append(s.t_s)
        us.append(u)
        ps.append(dp + p0)
        vs.append(v)
        axes.append(axis if k > 0 else -1)
    rec = Record(np.array(ts), np.array(us), np.array(ps), np.array(vs), np.array(axes))
    return rec, max_tilt


def fit_record(rec: Record, bounds: FitBounds) -> tuple[AxisFit, AxisFit, AxisFit]:
    """Per axis fit over that axis's own doublets and settles (the others' steps couple into
    it through the vehicle's mixer and are not its response); FitError names the axis."""
    out = []
    for a, name in enumerate(AXES):
        w = rec.excited_axis == a
        t, u, v = rec.t_s[w], rec.u_enu_m_s2[w, a], rec.vel_enu_m_s[w, a]
        try:
            out.append(fit_axis(t, u, t, v, bounds))
        except FitError as exc:
            raise FitError(f"axis {name}: {exc}") from exc
    return out[0], out[1], out[2]


def identify(
    link: MavlinkVehicleLink,
    cfg: IdentifyConfig,
    mass_kg: float,
    g_m_s2: float,
    say: Callable[[str], None] = print,
) -> IdentifyResult:
    """The whole procedure on a connected link. Raises IdentifyRefused (nothing commanded) or
    IdentifyFailed (vehicle handed back to hold; the message says why)."""
    info = link.info
    if info is None:
        raise IdentifyRefused("not connected")
    start, heading = preflight(link, cfg, say)
    say(f"steps: {cfg.tilt_step_deg:g} deg, {cfg.thrust_step_m_s2:g} m/s^2, {cfg.step_s:g} s")
    try:
        rec, max_tilt = excite(link, cfg, mass_kg, g_m_s2, start, heading)
    except (IdentifyFailed, LinkError, KeyboardInterrupt) as exc:
        _back_to_hold(link, say)
        raise IdentifyFailed(f"aborted: {exc or type(exc).__name__}; vehicle back in hold") from exc
    except BaseException:
        _back_to_hold(link, say)
        raise
    _back_to_hold(link, say)
    try:
        fits = fit_record(rec, cfg.bounds)
    except FitError as exc:
        msg = f"{exc}; vehicle back in hold, nothing to put in a scenario"
        raise IdentifyFailed(msg, rec) from exc
    fz = fits[2]
    # a_z = K u_z + b: zero at u* = -b / K; hover thrust = assumed (g + u*) / g
    hover = info.hover_thrust_norm * (g_m_s2 - fz.offset_m_s2 / fz.gain) / g_m_s2
    res = IdentifyResult(
        info.kind.value, fits, hover, info.hover_thrust_norm, max_tilt, cfg.ts_s, rec
    )
    bad = [
        f"{n}: tau {f.tau_s:.3f} s > {TAU_MAX_S:g} s"
        for n, f in zip(AXES, fits, strict=True)
        if f.tau_s > TAU_MAX_S
    ] + [
        f"{n}: delay {f.delay_s:.3f} s > {DELAY_MAX_S:g} s"
        for n, f in zip(AXES, fits, strict=True)
        if f.delay_s > DELAY_MAX_S
    ]
    if not HOVER_RANGE[0] <= hover <= HOVER_RANGE[1]:
        bad.append(f"hover thrust {hover:.3f} outside {HOVER_RANGE}")
    if bad:
        raise IdentifyFailed(
            "implausible result (" + "; ".join(bad) + "); vehicle back in hold, nothing to put "
            f"in a scenario\n{res.table()}",
            rec,
        )
    return res


def _back_to_hold(link: MavlinkVehicleLink, say: Callable[[str], None]) -> None:
    try:
        link.hold()
        say("vehicle back in hold")
    except LinkError as exc:
        say(f"WARNING: hand-back to hold failed: {exc}; take the vehicle over")
