"""Vehicle ids beyond MAVLink's system ids: a scenario may name vehicles up to 65535 and flies
offline (the 1000-vehicle scenario); over MAVLink, where a vehicle id is its system id (1..254),
the swarm and the agent refuse it before anything starts (exit 2, file, key and rule)."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from mavformation.cli.main import main
from mavformation.scenario.load import ConfigError, load_scenario, require_mavlink_ids
from mavformation.scenario.offline import run_scenario

ROOT = Path(__file__).resolve().parent.parent
FIG9B = ROOT / "tools" / "scenarios" / "paper_fig9b.toml"


def _with_vehicle_300(tmp_path: Path) -> Path:
    """paper_fig9b with its vehicle 3 renamed 300 (slot, vehicle and every reference to it)."""
    text = re.sub(r"\b(vehicle_id|neighbour_id) = 3\b", r"\1 = 300", FIG9B.read_text())
    path = tmp_path / "fig9b_300.toml"
    path.write_text(text)
    return path


def test_an_id_above_254_flies_offline(tmp_path: Path) -> None:
    sc = load_scenario(_with_vehicle_300(tmp_path))
    assert [v.vehicle_id for v in sc.vehicles] == [1, 2, 300]
    sc = dataclasses.replace(sc, duration_s=0.2, settle_time_s=0.1, disturbances=())
    run_scenario(sc, tmp_path / "run", plots=False)
    rows = (tmp_path / "run" / "telemetry.csv").read_text().splitlines()
    assert any(r.split(",")[1] == "300" for r in rows[1:]), rows[:3]


def test_the_1000_vehicle_scenario_loads() -> None:
    sc = load_scenario(ROOT / "tools" / "scenarios" / "grid_1000.toml")
    assert len(sc.vehicles) == 1000
    with pytest.raises(ConfigError, match=r"vehicles\[254\]\.vehicle_id: must be in \[1, 254\]"):
        require_mavlink_ids(sc)


@pytest.mark.parametrize("command", [["swarm"], ["agent", "--vehicle-id", "300"]])
def test_mavlink_refuses_an_id_above_254(
    command: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _with_vehicle_300(tmp_path)
    argv = [command[0], str(path), *command[1:]]
    if command[0] == "swarm":
        argv += ["--out", str(tmp_path / "never")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"error: {path}: vehicles[2].vehicle_id: must be in [1, 254] to fly over MAVLink" in err
    assert not (tmp_path / "never").exists()
