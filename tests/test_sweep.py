"""`mavformation sweep` (issue 15, item 6): spec errors name file, key and rule before anything
runs; the generator is deterministic and keeps its promises; the metrics measure what they
say on flights built to known answers; a sweep resumes, records a failing case and goes on; and
the same sweep gives the same table in this process, on a LocalCluster, and on a Dask scheduler
and worker started here as real processes on 127.0.0.1."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mavformation.cli.main import main as cli_main
from mavformation.scenario.load import loads_scenario
from mavformation.scenario.report import Track
from mavformation.sweep.generate import random_scenario_doc, random_scenario_text
from mavformation.sweep.metrics import flight_metrics
from mavformation.sweep.run import run_sweep
from mavformation.sweep.spec import RandomFormations, load_sweep_spec

REPO = Path(__file__).resolve().parent.parent
# Short flights keep this file fast: 3-4 vehicles, 14 s, one push ending by 5 s.
SMALL = """
name = "small"
set = ["controller.solver=daqp"]
recovery_window_s = 4.0
[random]
seeds = [1, 3]
vehicles = [3, 4]
push_duration_s = [1.0, 1.0]
pushed = [1, 1]
duration_s = 11.0
"""


def _spec(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# ---------------------------------------------------------------------------- spec errors
@pytest.mark.parametrize(
    ("text", "key", "rule"),
    [
        ('name = "x"\nbogus = 1\n[random]\n', "bogus", "unknown key"),
        ("[random]\nseeds = [5, 1]\n", "random.seeds", "0 <= first <= last"),
        ("[random]\nseeds = [1, 4294967296]\n", "random.seeds", "<= 4294967295"),
        ("[random]\nwhatever = 3\n", "random.whatever", "unknown key"),
        ('[random]\nvehicles = [3, "ten"]\n', "random.vehicles", "every element must be int"),
        ('[random]\npush_kinds = ["shove"]\n', "random.push_kinds", "step, ramp or gust"),
        ('[[grid]]\nscenario = "nope.toml"\n', "grid[0].scenario", "no such file"),
        ('name = "x"\n', "random", "needs a [random] table or at least one [[grid]]"),
        ("set = [1]\n[random]\n", "set", "KEY=VALUE"),
    ],
)
def test_spec_errors_name_file_key_and_rule(tmp_path: Path, text: str, key: str, rule: str) -> None:
    path = _spec(tmp_path, text)
    with pytest.raises(ValueError) as err:
        load_sweep_spec(path)
    msg = str(err.value)
    assert str(path) in msg and f": {key}:" in msg and rule in msg, msg


def test_cli_refuses_a_bad_spec_and_an_unreachable_scheduler_before_running(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = _spec(tmp_path, "[random]\nseeds = [2, 1]\n")
    out = tmp_path / "out"
    assert cli_main(["sweep", str(bad), "--out", str(out)]) == 2
    assert "random.seeds" in capsys.readouterr().err and not out.exists()
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    good = _spec(tmp_path, SMALL)
    rc = cli_main(["sweep", str(good), "--out", str(out), "--scheduler", f"tcp://127.0.0.1:{port}"])
    assert rc == 2
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err and not out.exists()


# ---------------------------------------------------------------------------- generator
def test_generator_is_deterministic_valid_and_within_authority() -> None:
    r = RandomFormations(seeds=(1, 40))
    lateral_authority_n = 1.0 * 9.81 * math.tan(math.radians(10.0)) * math.cos(math.pi / 8)
    sizes = set()
    for seed in range(1, 41):
        text = random_scenario_text(seed, r, 8.0)
        assert text == random_scenario_text(seed, r, 8.0)
        sc = loads_scenario(text, f"seed {seed}")
        sizes.add(len(sc.vehicles))
        assert 3 <= len(sc.vehicles) <= 10
        for d in sc.disturbances:
            assert math.hypot(*d.force_enu_n) <= r.push_n[1] + 1e-3 < lateral_authority_n
            assert d.end_s + 8.0 + 1.0 <= sc.duration_s + 1e-9
            v = sc.vehicle(d.vehicle_id)
            assert v.collision, "a pushed vehicle has a neighbour to be pushed toward"
        for v in sc.vehicles:
            for rule in v.collision:
                other = sc.vehicle(rule.neighbour_id)
                assert math.dist(v.start_enu_m, other.start_enu_m) <= r.rule_radius_m + 1e-9
    assert len(sizes) > 3, "the generator should draw varied swarm sizes"
    assert random_scenario_doc(1, r, 8.0) != random_scenario_doc(2, r, 8.0)


# ---------------------------------------------------------------------------- metrics
def _track(t: np.ndarray, pos: np.ndarray, ref: np.ndarray) -> Track:
    n = len(t)
    z = np.zeros(n)
    return Track(t, pos, ref, np.full(n, 50.0), ["solved"] * n, z, z, z, z)


def test_metrics_on_flights_with_known_answers() -> None:
    text = """
name = "two"
duration_s = 20.0
settle_time_s = 1.0
[controller]
collision_axes = "all"
[formation.trajectory]
origin_enu_m = [0.0, 0.0, 2.0]
[[formation.slots]]
vehicle_id = 1
offset_m = [0.0, 0.0, 0.0]
[[formation.slots]]
vehicle_id = 2
offset_m = [0.0, 2.0, 0.0]
[[vehicles]]
vehicle_id = 1
start_enu_m = [0.0, 0.0, 2.0]
[[vehicles.collision]]
neighbour_id = 2
d_m = [0.0, 1.0, 0.0]
[[vehicles]]
vehicle_id = 2
start_enu_m = [0.0, 2.0, 2.0]
[[disturbances]]
vehicle_id = 2
kind = "step"
force_enu_n = [0.0, -1.0, 0.0]
start_s = 2.0
end_s = 5.0
"""
    sc = loads_scenario(text, "two")
    t = np.arange(0.0, 20.0001, 0.02)
    ref1 = np.tile([0.0, 0.0, 2.0], (len(t), 1))
    ref2 = np.tile([0.0, 2.0, 2.0], (len(t), 1))
    pos2 = ref2.copy()
    # vehicle 2 dips to y = 0.93 (margin -0.07) at t = 4 and is back within 0.3 m at t = 9.5
    dip = np.clip(1.0 - np.abs(t - 4.0) / 5.5, 0.0, None) * 1.07
    pos2[:, 1] -= dip
    pos2[:, 2] += 0.2 * (t > 3) * (t < 4)  # a 0.2 m climb
    m = flight_metrics(sc, {1: _track(t, ref1, ref1), 2: _track(t, pos2, ref2)}, 8.0, 0.3)
    assert m["rule_margin_m"] == pytest.approx(-0.07, abs=1e-3)
    assert m["recovered"] is True  # from 5 + 8 = 13 s on, within 0.3 m
    # |error| > 0.3 while dip > 0.3: |t - 4| < 5.5 (1 - 0.3/1.07) = 3.958 -> until t = 7.958
    assert m["recovery_s"] == pytest.approx(7.958 - 5.0, abs=0.03)
    assert m["max_climb_m"] == pytest.approx(0.2, abs=1e-9)
    assert m["min_distance_m"] == pytest.approx(0.93, abs=1e-3)
    late = flight_metrics(sc, {1: _track(t, ref1, ref1), 2: _track(t, pos2, ref2)}, 16.0, 0.3)
    assert late["recovered"] is None  # 5 + 16 s is past the flight: not judged


# ---------------------------------------------------------------------------- whole sweeps
def test_sweep_resumes_and_records_a_failing_case(tmp_path: Path) -> None:
    spec_path = _spec(
        tmp_path,
        SMALL
        + f"""
[[grid]]
scenario = "{REPO / "tools" / "scenarios" / "paper_fig8.toml"}"
[grid.set]
"duration_s" = [9.0, -1.0]
""",
    )
    spec = load_sweep_spec(spec_path)
    out = tmp_path / "out"
    first = run_sweep(spec, out, workers=0, limit=2, plots=False)
    assert [r["case"] for r in first] == ["random-000001", "random-000002"]
    lines = (out / "results.jsonl").read_text().splitlines()
    records = run_sweep(spec, out, workers=0, plots=True)
    assert len(records) == 5
    assert (out / "results.jsonl").read_text().splitlines()[:2] == lines  # the two not re-flown
    bad = [r for r in records if r["error"] is not None]
    assert len(bad) == 1 and "duration_s" in bad[0]["error"], bad
    good = [r for r in records if r["error"] is None]
    assert all(r["min_distance_m"] > 0.6 for r in good)
    table = (out / "table.md").read_text()
    assert "| random | 3 | 0 |" in table and "Errors:" in table
    assert (out / "sweep.png").stat().st_size > 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_port(port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")


@pytest.mark.integration
def test_same_table_in_process_on_a_local_cluster_and_on_a_started_scheduler(
    tmp_path: Path,
) -> None:
    spec = load_sweep_spec(_spec(tmp_path, SMALL))
    tables = []
    run_sweep(spec, tmp_path / "here", workers=0, plots=False)
    tables.append((tmp_path / "here" / "table.md").read_text())
    run_sweep(spec, tmp_path / "local", workers=2, plots=False)
    tables.append((tmp_path / "local" / "table.md").read_text())
    port = _free_port()
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", str(port), "--no-dashboard"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
    ]  # fmt: skip
    try:
        _wait_port(port, 30.0)
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", f"tcp://127.0.0.1:{port}",
                 "--nworkers", "1", "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )
        )  # fmt: skip
        run_sweep(spec, tmp_path / "remote", scheduler=f"tcp://127.0.0.1:{port}", plots=False)
        tables.append((tmp_path / "remote" / "table.md").read_text())
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    assert tables[0] == tables[1] == tables[2], tables
    assert "| random | 3 | 0 |" in tables[0]


def test_a_sweep_under_network_faults(tmp_path: Path) -> None:
    text = (
        SMALL.replace("seeds = [1, 3]", "seeds = [2, 2]")
        + "[faults]\nloss = 0.2\njitter_ms = 50.0\n"
    )
    spec = load_sweep_spec(_spec(tmp_path, text))
    assert spec.faults is not None and spec.faults.loss == 0.2
    [r] = run_sweep(spec, tmp_path / "out", workers=0, plots=False)
    assert r["error"] is None and r["group"] == "random, faults loss=0.2 jitter_ms=50"
    bad = _spec(tmp_path, SMALL + "[faults]\nloss = 2.0\n", "bad.toml")
    with pytest.raises(ValueError, match=r"faults\.loss: a probability must be in \[0, 1\]"):
        load_sweep_spec(bad)


def test_halfspace_rule_margin_is_the_ellipsoids() -> None:
    """separation_rule = "halfspace", D = [1, 1, 0]: the margin is the horizontal distance less
    1 m (a pair 0.8 m apart on each axis is 1.131 m apart: inside the paper's box, outside the
    cylinder)."""
    text = """
name = "diag"
duration_s = 4.0
settle_time_s = 1.0
[controller]
separation_rule = "halfspace"
[formation.trajectory]
origin_enu_m = [0.0, 0.0, 2.0]
[[formation.slots]]
vehicle_id = 1
offset_m = [0.0, 0.0, 0.0]
[[formation.slots]]
vehicle_id = 2
offset_m = [0.8, 0.8, 0.0]
[[vehicles]]
vehicle_id = 1
start_enu_m = [0.0, 0.0, 2.0]
[[vehicles.collision]]
neighbour_id = 2
d_m = [1.0, 1.0, 0.0]
[[vehicles]]
vehicle_id = 2
start_enu_m = [0.8, 0.8, 2.0]
"""
    sc = loads_scenario(text, "diag")
    t = np.arange(0.0, 4.0001, 0.02)
    r1 = np.tile([0.0, 0.0, 2.0], (len(t), 1))
    r2 = np.tile([0.8, 0.8, 2.5], (len(t), 1))  # z is not a rule axis
    m = flight_metrics(sc, {1: _track(t, r1, r1), 2: _track(t, r2, r2)}, 8.0, 0.3)
    assert m["rule_margin_m"] == pytest.approx(0.8 * 2**0.5 - 1.0, abs=1e-5)
