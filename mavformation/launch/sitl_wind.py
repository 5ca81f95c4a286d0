"""A scenario's disturbances on simulated real autopilots, as wind (pure: no I/O, no clock).

Our vehicles take a disturbance as a force at the plant input; PX4 SIH and ArduCopter SITL can
only be pushed by their simulated wind (SIH_WIND_N/E; SIM_WIND_SPD/DIR). A force F [N] on the
scenario's vehicle of mass m [kg] is the acceleration F / m; the wind that gives the simulator's
vehicle (mass m_sim) that acceleration while it hovers still is the wind whose drag is
F_sim = F m_sim / m. Each simulator's drag model (read from its source, the commits of
docs/real_autopilots.md):

- PX4 SIH (src/modules/simulation/simulator_sih/sih.cpp, generate_force_and_torques): linear
  drag Fa = -SIH_KDV (v_N + w_N), with w_N = (SIH_WIND_N, SIH_WIND_E, 0) added to the vehicle's
  NED velocity as the apparent velocity. The wind adds exactly the constant force -SIH_KDV w_N
  whatever the vehicle's velocity, so w = -F_sim / SIH_KDV is exact (SIH_KDV 1 N/(m/s),
  SIH_MASS 1 kg by default: 1 m/s of wind ~ 1 N).
- ArduCopter SITL, --model quad (libraries/SITL/SIM_Frame.cpp, SIM_Motor.cpp, SIM_Aircraft.cpp):
  the air velocity v_air = v - wind_ef, wind_ef = -SIM_WIND_SPD (cos DIR, sin DIR, 0) (DIR: where
  the wind comes from, degrees from north); per body axis a quadratic drag
  0.5 rho areaCd v_air|v_air| and each motor's momentum drag mdrag sqrt(rho A_prop T_motor) v_air.
  areaCd comes from the frame's reference point (Frame::init): at refSpd 15.08 m/s and refAngle
  45 deg the total drag is m g tan(45 deg), minus the momentum drag there (3 kg quad: 0.174 m^2,
  which SITL prints as "EK3_DRAG_BCOEF = m / areaCd = 17.209"). At hover (T_motor = m g / 4,
  level, heading north: body x, y = north, east, as the launcher's homes and the kept heading
  give) the drag is separable per axis, D(v) = k v|v| + c v, and the wind per axis solves
  D(w) = F_sim. Exact while the vehicle's own velocity along the force is ~0 and its tilt
  small (10 deg: cos = 0.985); the vehicle's own drag, in both simulators, stays theirs.
- ArduCopter SITL does not apply SIM_WIND_SPD as set (libraries/AP_HAL_SITL/SITL_State.cpp,
  SITL_State::_simulator_servos, the wind it passes to the model): it slews it with the time
  constant SIM_WIND_TC (default 5 s, floor 0.1 s), and under the default SIM_WIND_T = 0
  ("square law") scales it by sqrt(h / SIM_WIND_T_ALT) below SIM_WIND_T_ALT = 60 m: at the
  paper's 2 m, 0.18 of the speed. The launcher sets ``ARDUCOPTER_WIND_SETUP`` (SIM_WIND_T = 1,
  no height law; SIM_WIND_TC = 0.1 s, its floor) before the first wind, so the wind above is
  the wind the model sees, a step reaching it with a 0.1 s lag.
- Neither takes a vertical wind that acts as a vertical force: a disturbance with an Up
  component is refused.

Ramps and gusts are sampled every ``SAMPLE_S`` as successive PARAM_SETs.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from mavformation.scenario.schema import DisturbanceSpec

SAMPLE_S = 0.1  # ramps and gusts: one wind update per this many seconds
ARDUCOPTER_WIND_SETUP = {"SIM_WIND_T": 1.0, "SIM_WIND_TC": 0.1}  # no height law, fastest slew
_G = 9.80665


class WindRefused(ValueError):
    """A disturbance that this simulator's wind cannot apply (a message naming it)."""


def describe(d: DisturbanceSpec) -> str:
    end = "" if math.isinf(d.end_s) else f"-{d.end_s:g}"
    return f"{d.kind} {list(d.force_enu_n)} N on vehicle {d.vehicle_id} at t = {d.start_s:g}{end} s"


def force_enu_n(d: DisturbanceSpec, t_s: float) -> tuple[float, float, float]:
    """The disturbance's force at mission time ``t_s`` (DisturbanceSpec's definition)."""
    if not d.start_s <= t_s < d.end_s:
        return (0.0, 0.0, 0.0)
    if d.kind == "ramp":
        assert d.ramp_s is not None
        s = min(1.0, (t_s - d.start_s) / d.ramp_s)
    elif d.kind == "gust":
        assert d.frequency_hz is not None
        s = math.sin(2.0 * math.pi * d.frequency_hz * (t_s - d.start_s))
    else:
        s = 1.0
    return (s * d.force_enu_n[0], s * d.force_enu_n[1], s * d.force_enu_n[2])


def air_density_kg_m3(alt_amsl_m: float) -> float:
    """ISA troposphere density (AP_Baro::get_air_density_for_alt_amsl, below 11 km)."""
    h = alt_amsl_m * 6356766.0 / (6356766.0 + alt_amsl_m)  # geopotential altitude
    t_k = 288.15 - 0.0065 * h
    return float(1.225 * (t_k / 288.15) ** (_G / (0.0065 * 287.05287) - 1.0))


@dataclass(frozen=True)
class SihWind:
    """PX4 SIH: SIH_WIND_N/E for a force (linear drag SIH_KDV; SIH_MASS the simulated mass)."""

    kdv_n_s_m: float = 1.0
    mass_kg: float = 1.0

    def __post_init__(self) -> None:
        if not (self.kdv_n_s_m > 0.0 and self.mass_kg > 0.0):
            raise ValueError(f"SIH_KDV and SIH_MASS must be > 0, got {self}")

    def params(
        self, f_enu_n: tuple[float, float, float], vehicle_mass_kg: float
    ) -> dict[str, float]:
        k = self.mass_kg / vehicle_mass_kg
        f_n, f_e = k * f_enu_n[1], k * f_enu_n[0]
        # + 0.0: no -0.0 (a calm wind reads 0)
        return {
            "SIH_WIND_N": -f_n / self.kdv_n_s_m + 0.0,
            "SIH_WIND_E": -f_e / self.kdv_n_s_m + 0.0,
        }


@dataclass(frozen=True)
class ArduCopterQuadWind:
    """ArduCopter SITL ``--model quad``: SIM_WIND_SPD/DIR for a force (Frame's default model)."""

    mass_kg: float = 3.0
    ref_spd_m_s: float = 15.08
    ref_angle_deg: float = 45.0
    ref_alt_m: float = 593.0
    disc_area_m2: float = 0.385
    mdrag_coef: float = 0.2
    motors: int = 4
    alt_amsl_m: float = 593.0  # where it flies (the air density)

    @property
    def area_cd_m2(self) -> float:
        """Frame::init: the reference drag less the reference momentum drag, at refSpd."""
        rho = air_density_kg_m3(self.ref_alt_m)
        tilt = math.radians(self.ref_angle_deg)
        drag = self.mass_kg * _G * math.tan(tilt)
        thrust = self.mass_kg * _G / math.cos(tilt)
        v_bf = self.ref_spd_m_s * math.cos(tilt)
        momentum = (
            math.cos(tilt) * self.mdrag_coef * v_bf * math.sqrt(thrust * rho * self.disc_area_m2)
        )
        return max(0.0, drag - momentum) / (0.5 * rho * self.ref_spd_m_s**2)

    def drag_coefficients(self) -> tuple[float, float]:
        """(k, c) of D(v) = k v|v| + c v [N] per body axis at hover."""
        rho = air_density_kg_m3(self.alt_amsl_m)
        t_motor = self.mass_kg * _G / self.motors
        a_prop = self.disc_area_m2 / self.motors
        c = self.motors * self.mdrag_coef * math.sqrt(rho * a_prop * t_motor)
        return 0.5 * rho * self.area_cd_m2, c

    def wind_for(self, force_n: float) -> float:
        """The air velocity along one axis whose drag is ``force_n`` (D odd: same sign)."""
        k, c = self.drag_coefficients()
        f = abs(force_n)
        w = f / c if k == 0.0 else (-c + math.sqrt(c * c + 4.0 * k * f)) / (2.0 * k)
        return math.copysign(w, force_n)

    def params(
        self, f_enu_n: tuple[float, float, float], vehicle_mass_kg: float
    ) -> dict[str, float]:
        k = self.mass_kg / vehicle_mass_kg
        w_n, w_e = self.wind_for(k * f_enu_n[1]), self.wind_for(k * f_enu_n[0])
        spd = math.hypot(w_n, w_e)
        # wind_ef = -SPD (cos DIR, sin DIR) must be (w_n, w_e): DIR = atan2(-w_e, -w_n)
        direction = math.degrees(math.atan2(-w_e, -w_n)) % 360.0 if spd > 0.0 else 0.0
        return {"SIM_WIND_SPD": spd, "SIM_WIND_DIR": direction}


WindModel = SihWind | ArduCopterQuadWind


def wind_schedule(
    disturbances: Iterable[DisturbanceSpec],
    model: WindModel,
    vehicle_mass_kg: float,
    duration_s: float,
) -> list[tuple[float, dict[str, float]]]:
    """(mission time [s], parameters to set) for one vehicle's disturbances, in time order:
    the wind of the summed forces at each change (steps) and every SAMPLE_S (ramps, gusts),
    back to calm at the end. WindRefused for a vertical component."""
    ds = list(disturbances)
    for d in ds:
        if d.force_enu_n[2] != 0.0:
            raise WindRefused(
                f"the disturbance {describe(d)} has a vertical component: the simulator's wind "
                "cannot push vertically"
            )
    times: set[float] = set()
    for d in ds:
        end = min(d.end_s, duration_s)
        times.update((d.start_s, end))
        if d.kind != "step":
            n = int((end - d.start_s) / SAMPLE_S)
            times.update(d.start_s + j * SAMPLE_S for j in range(1, n + 1))
    out: list[tuple[float, dict[str, float]]] = []
    last: dict[str, float] | None = None
    for t in sorted(x for x in times if x <= duration_s):
        f = [0.0, 0.0, 0.0]
        for d in ds:
            fd = force_enu_n(d, t)
            f = [a + b for a, b in zip(f, fd, strict=True)]
        p = model.params((f[0], f[1], f[2]), vehicle_mass_kg)
        if p != last:
            out.append((t, p))
            last = p
    return out


__all__ = [
    "SAMPLE_S",
    "ArduCopterQuadWind",
    "SihWind",
    "WindModel",
    "WindRefused",
    "air_density_kg_m3",
    "describe",
    "force_enu_n",
    "wind_schedule",
]
