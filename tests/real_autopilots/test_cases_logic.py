"""The pure parts of tools/real_autopilots*.py (no autopilot needed: these run in CI): cutting a
paper scenario down to the vehicles flown, and the metrics of docs/real_autopilots.md."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from mavformation.scenario.load import load_scenario  # noqa: E402
from tools.real_autopilots_cases import (  # noqa: E402
    cut_scenario,
    fig10_metrics,
    rms_difference,
    slot_metrics,
)

FIG10 = REPO / "tools" / "scenarios" / "paper_fig10.toml"


def test_cut_keeps_one_vehicle_its_slot_and_no_foreign_rules(tmp_path: Path) -> None:
    p = cut_scenario(FIG10, tmp_path / "c.toml", [1], "ground", None, ("controller.rho=1.0",))
    sc = load_scenario(p, [])  # valid: the loader refuses rules naming absent vehicles
    assert [v.vehicle_id for v in sc.vehicles] == [1]
    assert sc.start == "ground" and sc.controller.rho == 1.0
    assert all(not v.collision for v in sc.vehicles) and not sc.disturbances


def test_cut_keeps_the_push_on_three_vehicles(tmp_path: Path) -> None:
    sc = load_scenario(cut_scenario(FIG10, tmp_path / "c.toml", [1, 2, 3], "air", None), [])
    assert [d.vehicle_id for d in sc.disturbances] == [2]


def _tel(t: np.ndarray, err_y: np.ndarray, tilt: float = 1.0) -> dict[str, np.ndarray]:
    z = np.zeros_like(t)
    return {"t_s": t, "x_m": z, "y_m": 2 + err_y, "z_m": z + 2, "ref_x_m": z, "ref_y_m": z + 2,
            "ref_z_m": z + 2, "tilt_deg": z + tilt, "qp_solve_us": z + 500.0,
            "qp_rescued": (t > 9).astype(float)}  # fmt: skip


def test_slot_metrics_after_settling() -> None:
    t = np.arange(0, 20, 0.02)
    err = np.where(t < 8, 1.0, 0.1 * np.sin(2 * np.pi * 0.5 * t))  # big before 8 s: ignored
    m = slot_metrics(_tel(t, err), 8.0)
    assert m["sway_pp_m"] == pytest.approx(0.2, abs=1e-3)
    assert m["max_error_m"] == pytest.approx(0.1, abs=1e-3)
    assert m["tilt_mean_deg"] == 1.0 and m["qp_p50_ms"] == 0.5
    assert m["rescued_share"] == pytest.approx(11 / 12, abs=0.01)


def test_rms_difference_of_error_traces() -> None:
    t = np.arange(0, 20, 0.02)
    a, b = _tel(t, np.full_like(t, 0.05)), _tel(t + 0.01, np.full_like(t, 0.02))
    assert rms_difference(a, a, 8.0) == 0.0
    assert rms_difference(a, b, 8.0) == pytest.approx(0.03, abs=1e-9)


def test_fig10_metrics_distance_and_height() -> None:
    t = np.arange(0, 20, 0.02)
    one = _tel(t, np.zeros_like(t))
    two = _tel(t, np.where(t > 10, 0.9, 1.5))
    two["z_m"] = two["z_m"] + np.where(t > 12, 0.4, 0.0)
    m = fig10_metrics({1: one, 2: two}, 5.0)
    assert m["min_dy_12_m"] == pytest.approx(0.9)
    assert m["max_height_error_2_m"] == pytest.approx(0.4)


def test_swarm_figures_doc_is_its_json_rendered() -> None:
    """docs/real_autopilots_swarm.md is `tools/real_autopilots.py swarm --from-json` of the
    results beside it: no number typed by hand."""
    import json

    from tools.real_autopilots_swarm import render

    doc = json.loads((REPO / "docs" / "real_autopilots_swarm.json").read_text())
    text = render(doc, "tools/real_autopilots.py swarm --from-json")
    assert (REPO / "docs" / "real_autopilots_swarm.md").read_text() == text


def test_sway_bands_and_coherence_of_known_signals() -> None:
    """tools/real_autopilots_sway.py: a 5 Hz sine of amplitude A has RMS A / sqrt(2), all in
    the 2-25 Hz band (Hann's main lobe, +-2 bins of 0.2 Hz, stays inside it: < 1 % leaks); a
    copy of a 0.7 Hz sine scaled by 2 plus independent noise is coherent with it in the
    0.5-1 Hz band and has gain 2 there."""
    import numpy as np

    from tools.real_autopilots_sway import BANDS_HZ, FS_HZ, bands, coherence

    t = np.arange(0.0, 60.0, 1.0 / FS_HZ)
    rms = bands(0.01 * np.sin(2 * np.pi * 5.0 * t))
    k = BANDS_HZ.index((2.0, 25.0))
    assert rms[k] == pytest.approx(0.01 / np.sqrt(2), rel=0.02)
    assert sum(r * r for i, r in enumerate(rms) if i != k) < 0.01 * rms[k] ** 2
    x = 0.01 * np.sin(2 * np.pi * 0.7 * t)
    k = BANDS_HZ.index((0.5, 1.0))
    y = 2 * x + 1e-4 * np.random.default_rng(1).standard_normal(len(t))
    coh, gain = coherence(y, x)
    assert coh[k] > 0.99 and gain[k] == pytest.approx(2.0, rel=0.01)


def test_sway_doc_is_its_json_rendered() -> None:
    """docs/real_autopilots_sway.md is `tools/real_autopilots.py sway` of the flights whose
    results sit beside it: no number typed by hand."""
    import json

    from tools.real_autopilots_sway import render

    doc = json.loads((REPO / "docs" / "real_autopilots_sway.json").read_text())
    text = render(doc["flights"], doc["fit"], doc["cmd"])
    assert (REPO / "docs" / "real_autopilots_sway.md").read_text() == text


def test_swarm_observer_doc_is_its_json_rendered() -> None:
    """docs/real_autopilots_swarm_observer.md: `swarm --from-json` of the merged results beside
    it (Fig 10 with the px4 preset's disturbance observer)."""
    import json

    from tools.real_autopilots_swarm import render

    doc = json.loads((REPO / "docs" / "real_autopilots_swarm_observer.json").read_text())
    text = render(doc, "tools/real_autopilots.py swarm --from-json")
    assert (REPO / "docs" / "real_autopilots_swarm_observer.md").read_text() == text


def test_scaled_push_keeps_the_files_share_of_the_authority(tmp_path: Path) -> None:
    """`swarm`'s "push scaled to its mass": on the arducopter airframe (3 kg) the scaled file's
    push is the file's acceleration on the file's vehicle (1.58 m/s^2, 98.9 % of
    g tan 10 deg cos(pi/8)); unscaled it is a third of it."""
    from tools.real_autopilots_swarm import push_of, scaled_scenario

    hs = REPO / "tools" / "scenarios" / "paper_fig10_halfspace.toml"
    a_file, share_file = push_of(hs, None)
    a_light, _ = push_of(hs, "arducopter")
    a_scaled, share = push_of(scaled_scenario(hs, tmp_path / "s.toml", "arducopter"), "arducopter")
    assert a_file == pytest.approx(1.58) and share_file == pytest.approx(0.9887, abs=1e-4)
    assert a_light == pytest.approx(a_file / 3.0)
    assert a_scaled == pytest.approx(a_file, rel=1e-6) and share == pytest.approx(share_file)


def test_swarm_halfspace_doc_is_its_json_rendered() -> None:
    """docs/real_autopilots_swarm_halfspace.md: `swarm --scenario ...halfspace.toml
    --from-json` of the results beside it."""
    import json

    from tools.real_autopilots_swarm import render

    doc = json.loads((REPO / "docs" / "real_autopilots_swarm_halfspace.json").read_text())
    text = render(doc, "tools/real_autopilots.py swarm --from-json",
                  "real_autopilots_swarm_halfspace.json")  # fmt: skip
    assert (REPO / "docs" / "real_autopilots_swarm_halfspace.md").read_text() == text


def test_paper_table_metrics_of_known_tracks() -> None:
    """tools/lag_paper_table.py's checks: Fig 10's distance and height from 6 s (a dip before
    the rules are on does not count), Fig 11's closest pair, and the targets' directions."""
    from tools.lag_paper_table import held, metrics

    t = np.arange(0.0, 20.0, 0.02)

    def track(y: np.ndarray, dz: float = 0.0) -> np.ndarray:
        z = np.full_like(t, 2.0)
        return np.column_stack([t, 0.5 * t, y, z + np.where(t > 10, dz, 0.0), 0.5 * t, y, z])

    one = track(np.where(t < 5, 1.5, 2.0))
    two = track(np.where(t > 12, 3.05, 3.1), dz=0.25)
    three = track(np.full_like(t, 0.6))
    m10 = metrics("paper_fig10", {1: one, 2: two})
    assert m10["fig10_sep_m"] == pytest.approx(1.05) and m10["fig10_dz_m"] == pytest.approx(0.25)
    m11 = metrics("paper_fig11", {1: one, 2: two, 3: three})
    assert m11["fig11_min_sep_m"] == pytest.approx(0.9)  # 1-3 before 5 s: Fig 11 counts from 0
    assert held("fig10_sep_m", 0.96) and not held("fig10_sep_m", 0.959)
    assert held("fig8_err_m", 0.049) and not held("fig8_err_m", 0.05)


def test_paper_table_doc_is_its_json_rendered() -> None:
    """docs/real_autopilots_paper_figures.md: `tools/lag_paper_table.py --from-json`."""
    import json

    from tools.lag_paper_table import render

    doc = json.loads((REPO / "docs" / "real_autopilots_paper_figures.json").read_text())
    assert (REPO / "docs" / "real_autopilots_paper_figures.md").read_text() == render(doc)


def test_swarm_wind_doc_is_its_json_rendered() -> None:
    """docs/real_autopilots_swarm_wind.md: paper_fig10 on ArduCopter SITL with the launcher's
    SIM_WIND_T/TC setup, `swarm --from-json` of the results beside it."""
    import json

    from tools.real_autopilots_swarm import render

    doc = json.loads((REPO / "docs" / "real_autopilots_swarm_wind.json").read_text())
    text = render(
        doc, "tools/real_autopilots.py swarm --from-json", "real_autopilots_swarm_wind.json"
    )
    assert (REPO / "docs" / "real_autopilots_swarm_wind.md").read_text() == text
