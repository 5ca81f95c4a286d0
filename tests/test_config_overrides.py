"""Scenario files: any mutation loads or is a ConfigError; --set KEY=VALUE overrides and the run
directory's copy of the scenario as flown."""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mavformation.scenario.load import ConfigError, Scenario, load_scenario, loads_scenario
from tests.support.scenario_text import BASE, SCENARIOS, SRC

# --- property: any mutation loads or is a ConfigError ---------------------------------------------

LINES = BASE.splitlines()
KEYS = sorted(set(re.findall(r"^(\w+) =", BASE, re.M)) | {"vehicle_defaults", "params", "x"})
TOML_VALUES = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda f: (
            "nan" if math.isnan(f) else ("inf" if f > 0 else "-inf") if math.isinf(f) else repr(f)
        )
    ),
    st.sampled_from(
        [
            "true",
            "false",
            '"air"',
            '"gust"',
            '"quad_x"',
            '""',
            "[]",
            "[1, 2]",
            "[0, 0, 0]",
            "[1.0, 2.0, 3.0, 4.0]",
            '["a", 1, 2]',
            "[[1, 2, 3]]",
            "{}",
            "{ a = 1 }",
            "{ vehicle_id = 1 }",
            "1979-05-27",
            "07:32:00",
            "1979-05-27T07:32:00Z",
            "9" * 400,
            "0",
            "-0.0",
            "1e-300",
            "255",
            "[0, 0.6, 0]",
        ]
    ),
    st.text(max_size=8).map(lambda s: '"' + s.replace("\\", "").replace('"', "") + '"'),
)


@st.composite
def mutated(draw: st.DrawFn) -> str:
    lines = list(LINES)
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(
            st.sampled_from(["value", "value", "delete", "duplicate", "insert", "char", "move"])
        )
        if op == "value" and " = " in lines[i]:
            lines[i] = lines[i].split(" = ")[0] + " = " + draw(TOML_VALUES)
        elif op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "insert":
            lines.insert(i, f"{draw(st.sampled_from(KEYS))} = {draw(TOML_VALUES)}")
        elif op == "char" and lines[i]:
            j = draw(st.integers(0, len(lines[i]) - 1))
            c = draw(st.sampled_from(list('[]{}=".,#0-9a_ \n')))
            lines[i] = lines[i][:j] + c + lines[i][j + 1 :]
        elif op == "move":
            lines.insert(draw(st.integers(0, len(lines))), lines.pop(i))
        if not lines:
            lines = [""]
    return "\n".join(lines) + "\n"


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_mutations_load_or_raise_config_error(text: str) -> None:
    try:
        s = loads_scenario(text, SRC)
    except ConfigError as err:
        assert str(err).startswith(f"{SRC}: ") and err.key and err.rule
    else:
        assert isinstance(s, Scenario)


# --- --set KEY=VALUE overrides and the run directory's copy -----------------------------------


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_the_toml_writer_round_trips_every_scenario_file(path: Path) -> None:
    import tomli_w  # what writes the run directory's scenario.toml (config.effective_toml)

    doc = tomllib.loads(path.read_text())
    assert tomllib.loads(tomli_w.dumps(doc)) == doc


def test_set_overrides_values_and_the_copy_is_the_scenario_as_flown(tmp_path: Path) -> None:
    from mavformation.scenario.load import write_scenario_copy

    fig10 = SCENARIOS / "paper_fig10.toml"
    sets = ("controller.neighbour_prediction=constant_velocity", "duration_s=12.5",
            "formation.trajectory.speed_m_s=0.25", 'controller.solver="daqp"')  # fmt: skip
    sc = load_scenario(fig10, sets)
    base = load_scenario(fig10)
    assert sc.controller.neighbour_prediction == "constant_velocity"
    assert sc.controller.solver == "daqp" and sc.duration_s == 12.5
    assert sc.formation.trajectory.speed_m_s == 0.25
    assert sc.vehicles == base.vehicles and sc.disturbances == base.disturbances
    assert sc.source == str(fig10) and sc.overrides == sets
    assert write_scenario_copy(sc, tmp_path / "scenario.toml")
    copy = load_scenario(tmp_path / "scenario.toml")
    assert dataclasses.replace(copy, source=sc.source, overrides=sets) == sc
    assert (tmp_path / "scenario.toml").read_text().startswith("# paper_fig10.toml with --set")
    assert write_scenario_copy(base, tmp_path / "plain.toml")  # no --set: the file verbatim
    assert (tmp_path / "plain.toml").read_text() == fig10.read_text()


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("controller.neighbour_prediction=sideways",
         "(with --set controller.neighbour_prediction=sideways): controller.neighbour_prediction: "
         "must be one of"),
        ("controller.bogus=1", "controller.bogus: unknown key"),
        ("vehicles.ts=1", "--set: vehicles.ts: vehicles is an array of tables: edit the file"),
        ("controller=1", "--set: controller: is a table or array of tables"),
        ("duration_s", "--set: duration_s: must be KEY=VALUE"),
        ('controller.solver="daqp', "--set: controller.solver: not a TOML value"),
        ("controller.eta=-1", "controller.eta: "),
    ],
)  # fmt: skip
def test_a_bad_set_item_names_the_key_and_the_rule(item: str, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_scenario(SCENARIOS / "paper_fig10.toml", [item])


def test_the_cli_refuses_a_bad_set_before_starting_anything(tmp_path: Path) -> None:
    import subprocess
    import sys

    out = tmp_path / "run"
    for sub in (["scenario", "run"], ["swarm"]):
        p = subprocess.run(
            [sys.executable, "-m", "mavformation.cli", *sub, str(SCENARIOS / "paper_fig10.toml"),
             "--out", str(out), "--set", "controller.horizon_n=0"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert p.returncode == 2, p.stderr
        assert "controller.horizon_n" in p.stderr and "--set" in p.stderr
        assert not out.exists()
