"""Disturbance forces as PX4 SIH / ArduCopter SITL wind (launch/sitl_wind.py), against each
simulator's drag law as its source writes it (re-stated here, independently of the module)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavformation.launch.sitl_wind import (
    SAMPLE_S,
    ArduCopterQuadWind,
    SihWind,
    WindRefused,
    air_density_kg_m3,
    wind_schedule,
)
from mavformation.scenario.schema import DisturbanceSpec

DIRECTIONS_ENU = [(0.0, -1.58), (1.0, 0.0), (-0.7, 0.7), (0.3, 2.0)]


def sih_drag_ned(kdv: float, v_ned: np.ndarray, wind_n: float, wind_e: float) -> np.ndarray:
    """sih.cpp: _v_apparent_N = _v_N + _v_wind_N; _Fa_E = -_KDV * _v_apparent_N."""
    return -kdv * (v_ned + np.array([wind_n, wind_e, 0.0]))


@pytest.mark.parametrize("f_enu", DIRECTIONS_ENU)
def test_sih_wind_adds_the_force_at_any_velocity(f_enu: tuple[float, float]) -> None:
    model = SihWind(kdv_n_s_m=0.8, mass_kg=1.5)
    p = model.params((f_enu[0], f_enu[1], 0.0), vehicle_mass_kg=1.0)
    want_ned = 1.5 * np.array([f_enu[1], f_enu[0], 0.0])  # the same acceleration on 1.5 kg
    for v in (np.zeros(3), np.array([0.5, -0.3, 0.1])):
        added = sih_drag_ned(0.8, v, p["SIH_WIND_N"], p["SIH_WIND_E"]) - sih_drag_ned(0.8, v, 0, 0)
        np.testing.assert_allclose(added, want_ned, atol=1e-12)


def test_arducopter_area_cd_is_what_sitl_prints() -> None:
    # arducopter --model quad prints "Suggested EK3_DRAG_BCOEF_* = 17.209" (mass / areaCd)
    m = ArduCopterQuadWind()
    assert m.mass_kg / m.area_cd_m2 == pytest.approx(17.209, abs=5e-4)


def test_air_density_isa() -> None:
    assert air_density_kg_m3(0.0) == pytest.approx(1.225, abs=1e-4)
    assert air_density_kg_m3(1000.0) == pytest.approx(1.1117, abs=2e-4)  # ISA table


def arducopter_force_ned(m: ArduCopterQuadWind, spd: float, direction_deg: float) -> np.ndarray:
    """SIM_Aircraft::update_wind, SIM_Frame / SIM_Motor drag, hovering still, heading north."""
    d = math.radians(direction_deg)
    wind_ef = -spd * np.array([math.cos(d), math.sin(d), 0.0])
    v_air = np.zeros(3) - wind_ef  # velocity_air_ef = velocity_ef - wind_ef (body = NED here)
    rho = air_density_kg_m3(m.alt_amsl_m)
    quad = m.area_cd_m2 * 0.5 * rho * v_air**2 * np.sign(v_air)
    t_motor = m.mass_kg * 9.80665 / m.motors
    factor = m.mdrag_coef * math.sqrt(rho * m.disc_area_m2 / m.motors)
    momentum = m.motors * factor * v_air * math.sqrt(t_motor)
    return -(quad + momentum)[:2]


@pytest.mark.parametrize("f_enu", DIRECTIONS_ENU)
def test_arducopter_wind_gives_the_force(f_enu: tuple[float, float]) -> None:
    m = ArduCopterQuadWind(alt_amsl_m=600.0)
    p = m.params((f_enu[0], f_enu[1], 0.0), vehicle_mass_kg=1.0)
    got = arducopter_force_ned(m, p["SIM_WIND_SPD"], p["SIM_WIND_DIR"])
    np.testing.assert_allclose(got, 3.0 * np.array([f_enu[1], f_enu[0]]), atol=1e-9)
    assert 0.0 <= p["SIM_WIND_DIR"] < 360.0


def test_fig10_push_is_a_north_wind_of_about_4_m_s() -> None:
    p = ArduCopterQuadWind(alt_amsl_m=600.0).params((0.0, -1.58, 0.0), 1.0)
    assert p["SIM_WIND_DIR"] == 0.0 and 4.0 < p["SIM_WIND_SPD"] < 4.3  # SITL.md: "about 4 m/s"


def d(kind: str = "step", **kw: object) -> DisturbanceSpec:
    base: dict[str, object] = {"vehicle_id": 2, "kind": kind, "force_enu_n": (0.0, -1.0, 0.0),
                               "start_s": 2.0, "end_s": 4.0}  # fmt: skip
    base.update(kw)
    return DisturbanceSpec(**base)  # type: ignore[arg-type]


def test_step_schedule_on_then_calm() -> None:
    s = wind_schedule([d()], SihWind(), 1.0, 10.0)
    assert s == [(2.0, {"SIH_WIND_N": 1.0, "SIH_WIND_E": -0.0}),
                 (4.0, {"SIH_WIND_N": -0.0, "SIH_WIND_E": -0.0})]  # fmt: skip


def test_ramp_and_gust_are_sampled_and_summed() -> None:
    ramp = d("ramp", ramp_s=1.0, end_s=math.inf)
    s = wind_schedule([ramp], SihWind(), 1.0, 5.0)
    ts = [t for t, _ in s]
    assert ts[0] == 2.0 and np.allclose(np.diff(ts[: int(1.0 / SAMPLE_S) + 1]), SAMPLE_S)
    winds = [p["SIH_WIND_N"] for _, p in s]
    assert winds[-1] == pytest.approx(1.0) and all(
        b >= a for a, b in zip(winds[:-1], winds[1:], strict=True)
    )
    assert ts[-1] <= 3.0 + 1e-9  # held once ramped: no more sets to the end of the mission
    gust = d("gust", frequency_hz=1.0, force_enu_n=(2.0, 0.0, 0.0))
    both = dict(wind_schedule([d(), gust], SihWind(), 1.0, 10.0))
    t = 2.0 + 2 * SAMPLE_S  # step -1 N north plus gust 2 sin(2 pi 0.2) N east
    assert both[t]["SIH_WIND_N"] == pytest.approx(1.0)
    assert both[t]["SIH_WIND_E"] == pytest.approx(-2.0 * math.sin(2 * math.pi * 0.2))


def test_vertical_force_refused_naming_it() -> None:
    with pytest.raises(WindRefused, match=r"step \[0.0, -1.0, 0.5\] N on vehicle 2 at t = 2-4 s"):
        wind_schedule([d(force_enu_n=(0.0, -1.0, 0.5))], ArduCopterQuadWind(), 1.0, 10.0)


@pytest.mark.parametrize("kind", ["px4-sih", "ardupilot-sitl"])
def test_fig10_scenario_schedules_vehicle_2s_push(kind: str) -> None:
    """The launcher's path from a loaded scenario (the vehicle's mass from its profile, as the
    scenario keeps only the keys its file sets) to the wind schedule of the pushed vehicle."""
    from pathlib import Path

    from mavformation.launch.sitl_prep import wind_model, winds
    from mavformation.scenario.load import load_scenario

    sc = load_scenario(Path(__file__).resolve().parents[2] / "tools/scenarios/paper_fig10.toml")
    sched = winds(sc, kind, wind_model(kind, sc))
    assert sorted(sched) == [2]
    (t_on, on), (t_off, off) = sched[2]  # the step on at 8 s and calm at its end, 14 s
    assert (t_on, t_off) == (pytest.approx(8.0), pytest.approx(14.0))
    if kind == "px4-sih":  # -F / KDV with the model's KDV = 1 N s/m on the scenario's 1 kg
        assert on == {"SIH_WIND_N": pytest.approx(1.58), "SIH_WIND_E": 0.0}
        assert off == {"SIH_WIND_N": 0.0, "SIH_WIND_E": 0.0}
    else:  # a north wind of about 4 m/s (test_fig10_push_is_a_north_wind_of_about_4_m_s)
        assert on["SIM_WIND_DIR"] == 0.0 and 4.0 < on["SIM_WIND_SPD"] < 4.3
        assert off["SIM_WIND_SPD"] == 0.0
