"""The offline runner writes the same bytes as the runner the digests were recorded from.

Speed work on the runner, the agent step and the physics must not change a single flown bit:
tests/data/telemetry_sha256.json holds the SHA-256 of telemetry.csv of the paper scenarios
(reproducible runs: no wall-clock timings) and of two variants (the exact solver, the px4
profile), recorded by tools/telemetry_digests.py from the commit it names. The paper runs are
the session's shared ones (tests/conftest.py), so only the two variants add run time.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parent.parent
RECORD = json.loads((REPO / "tests" / "data" / "telemetry_sha256.json").read_text())


def _tool() -> ModuleType:
    name = "telemetry_digests"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, REPO / "tools" / f"{name}.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def test_the_record_covers_every_case() -> None:
    tool = _tool()
    assert sorted(RECORD["sha256"]) == sorted((*tool.PAPER, *tool.EXTRA))


@pytest.mark.parametrize("name", _tool().PAPER)
def test_paper_scenario_bytes_unchanged(name: str, paper_runs) -> None:  # type: ignore[no-untyped-def]
    got = _tool().digest(paper_runs(name) / "telemetry.csv")
    assert got == RECORD["sha256"][name], f"{name}: telemetry.csv changed"


@pytest.mark.parametrize("case", _tool().EXTRA)
def test_variant_bytes_unchanged(case: str, tmp_path: Path) -> None:
    tool = _tool()
    got = tool.digest(tool.run_case(case, tmp_path / "run"))
    assert got == RECORD["sha256"][case], f"{case}: telemetry.csv changed"
