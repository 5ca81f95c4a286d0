"""Offline twins of the SIL runs: the same scenario through ``mavformation scenario run``'s
runner, once per session, for the lockstep tests to compare against row by row; and scenario
files written for a test (a variant of a file, three vehicles hovering in a line).

The SIL swarm tests fly a realistic vehicle profile by default, as `make swarm` does (issue 10:
CI sees a real autopilot's inner loop): the launcher is given ``--profile PROFILE`` (the vehicles
fly PX4's inner loop on the SIH airframe, the MPC models it), and the offline twins load the same
items (``PROFILE_SETS``). A test that checks a paper figure's own numbers flies the paper's plant,
``profile=None``: on ``px4`` the controller does not hold Fig 9(b)'s bound offline either
(vehicle 2 at y = 2.99 m against 3.45 m; docs/mpc.md, issue 10 item 1).

Lockstep SIL against offline, and why two bounds (docs/lockstep.md). With the exact solver the
SIL path computes what the offline runner computes: equal to the telemetry's 1e-6 m. With OSQP
(the default) the agents' processes round differently in the last bits (array alignment picks
other SIMD paths), and OSQP's iteration count is not continuous in its input: a step that
converges within the rescue cap in one process is handed to DAQP in the other, and the runs
then differ by about OSQP's tolerance, amplified over the flight. Measured on Fig 9(b): 0.0,
0.72, 1.07, 1.18 mm for caps of 300, 1000, 200, 500 iterations.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from mavformation.scenario.load import load_scenario, profile_overrides
from tests.support.procs import REPO

SCENARIOS = REPO / "tools" / "scenarios"
FIG9B = SCENARIOS / "paper_fig9b.toml"
PROFILE = "px4"
PROFILE_SETS = profile_overrides(PROFILE)
EXACT = ("controller.solver=daqp",)
EXACT_EQUAL_M = 1e-6  # the telemetry's resolution
OSQP_EQUAL_M = 2e-3


def offline_telemetry(
    tmp_path_factory: pytest.TempPathFactory, scenario: Path, sets: tuple[str, ...]
) -> Path:
    """telemetry.csv of the offline run of ``scenario`` with ``--set`` items ``sets``."""
    from mavformation.scenario.offline import run_scenario

    out = tmp_path_factory.mktemp(f"offline_{scenario.stem}")
    t0 = time.monotonic()
    run_scenario(load_scenario(scenario, sets), out, record_timing=False, plots=False)
    print(f"offline {scenario.stem} {' '.join(sets)}: {time.monotonic() - t0:.1f} s wall")
    return out / "telemetry.csv"


@pytest.fixture(scope="session")
def offline_fig9b(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """telemetry.csv of the offline run of paper_fig9b.toml (once per session)."""
    return offline_telemetry(tmp_path_factory, FIG9B, ())


@pytest.fixture(scope="session")
def offline_fig9b_exact(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same on the ``PROFILE`` vehicles with the exact solver (``EXACT``): the twin of
    ``swarm_cli_cmd(..., sets=EXACT)``."""
    return offline_telemetry(tmp_path_factory, FIG9B, (*PROFILE_SETS, *EXACT))


def scenario_variant(src: Path, dst: Path, **top_level: float) -> Path:
    """A copy of a scenario with some top-level numbers (duration_s, ...) replaced."""
    lines = src.read_text().splitlines()
    for key, value in top_level.items():
        hits = [i for i, ln in enumerate(lines) if ln.split("=")[0].strip() == key]
        assert len(hits) == 1, f"{src}: {key} not found once"
        lines[hits[0]] = f"{key} = {value!r}"
    dst.write_text("\n".join(lines) + "\n")
    return dst
