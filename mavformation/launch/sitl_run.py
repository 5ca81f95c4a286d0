"""During a swarm of real autopilots: the scenario's disturbances as their simulated wind.

``start_winds`` opens the launcher's GCS link, (PX4) reads each pushed vehicle's SIH_KDV and
SIH_MASS so that the conversion uses the simulator's own values, then plays each vehicle's wind
schedule on the t = 0 its agent agreed. ``close`` stops it and writes ``<run>/winds.json``: the
model, and every PARAM_SET with how late it was sent and echoed against its mission time.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import threading
from collections.abc import Iterator
from typing import Any

from mavformation.launch.options import SwarmOptions
from mavformation.launch.sitl_gcs import GcsLink, WindPlayer
from mavformation.launch.sitl_prep import AutopilotPrep, Schedule, wind_model
from mavformation.launch.sitl_wind import ARDUCOPTER_WIND_SETUP, SihWind, wind_schedule
from mavformation.launch.supervisor import Supervisor
from mavformation.scenario.airframes import vehicle_params

VEHICLE_WAIT_S = 60.0  # the GCS link's first heartbeat of a pushed vehicle


class SitlWinds:
    def __init__(self, sup: Supervisor, opts: SwarmOptions, prep: AutopilotPrep) -> None:
        self._sup, self._opts, self._prep = sup, opts, prep
        self._gcs = GcsLink(opts.gcs_port)
        self._player: WindPlayer | None = None
        self._closed = threading.Event()
        self.models: dict[int, dict[str, Any]] = {}
        self.errors: list[str] = []
        self._thread = threading.Thread(target=self._prepare, name="winds", daemon=True)
        self._thread.start()

    def _clock_of(self, vid: int) -> float | None:
        def look() -> float | None:
            for a in self._sup.of("agent"):
                c = a.clock.get(vid)
                if c is not None:
                    return float(c["t0_unix_s"])
            return None

        t0: float | None = self._sup.snapshot(look)
        return t0

    def _prepare(self) -> None:
        kind, sc = self._opts.vehicles, self._prep.scenario
        schedules: dict[int, Schedule] = {}
        for vid, sched in self._prep.winds.items():
            seen = any(self._gcs.wait_vehicle(vid, 0.5) for _ in self._until_closed())
            if not seen or self._closed.is_set():
                self._error(f"winds: vehicle {vid} never reached the GCS link: not pushed")
                continue
            model = wind_model(kind, sc)
            if kind == "px4-sih":  # the simulator's own drag and mass, not its defaults
                kdv, mass = self._gcs.read(vid, "SIH_KDV"), self._gcs.read(vid, "SIH_MASS")
                if kdv is None or mass is None:
                    self._error(f"winds: vehicle {vid}: SIH_KDV/SIH_MASS unread: not pushed")
                    continue
                model = SihWind(kdv_n_s_m=kdv, mass_kg=mass)
                mass_kg = next(
                    vehicle_params(v).mass_kg for v in sc.vehicles if v.vehicle_id == vid
                )
                ds = [d for d in sc.disturbances if d.vehicle_id == vid]
                sched = wind_schedule(ds, model, mass_kg, sc.duration_s)
            else:  # the wind as set, at any height, without its 5 s slew (sitl_wind.py)
                bad = [k for k, v in ARDUCOPTER_WIND_SETUP.items()
                       if self._gcs.set(vid, k, v) is None]  # fmt: skip
                if bad:
                    self._error(f"winds: vehicle {vid}: {', '.join(bad)} not echoed: not pushed")
                    continue
            self.models[vid] = {"model": type(model).__name__, **dataclasses.asdict(model)}
            if kind != "px4-sih":
                self.models[vid]["setup"] = dict(ARDUCOPTER_WIND_SETUP)
            schedules[vid] = sched
        if not self._closed.is_set():
            self._player = WindPlayer(self._gcs, schedules, self._clock_of)

    def _until_closed(self) -> Iterator[None]:
        """Up to VEHICLE_WAIT_S in 0.5 s waits, ending early once closed."""
        for _ in range(int(VEHICLE_WAIT_S / 0.5)):
            if self._closed.is_set():
                return
            yield None

    def _error(self, line: str) -> None:
        self.errors.append(line)
        print(line, file=sys.stderr)

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=15.0)
        events = []
        if self._player is not None:
            self._player.close()
            events = self._player.events
        self._gcs.close()
        doc = {"models": self.models, "events": events, "errors": self.errors}
        (self._opts.out_dir / "winds.json").write_text(json.dumps(doc, indent=1) + "\n")
        unconfirmed = [e for e in events if e["confirmed_late_s"] is None]
        if unconfirmed:
            print(f"winds: {len(unconfirmed)} PARAM_SETs not echoed (see winds.json)",
                  file=sys.stderr)  # fmt: skip


def start_winds(sup: Supervisor, opts: SwarmOptions, prep: AutopilotPrep) -> SitlWinds | None:
    """The wind player of this swarm (None: no disturbance to play)."""
    if not prep.winds:
        return None
    return SitlWinds(sup, opts, prep)


__all__ = ["SitlWinds", "start_winds"]
