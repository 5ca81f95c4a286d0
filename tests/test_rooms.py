"""The rooms' import rules (issue 11), checked on the source: the pure physics imports nothing of
the autopilot, MAVLink or the OS; the code that flies (core, agent, adapters, the shared leaf
package) imports nothing of the simulator; no private name is imported across modules."""

from __future__ import annotations

import ast
import dataclasses
import subprocess
import sys
import typing
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# the standard library's pure parts; random for seeded generators only (px4_estimator's EKF error)
STDLIB_OK = {"__future__", "math", "dataclasses", "typing", "collections", "functools", "enum"}
STDLIB_OK |= {"random"}


def _imports(path: Path) -> list[tuple[str, list[str]]]:
    """(module, names) of every import statement in ``path`` (names empty for ``import m``)."""
    out: list[tuple[str, list[str]]] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.module, [a.name for a in node.names]))
    return out


def _files(*rooms: str) -> list[Path]:
    files = [p for room in rooms for p in sorted((REPO / room).rglob("*.py"))]
    assert files, rooms  # a moved room must not make the rule vacuous
    return files


def test_physics_imports_only_numpy_stdlib_maths_and_itself() -> None:
    bad = []
    for f in _files("sim_vehicles/physics"):
        for mod, _ in _imports(f):
            top = mod.split(".")[0]
            ok = mod.startswith("sim_vehicles.physics") or top == "numpy" or top in STDLIB_OK
            if not ok:
                bad.append(f"{f.relative_to(REPO)}: {mod}")
    assert bad == []


def test_code_that_flies_imports_nothing_of_the_simulator() -> None:
    rooms = ("mavformation/core", "mavformation/agent", "mavformation/adapters", "mavlink_common")
    bad = [
        f"{f.relative_to(REPO)}: {mod}"
        for f in _files(*rooms)
        for mod, _ in _imports(f)
        if mod.split(".")[0] == "sim_vehicles"
    ]
    assert bad == []


# Every module of the rooms that fly and the agent's command, imported in a fresh interpreter,
# then a scenario loaded as ``mavformation agent`` loads it: no sim_vehicles module may be loaded.
_FLYING_IMPORTS = """
import importlib, pkgutil, sys
for room in ("mavformation.core", "mavformation.agent", "mavformation.adapters", "mavlink_common"):
    pkg = importlib.import_module(room)
    for info in pkgutil.walk_packages(pkg.__path__, room + "."):
        importlib.import_module(info.name)
import mavformation.cli.agent
from mavformation.scenario.load import load_scenario
sc = load_scenario("tools/scenarios/paper_fig9b.toml", ["vehicle_defaults.profile=px4"],
                   airframes=False)
assert [v.profile for v in sc.vehicles] == ["px4"] * 3
print(" ".join(sorted(m for m in sys.modules if m.split(".")[0] == "sim_vehicles")))
"""


def test_code_that_flies_loads_nothing_of_the_simulator_transitively() -> None:
    out = subprocess.run(
        [sys.executable, "-c", _FLYING_IMPORTS],
        cwd=REPO, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == []


def test_scenario_vehicle_keys_are_the_simulators() -> None:
    """The scenario's description of the vehicle keys (no simulator import) names every field
    of sim_vehicles' VehicleParams with its type (or None: the profile's value), and the profiles
    the simulator has."""
    from mavformation.scenario import vehicle_keys
    from sim_vehicles.physics.params import VehicleParams
    from sim_vehicles.physics.profiles import DEFAULT_PROFILE, PROFILE_NAMES

    sim = typing.get_type_hints(VehicleParams)
    described = typing.get_type_hints(vehicle_keys.VehicleParamValues)
    assert [f.name for f in dataclasses.fields(vehicle_keys.VehicleParamValues)] == [
        f.name for f in dataclasses.fields(VehicleParams)
    ]
    assert described == {name: tp | None for name, tp in sim.items()}
    assert vehicle_keys.PROFILE_NAMES == PROFILE_NAMES
    assert typing.get_args(vehicle_keys.ProfileName) == PROFILE_NAMES
    assert vehicle_keys.DEFAULT_PROFILE == DEFAULT_PROFILE


def test_no_private_name_imported_across_modules() -> None:
    bad = [
        f"{f.relative_to(REPO)}: {mod}.{name}"
        for f in _files("mavformation", "sim_vehicles", "mavlink_common", "tools")
        for mod, names in _imports(f)
        if mod.split(".")[0] in ("mavformation", "sim_vehicles", "mavlink_common")
        for name in names
        if name.startswith("_")
    ]
    assert bad == []


def test_no_module_over_400_lines() -> None:
    long = {
        str(f.relative_to(REPO)): n
        for f in _files("mavformation", "sim_vehicles", "mavlink_common")
        if (n := len(f.read_text().splitlines())) > 400
    }
    assert long == {}
