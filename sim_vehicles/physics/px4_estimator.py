"""The attitude error of PX4's estimator (EKF2) as the px4 profile's inner loop sees it.

PX4 holds its *estimated* attitude to the setpoint, so an estimator tilt error b moves the true
thrust direction by -b: an acceleration disturbance of g tan(b) that no state the agent sees
reveals. Measured on PX4 SIH (release/1.18) against SIH's truth in PX4's own logs
(``tools/real_autopilots.py ekf``, docs/real_autopilots_ekf.md): per vehicle-flight a constant
that differs from flight to flight about a small common mean, and about it a wander of a few
seconds' correlation time. Modelled per NED axis as the common mean, plus a constant offset drawn
once per vehicle, plus a first-order Gauss-Markov process, discretised exactly, all from a
seeded generator (deterministic runs; each vehicle its own seed). Pure: imports only the
standard library.
"""

from __future__ import annotations

import math
import random

from sim_vehicles.physics.loop_math import Quat, from_rotation_vector, qmul

G_M_S2 = 9.80665


class TiltBias:
    """The vehicle's offset and the wander x(t) [m/s^2 of acceleration equivalent, north and
    east] about the mean, stepped by ``step``; the parameters are read at every call (PX4
    profile: live SIM_EKF_TILT_*)."""

    def __init__(self, seed: int) -> None:
        self._rng = random.Random(seed)
        self._z0 = (self._rng.gauss(0.0, 1.0), self._rng.gauss(0.0, 1.0))  # stationary start
        self._offset = (self._rng.gauss(0.0, 1.0), self._rng.gauss(0.0, 1.0))  # this vehicle's
        self.constant_ne_m_s2: tuple[float, float] | None = None
        """Set: the vehicle's constant error, north and east [m/s^2], in place of the mean and
        the drawn offset (a twin of a flight whose estimator error was measured)."""
        self._x: list[float] | None = None
        self._key = (-1.0, -1.0, -1.0)
        self._a = self._s = 0.0

    def step(self, h: float, std_m_s2: float, time_s: float) -> None:
        if self._x is None:
            self._x = [std_m_s2 * self._z0[0], std_m_s2 * self._z0[1]]
        if std_m_s2 <= 0.0:
            return  # the wander stops where it is
        if (h, std_m_s2, time_s) != self._key:  # x <- a x + s w, a = e^(-h/T), s = std (1-a^2)^.5
            self._key, self._a = (h, std_m_s2, time_s), math.exp(-h / time_s)
            self._s = std_m_s2 * math.sqrt(1.0 - self._a * self._a)
        for k in range(2):
            self._x[k] = self._a * self._x[k] + self._s * self._rng.gauss(0.0, 1.0)

    def n_e_m_s2(
        self, mean_n_m_s2: float, mean_e_m_s2: float, offset_sd_m_s2: float = 0.0
    ) -> tuple[float, float]:
        """b = mean + offset_sd z_vehicle + x(t), north and east [m/s^2] (constant_ne_m_s2 + x(t)
        where that is set)."""
        x = self._x or [0.0, 0.0]
        if self.constant_ne_m_s2 is not None:
            return (self.constant_ne_m_s2[0] + x[0], self.constant_ne_m_s2[1] + x[1])
        o = self._offset
        return (
            mean_n_m_s2 + offset_sd_m_s2 * o[0] + x[0],
            mean_e_m_s2 + offset_sd_m_s2 * o[1] + x[1],
        )

    def estimate(
        self, q_ned_frd: Quat, mean_n_m_s2: float, mean_e_m_s2: float, offset_sd_m_s2: float = 0.0
    ) -> Quat:
        """The estimator's attitude: the true one tilted so that its thrust axis leans b / g
        further north and east (a world-frame rotation about east by -b_n / g and about north
        by +b_e / g)."""
        b_n, b_e = self.n_e_m_s2(mean_n_m_s2, mean_e_m_s2, offset_sd_m_s2)
        rot = from_rotation_vector((math.atan(b_e / G_M_S2), -math.atan(b_n / G_M_S2), 0.0))
        return qmul(rot, q_ned_frd)
