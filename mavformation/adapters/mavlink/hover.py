"""The hover thrust of an ArduPilot vehicle (MOT_THST_HOVER), which sets the link's thrust scale
(max_thrust_n = m g / hover, core/frames.py)."""

from __future__ import annotations

import dataclasses
import logging

from mavformation.adapters.mavlink.config import MavlinkLinkConfig
from mavformation.adapters.mavlink.handshake import VehicleInfo
from mavformation.adapters.mavlink.session import LinkError, Session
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
