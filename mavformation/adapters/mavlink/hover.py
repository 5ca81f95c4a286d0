"""The hover thrust of an ArduPilot vehicle, which sets the link's thrust scale (max_thrust_n =
m g / hover, core/frames.py): MOT_THST_HOVER read again before offboard, then learned in flight
from the vertical channel (HoverLearner; docs/agent_mavlink.md)."""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np

from mavformation.adapters.mavlink.config import MavlinkLinkConfig
from mavformation.adapters.mavlink.handshake import VehicleInfo
from mavformation.adapters.mavlink.session import LinkError, Session
from mavformation.agent.ports import OwnState
from mavformation.core.frames import max_thrust_from_hover

log = logging.getLogger(__name__)


def relearn_hover(s: Session, cfg: MavlinkLinkConfig, info: VehicleInfo) -> VehicleInfo:
    """ArduCopter learns MOT_THST_HOVER while it hovers in its own modes (the climb of a ground
    start, a hold): read it again just before offboard, not the value at connect."""
    try:
        p = s.read_params(["MOT_THST_HOVER"], [], cfg.param_timeout_s, 0.0)
        learnt = float(p["MOT_THST_HOVER"])
        max_thrust_n = max_thrust_from_hover(cfg.mass_kg, cfg.g_m_s2, learnt)
    except (LinkError, ValueError, KeyError) as exc:
        log.warning("vehicle %d: MOT_THST_HOVER not read again (%s): keeping %.3f",
                    info.sysid, exc, info.hover_thrust_norm)  # fmt: skip
        return info
    log.info("vehicle %d: MOT_THST_HOVER %.4f at offboard (%.4f at connect)", info.sysid,
             learnt, info.hover_thrust_norm)  # fmt: skip
    return dataclasses.replace(info, hover_thrust_norm=learnt, max_thrust_n=max_thrust_n)


@dataclass(frozen=True)
class HoverLearning:
    """The hover thrust learned in flight from the vertical channel (HoverLearner).

    tau_s: averaging time of the specific force and the thrust sent [s]. settle_s: samples skipped
    after offboard is taken (the switch's transient) [s]. max_ratio: a learned hover outside
    [parameter / max_ratio, parameter * max_ratio] is implausible (a wrong mass in the scenario,
    or thrust that does not mean thrust): not used, said once. update_s: the thrust scale is
    replaced at most this often [s]."""

    tau_s: float = 1.0
    settle_s: float = 0.3
    max_ratio: float = 1.25
    update_s: float = 0.2

    def __post_init__(self) -> None:
        for name in ("tau_s", "settle_s", "update_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name}: must be finite and > 0 s, got {v!r}")
        if not (math.isfinite(self.max_ratio) and self.max_ratio > 1.0):
            raise ValueError(f"max_ratio: must be finite and > 1, got {self.max_ratio!r}")


class HoverLearner:
    """In offboard the vehicle's specific force is |a + g e3| = T g / h: T the normalised thrust
    sent (GUID_OPTIONS bit 3: thrust), a its acceleration (from consecutive velocities), h the
    thrust that hovers it. T and a averaged over tau_s: h = g mean(T) / |mean(a) + g e3|."""

    def __init__(
        self, sysid: int, param_hover: float, g_m_s2: float, cfg: HoverLearning | None = None
    ) -> None:
        self.sysid, self.param, self.g = sysid, param_hover, g_m_s2
        self.cfg = cfg if cfg is not None else HoverLearning()
        self.hover: float | None = None  # the last plausible learned value
        self.implausible: float | None = None  # the last implausible one (said once)
        self.said = 0.0  # the last value logged
        self._reset()

    def _reset(self) -> None:
        self._since_s: float | None = None
        self._prev: tuple[float, np.ndarray] | None = None
        self._a = np.zeros(3)
        self._t = self._span_s = 0.0
        self._next_s = 0.0

    def step(
        self, t_s: float, vel_enu_m_s: np.ndarray, thrust_norm: float | None, offboard: bool
    ) -> float | None:
        """A new state (vehicle time, velocity) and the thrust last sent; a new hover thrust
        to fly with, or None."""
        c = self.cfg
        if not offboard or thrust_norm is None:
            self._reset()
            return None
        prev, self._prev = self._prev, (t_s, vel_enu_m_s)
        if self._since_s is None:
            self._since_s = t_s
        if prev is None or not 0.0 < t_s - prev[0] <= 0.2 or t_s - self._since_s < c.settle_s:
            return None
        dt = t_s - prev[0]
        a = (vel_enu_m_s - prev[1]) / dt
        if self._span_s == 0.0:
            self._a, self._t = a, thrust_norm
        alpha = min(1.0, dt / c.tau_s)
        self._a = self._a + alpha * (a - self._a)  # averaged before |.|: noise would bias it up
        self._t += alpha * (thrust_norm - self._t)
        self._span_s += dt
        ax, ay, az = (float(x) for x in self._a)
        s = math.sqrt(ax * ax + ay * ay + (az + self.g) ** 2)
        if self._span_s < c.tau_s or t_s < self._next_s or s <= 0.0:
            return None
        self._next_s = t_s + c.update_s
        h = self.g * self._t / s
        if not self.param / c.max_ratio <= h <= self.param * c.max_ratio or not 0.0 < h < 1.0:
            if self.implausible is None:
                log.error(
                    "vehicle %d: hover thrust learned in flight %.3f is implausible against "
                    "MOT_THST_HOVER %.3f (outside x%.2f either way): not used; check the "
                    "scenario's mass and that thrust means thrust (GUID_OPTIONS bit 3)",
                    self.sysid, h, self.param, c.max_ratio,
                )  # fmt: skip
            self.implausible = h
            return None
        self.hover = h
        return h


def learned_info(
    learner: HoverLearner,
    info: VehicleInfo,
    cfg: MavlinkLinkConfig,
    own: OwnState,
    thrust_norm: float | None,
    offboard: bool,
) -> VehicleInfo | None:
    """The link's new VehicleInfo once ``learner`` has a (new) hover thrust from this state."""
    h = learner.step(own.t_s, own.vel_enu_m_s, thrust_norm, offboard)
    if h is None:
        return None
    if abs(h - learner.said) > 0.01 * learner.param:
        learner.said = h
        log.info("vehicle %d: hover thrust learned in flight %.4f (was %.4f, parameter %.4f)",
                 info.sysid, h, info.hover_thrust_norm, learner.param)  # fmt: skip
    if cfg.learn_hover == "measure":  # checked against the parameter, not flown
        return None
    max_thrust_n = max_thrust_from_hover(cfg.mass_kg, cfg.g_m_s2, h)
    return dataclasses.replace(info, hover_thrust_norm=h, max_thrust_n=max_thrust_n,
                               hover_source="learned in flight")  # fmt: skip
