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


class PositionError:
    """EKF2's horizontal position error n [m, north and east] and the velocity error it implies,
    as measured on PX4 SIH against SIH's truth (``tools/real_autopilots.py sway``,
    docs/real_autopilots_sway.md): per axis a Gauss-Markov velocity error w (std, 1/e time T_w)
    that the position integrates, pulled back to the truth with time T_n (GPS fusion):

        dn/dt = w - n / T_n,    reported position = true + n + v,  velocity = true + dn/dt

    (spectrum 4 sd^2 T_w T_n^2 / ((1 + (w T_n)^2) (1 + (w T_w)^2))), v a white floor drawn at
    every step (each report sees a fresh one). Starts at 0 (aligned at take-off), stepped
    exactly for w and with w held over the step for n; its own seeded generator (the tilt
    error's draws are not moved by it)."""

    def __init__(self, seed: int) -> None:
        self._rng = random.Random(seed ^ 0x5EED_B05)
        self._w = [0.0, 0.0]
        self._n = [0.0, 0.0]
        self._white = (0.0, 0.0)
        self._w_started = False
        self._pos_time_s = 1.0
        self.enabled = False
        """True once stepped with an error > 0 (the reported state is the truth until then)."""

    def step(
        self, h: float, sd_m_s: float, vel_time_s: float, pos_time_s: float, noise_m: float
    ) -> None:
        if noise_m > 0.0:
            self.enabled = True
            self._white = (noise_m * self._rng.gauss(0.0, 1.0), noise_m * self._rng.gauss(0.0, 1.0))
        if sd_m_s <= 0.0:
            return  # the error stays where it is
        self.enabled = True
        if not self._w_started:
            self._w = [sd_m_s * self._rng.gauss(0.0, 1.0), sd_m_s * self._rng.gauss(0.0, 1.0)]
            self._w_started = True
        a = math.exp(-h / vel_time_s)
        s = sd_m_s * math.sqrt(1.0 - a * a)
        p = math.exp(-h / pos_time_s)
        for k in range(2):
            self._n[k] = p * self._n[k] + pos_time_s * (1.0 - p) * self._w[k]
            self._w[k] = a * self._w[k] + s * self._rng.gauss(0.0, 1.0)
        self._pos_time_s = pos_time_s

    def n_e_m(self) -> tuple[float, float]:
        """n + v, north and east [m]."""
        return (self._n[0] + self._white[0], self._n[1] + self._white[1])

    def rate_n_e_m_s(self) -> tuple[float, float]:
        """dn/dt, north and east [m/s]: the reported velocity's error."""
        if not self.enabled:
            return (0.0, 0.0)
        t = self._pos_time_s
        return (self._w[0] - self._n[0] / t, self._w[1] - self._n[1] / t)
