"""External disturbance forces applied at the plant input (world NED, newtons).

Each disturbance is active on the half-open interval ``start_s <= t < end_s`` of simulated time.
Pure: imports only numpy and the standard library.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Vec3 = tuple[float, float, float]


def _check_vec3(name: str, value: Sequence[float]) -> Vec3:
    if len(value) != 3:
        raise ValueError(f"{name}: must have 3 elements, got {len(value)}")
    out = (float(value[0]), float(value[1]), float(value[2]))
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return out


def _check_window(start_s: float, end_s: float) -> None:
    if not math.isfinite(start_s):
        raise ValueError(f"start_s: must be finite, got {start_s!r}")
    if math.isnan(end_s) or end_s == -math.inf:
        raise ValueError(f"end_s: must be a number > start_s or inf, got {end_s!r}")
    if not start_s < end_s:
        raise ValueError(f"end_s: must be > start_s ({start_s!r}), got {end_s!r}")


@dataclass(frozen=True)
class StepForce:
    """Constant force ``force_ned_n`` [N, NED] from ``start_s`` until ``end_s`` [s]."""

    force_ned_n: Vec3
    start_s: float
    end_s: float = math.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "force_ned_n", _check_vec3("force_ned_n", self.force_ned_n))
        _check_window(self.start_s, self.end_s)

    def at(self, t_s: float) -> Vec3:
        """Force [N, NED] at time ``t_s`` [s]."""
        if self.start_s <= t_s < self.end_s:
            return self.force_ned_n
        return (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RampForce:
    """Force rising linearly from 0 at ``start_s`` to ``force_ned_n`` at ``start_s + ramp_s``,
    then held until ``end_s`` [N, NED; s]."""

    force_ned_n: Vec3
    start_s: float
    ramp_s: float
    end_s: float = math.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "force_ned_n", _check_vec3("force_ned_n", self.force_ned_n))
        _check_window(self.start_s, self.end_s)
        if not (math.isfinite(self.ramp_s) and self.ramp_s > 0.0):
            raise ValueError(f"ramp_s: must be finite and > 0, got {self.ramp_s!r}")

    def at(self, t_s: float) -> Vec3:
        """Force [N, NED] at time ``t_s`` [s]."""
        if not self.start_s <= t_s < self.end_s:
            return (0.0, 0.0, 0.0)
        k = min(1.0, (t_s - self.start_s) / self.ramp_s)
        fx, fy, fz = self.force_ned_n
        return (k * fx, k * fy, k * fz)


@dataclass(frozen=True)
class GustForce:
    """Sinusoidal force ``amplitude * sin(2 pi f (t - start_s) + phase_rad)`` per NED axis [N]."""

    amplitude_ned_n: Vec3
    frequency_hz: float
    start_s: float
    end_s: float = math.inf
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        amplitude = _check_vec3("amplitude_ned_n", self.amplitude_ned_n)
        object.__setattr__(self, "amplitude_ned_n", amplitude)
        _check_window(self.start_s, self.end_s)
        if not (math.isfinite(self.frequency_hz) and self.frequency_hz > 0.0):
            raise ValueError(f"frequency_hz: must be finite and > 0, got {self.frequency_hz!r}")
        if not math.isfinite(self.phase_rad):
            raise ValueError(f"phase_rad: must be finite, got {self.phase_rad!r}")

    def at(self, t_s: float) -> Vec3:
        """Force [N, NED] at time ``t_s`` [s]."""
        if not self.start_s <= t_s < self.end_s:
            return (0.0, 0.0, 0.0)
        s = math.sin(2.0 * math.pi * self.frequency_hz * (t_s - self.start_s) + self.phase_rad)
        ax, ay, az = self.amplitude_ned_n
        return (s * ax, s * ay, s * az)


Disturbance = StepForce | RampForce | GustForce


def force_at(disturbances: Sequence[Disturbance], t_s: float) -> NDArray[np.float64]:
    """Sum of all disturbance forces at time ``t_s`` [s]: shape (3,), NED, newtons."""
    fx = fy = fz = 0.0
    for d in disturbances:
        dx, dy, dz = d.at(t_s)
        fx += dx
        fy += dy
        fz += dz
    return np.array((fx, fy, fz), dtype=np.float64)
