"""The run directory's telemetry.csv: one row per vehicle per control step, flushed as it goes.

Shared by the offline runner and the SIL launcher, so both produce the same columns. Rows are
flushed every ``flush_every`` rows and on close, so a killed run leaves a readable file up to its
last flush.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import TextIO

from mavformation.agent.control import StepReport

COLUMNS = (
    "t_s",
    "vehicle",
    "x_m",
    "y_m",
    "z_m",
    "vx_m_s",
    "vy_m_s",
    "vz_m_s",
    "ref_x_m",
    "ref_y_m",
    "ref_z_m",
    "thrust_n",
    "tilt_deg",
    "qp_status",
    "qp_iterations",
    "qp_solve_us",
    "max_violation_m",
    "qp_rescued",
    "fallback",
)


_ROW = "%.3f,%d," + "%.6f," * 11 + "%s,%d,%s,%.6f,%d,%d\r\n"


def _f(v: float) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.6f}"


class TelemetryWriter:
    def __init__(self, path: Path, *, record_timing: bool = True, flush_every: int = 200) -> None:
        self.path = path
        self._fh: TextIO = path.open("w", newline="")
        self._w = csv.writer(self._fh)
        self._w.writerow(COLUMNS)
        self._timing = record_timing
        self._flush_every = flush_every
        self._pending = 0

    def write(self, vehicle_id: int, r: StepReport) -> None:
        solve = f"{r.solve_time_us:.1f}" if self._timing else ""
        p, v, ref = r.pos_enu_m, r.vel_enu_m_s, r.ref_enu_m
        # One %-format per row: the csv module's output ("\r\n", no quoting needed here),
        # with the row formatted field by field only where "%.6f" would write inf, not nan.
        line = _ROW % (
            r.t_s, vehicle_id, p[0], p[1], p[2], v[0], v[1], v[2], ref[0], ref[1], ref[2],
            r.thrust_n, r.tilt_deg, r.status.value, r.iterations, solve, r.max_violation_m,
            r.rescued, r.fallback,
        )  # fmt: skip
        if "inf" in line:
            self._w.writerow(
                (
                    f"{r.t_s:.3f}",
                    vehicle_id,
                    *(_f(v) for v in r.pos_enu_m),
                    *(_f(v) for v in r.vel_enu_m_s),
                    *(_f(v) for v in r.ref_enu_m),
                    _f(r.thrust_n),
                    _f(r.tilt_deg),
                    r.status.value,
                    r.iterations,
                    solve,
                    _f(r.max_violation_m),
                    int(r.rescued),
                    int(r.fallback),
                )
            )
        else:
            self._fh.write(line)
        self._pending += 1
        if self._pending >= self._flush_every:
            self.flush()

    def flush(self) -> None:
        self._fh.flush()
        self._pending = 0

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()
