"""A run directory's telemetry.csv (+ scenario.toml) as a recording: runs of any version.

The telemetry has positions, references, thrust and commanded tilt per vehicle per step; it has
no plan, no collision bounds and no attitude, so a replayed recording shows bodies at their
commanded tilt direction only where known (level otherwise), trails, slots, pair separations
against D, thrust and tilt against the cone, and the scenario's disturbances.
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np

from mavformation.scenario.load import load_scenario
from mavformation.view.samples import VehicleSample


class ReplayError(Exception):
    pass


def _float(row: dict[str, str], key: str, where: str) -> float:
    try:
        return float(row[key])
    except KeyError:
        raise ReplayError(f"{where}: no column {key!r}") from None
    except ValueError:
        raise ReplayError(f"{where}: column {key!r}: not a number: {row[key]!r}") from None


def read_samples(path: Path) -> list[list[VehicleSample]]:
    """telemetry.csv as samples grouped by step (rows of equal t_s), in file order."""
    steps: list[list[VehicleSample]] = []
    last_t: float | None = None
    with path.open(newline="") as fh:
        for n, row in enumerate(csv.DictReader(fh), start=2):
            where = f"{path}:{n}"
            t = _float(row, "t_s", where)
            pos = np.array([_float(row, k, where) for k in ("x_m", "y_m", "z_m")])
            ref = np.array([_float(row, k, where) for k in ("ref_x_m", "ref_y_m", "ref_z_m")])
            s = VehicleSample(
                vehicle_id=int(_float(row, "vehicle", where)),
                t_s=t, pos_enu_m=pos, ref_enu_m=ref,
                thrust_n=_float(row, "thrust_n", where),
                tilt_cmd_deg=_float(row, "tilt_deg", where),
                q_cmd_enu_flu=None, q_enu_flu=None, plan_enu_m=None,
                safe_lo_enu_m=None, safe_hi_enu_m=None,
            )  # fmt: skip
            if last_t is None or not math.isclose(t, last_t, abs_tol=1e-9):
                steps.append([])
                last_t = t
            steps[-1].append(s)
    return steps


def replay_to_rrd(run_dir: Path, rrd_path: Path) -> int:
    """Write ``rrd_path`` from ``run_dir``'s telemetry.csv and scenario.toml; sample count."""
    for name in ("telemetry.csv", "scenario.toml"):
        if not (run_dir / name).is_file():
            raise ReplayError(f"{run_dir / name}: missing (a run directory has both)")
    from mavformation.view.recorder import SwarmRecorder
    from mavformation.view.viewer import open_stream

    scenario = load_scenario(run_dir / "scenario.toml")
    steps = read_samples(run_dir / "telemetry.csv")
    rec = open_stream(f"{scenario.name}-replay", rrd_path)
    recorder = SwarmRecorder(rec, scenario, flush_every=3000)  # type: ignore[arg-type]
    recorder.log_static()
    for step in steps:
        recorder.add_step(step)
    recorder.close()
    del rec
    return recorder.samples


def record_run(run_dir: Path) -> Path | None:
    """A run's ``recording.rrd`` from its telemetry.csv + scenario.toml, after the flight (the
    SIL swarm's collect step); said in one line. A recording that cannot be made is said and
    changes nothing else: the run is over, and its telemetry is the record."""
    target = run_dir / "recording.rrd"
    try:
        n = replay_to_rrd(run_dir, target)
    except ImportError as exc:
        print(f"recording: rerun-sdk is not importable ({exc}); no {target}", file=sys.stderr)
        return None
    except (ReplayError, OSError, RuntimeError, ValueError) as exc:
        print(f"recording: {target} not written: {exc}", file=sys.stderr)
        return None
    print(f"  recording: {target} ({n} samples from telemetry.csv; replay: mavformation view "
          f"{run_dir})")  # fmt: skip
    return target
