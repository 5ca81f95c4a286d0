"""The hover thrust learned in flight (mavformation/adapters/mavlink/hover.py) on a synthetic
vertical channel: a vehicle that hovers at 0.366 while MOT_THST_HOVER says 0.39 (ArduCopter
SITL's quad against its parameter file, issue 14)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavformation.adapters.mavlink.hover import HoverLearner, HoverLearning

G = 9.81
TS_S = 0.02


def _fly(learner: HoverLearner, h_true: float, s: float, seed: int = 1) -> list[float | None]:
    """``s`` seconds of offboard: thrust around the learner's current scale (a 0.5 Hz weave, the
    scale replaced whenever it learns), the vehicle accelerating as g (T / h_true - 1), its
    velocity read with 2 cm/s of noise (an EKF's)."""
    rng = np.random.default_rng(seed)
    v = np.zeros(3)
    hover, out = learner.param, []
    for k in range(round(s / TS_S)):
        t = k * TS_S
        u_z = 0.5 * math.sin(2 * math.pi * 0.5 * t)  # the MPC's vertical demand [m/s^2]
        thrust = hover * (G + u_z) / G  # what the link sends on its current scale
        v = v + np.array([0.0, 0.0, G * (thrust / h_true - 1.0)]) * TS_S
        h = learner.step(t + TS_S, v + rng.normal(0.0, 0.02, 3), thrust, True)
        if h is not None:
            hover = h
        out.append(h)
    return out


def test_it_learns_the_hover_the_vehicle_flies_within_a_percent() -> None:
    learner = HoverLearner(1, 0.39, G)
    got = _fly(learner, 0.366, 6.0)
    first = next(i for i, h in enumerate(got) if h is not None) * TS_S
    # after settle_s, then tau_s of samples
    assert first == pytest.approx(HoverLearning().settle_s + HoverLearning().tau_s, abs=0.05)
    assert learner.hover == pytest.approx(0.366, rel=0.01)


def test_an_implausible_hover_is_not_used() -> None:
    learner = HoverLearner(1, 0.39, G)
    got = _fly(learner, 0.6, 4.0)  # 1.54 x the parameter: outside x1.25
    assert all(h is None for h in got) and learner.hover is None
    assert learner.implausible == pytest.approx(0.6, rel=0.05)


def test_nothing_is_learned_outside_offboard() -> None:
    learner = HoverLearner(1, 0.39, G)
    for k in range(300):
        assert learner.step(k * TS_S, np.zeros(3), 0.39, False) is None
        assert learner.step(k * TS_S, np.zeros(3), None, True) is None
    assert learner.hover is None
