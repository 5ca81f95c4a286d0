"""The cases of a sweep and how one is flown (in any process: a Dask worker, or this one)."""

from __future__ import annotations

import itertools
import shutil
import tempfile
import time
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from mavformation.launch.faults import FaultSpec
from mavformation.scenario.legs_report import leg_metrics, read_leg_history
from mavformation.scenario.load import loads_scenario
from mavformation.scenario.offline import run_scenario
from mavformation.scenario.report import read_tracks
from mavformation.sweep.crossings import CrossingFormations, crossing_scenario_text
from mavformation.sweep.generate import random_scenario_text
from mavformation.sweep.metrics import flight_metrics
from mavformation.sweep.spec import RandomFormations, SweepSpec


@dataclass(frozen=True)
class Case:
    """One flight of a sweep: a random seed, or a scenario file with --set items."""

    case_id: str
    group: str
    seed: int | None = None
    scenario: str | None = None  # file of a grid case
    sets: tuple[str, ...] = ()  # the sweep's and the grid point's --set items
    generator: str = "random"  # of a seeded case: "random" (generate.py) or "crossings"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def sweep_cases(spec: SweepSpec) -> list[Case]:
    """Every case of ``spec``, in a fixed order (ids are stable across runs: resume)."""
    cases: list[Case] = []
    if spec.random is not None:
        lo, hi = spec.random.seeds
        group = "random" if spec.faults is None else f"random, faults {spec.faults.describe()}"
        cases += [Case(f"random-{s:06d}", group, seed=s, sets=spec.set) for s in range(lo, hi + 1)]
    if spec.crossings is not None:
        lo, hi = spec.crossings.seeds
        cases += [
            Case(f"crossings-{s:06d}", "crossings", seed=s, sets=spec.set, generator="crossings")
            for s in range(lo, hi + 1)
        ]
    for g in spec.grids:
        keys = [k for k, _ in g.set]
        for point in itertools.product(*(vals for _, vals in g.set)):
            items = tuple(f"{k}={_toml_value(v)}" for k, v in zip(keys, point, strict=True))
            label = ",".join(items) if items else "as is"
            cid = f"{g.scenario.stem}[{label}]"
            cases.append(Case(cid, cid, scenario=str(g.scenario), sets=spec.set + items))
    return cases


@dataclass(frozen=True)
class FlyOptions:
    random: RandomFormations | None
    recovery_window_s: float
    recovery_tol_m: float
    keep_dir: str | None = None  # keep each case's run directory under here
    faults: FaultSpec | None = None
    crossings: CrossingFormations | None = None


def fly_case(case: Case, opts: FlyOptions) -> dict[str, Any]:
    """Fly ``case`` offline and measure it; an error is recorded, never raised."""
    record: dict[str, Any] = {"case": case.case_id, "group": case.group, **asdict(case)}
    del record["case_id"]
    t0, c0 = time.perf_counter(), time.thread_time()
    tmp = None
    try:
        if case.seed is not None and case.generator == "crossings":
            assert opts.crossings is not None
            text = crossing_scenario_text(case.seed, opts.crossings)
            scenario = loads_scenario(text, f"<crossings seed {case.seed}>", case.sets)
        elif case.seed is not None:
            assert opts.random is not None
            text = random_scenario_text(case.seed, opts.random, opts.recovery_window_s)
            scenario = loads_scenario(text, f"<random seed {case.seed}>", case.sets)
        else:
            assert case.scenario is not None
            path = Path(case.scenario)
            scenario = loads_scenario(path.read_text(), str(path), case.sets)
        record["description"] = scenario.description
        if opts.keep_dir is not None:
            out = Path(opts.keep_dir) / case.case_id
        else:
            tmp = tempfile.mkdtemp(prefix="mavformation-sweep-")
            out = Path(tmp)
        seed = case.seed if case.seed is not None else zlib.crc32(case.case_id.encode())
        run = run_scenario(scenario, out, plots=False, medium_faults=opts.faults, fault_seed=seed)
        tracks = run.tracks if run.tracks is not None else read_tracks(out / "telemetry.csv")
        record.update(flight_metrics(scenario, tracks, opts.recovery_window_s, opts.recovery_tol_m))
        if scenario.legs:  # every leg reached within recovery_tol_m (scenario/legs_report.py)
            history = read_leg_history(out)
            record.update(leg_metrics(scenario, tracks, history, opts.recovery_tol_m))
        record["error"] = None
    except Exception as exc:  # a case that fails is recorded with its error; the sweep goes on
        record["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    record["wall_s"] = round(time.perf_counter() - t0, 3)
    record["cpu_s"] = round(time.thread_time() - c0, 3)  # this thread's CPU time: the flight
    return record
