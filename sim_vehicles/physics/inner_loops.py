"""The realistic profiles' inner loops (sim_vehicles.physics.profiles): one type and one factory.

``Px4InnerLoop`` (inner_loop_px4.py) and ``ArduCopterInnerLoop`` (inner_loop_arducopter.py) share
an interface: ``reset(q_ned_frd, thrust_norm)``, ``setpoint(ref, attitude)`` on each new setpoint,
``actuators(s, ref, attitude, thrust_norm, h) -> u`` per physics substep (u_i in [0, 1]: the
fraction of rotor i's maximum thrust), ``gains``, ``rate_sp``. Pure: standard library only.
"""

from __future__ import annotations

from sim_vehicles.physics.inner_loop_arducopter import (
    ARDU_MIX_ROLL,
    ArduCopterInnerLoop,
    ardu_mix,
    ardu_throttle_boosted,
    sqrt_controller,
)
from sim_vehicles.physics.inner_loop_px4 import (
    PX4_MIX_ROLL,
    Px4InnerLoop,
    px4_allocate,
    px4_attitude_rate_setpoint,
    px4_reference_step,
)
from sim_vehicles.physics.profiles import ArduCopterGains, Px4Gains

__all__ = [
    "ARDU_MIX_ROLL",
    "PX4_MIX_ROLL",
    "ArduCopterInnerLoop",
    "InnerLoop",
    "Px4InnerLoop",
    "ardu_mix",
    "ardu_throttle_boosted",
    "make_inner_loop",
    "px4_allocate",
    "px4_attitude_rate_setpoint",
    "px4_reference_step",
    "sqrt_controller",
]

InnerLoop = Px4InnerLoop | ArduCopterInnerLoop


def make_inner_loop(
    gains: Px4Gains | ArduCopterGains, hover_throttle: float, seed: int = 0
) -> InnerLoop:
    """A fresh inner loop for ``gains``; ``hover_throttle`` is MOT_THST_HOVER (ArduCopter),
    ``seed`` the PX4 estimator error's (one per vehicle)."""
    if isinstance(gains, Px4Gains):
        return Px4InnerLoop(gains, seed)
    return ArduCopterInnerLoop(gains, hover_throttle)
