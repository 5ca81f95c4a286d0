"""What one lockstep fault does to paper_fig9b on the px4 profile with the exact solver (the
K2-signed-secure lockstep test's twin), modelled offline and compared with the clean run.

- ``--lost N``: vehicle 2 solves steps K .. K+N-1 with vehicle 1's state of step K-1, as the
  lockstep agent does when vehicle 1's states of those steps never arrive while later ones do
  (``has_step`` holds on a later state; ``neighbours_at`` then gives the newest older one,
  silently, no miss counted). Zenoh drops a put when its queue is full (the publishers'
  congestion control is DROP, zenoh's default).
- ``--vehicle-miss``: vehicle 2's step K is flown on the command of step K-1 (its setpoint came
  after sim-vehicles' --lockstep-timeout released the step; counted as lockstep_miss).

    .venv/bin/python tools/lockstep_lost_state.py [--k 866] [--lost 1 3 5] [--vehicle-miss]
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mavformation.agent.loop import AgentLoop
from mavformation.scenario import offline
from mavformation.scenario.load import load_scenario, profile_overrides
from mavformation.scenario.report import read_tracks

FIG9B = Path(__file__).resolve().parent / "scenarios" / "paper_fig9b.toml"
SETS = (*profile_overrides("px4"), "controller.solver=daqp")
VID, RULE_NEIGHBOUR = 2, 1


class _LostStates:
    """A bus whose rule-neighbour state is held at step K-1 over steps K .. K+N-1."""

    def __init__(self, bus: Any, k: int, lost: int) -> None:
        self.bus, self.k, self.lost, self.step = bus, k, lost, -1
        self.held: Any = None

    def neighbours(self) -> Mapping[int, Any]:
        view = self.bus.neighbours()
        self.step += 1
        if self.step == self.k - 1:
            self.held = view[RULE_NEIGHBOUR]
        if self.k <= self.step < self.k + self.lost:
            return {**dict(view.items()), RULE_NEIGHBOUR: self.held}
        return view

    def __getattr__(self, name: str) -> Any:
        return getattr(self.bus, name)


def fly(out: Path, k: int, lost: int = 0, vehicle_miss: bool = False) -> Path:
    """The offline run with the fault (none: the clean twin); its telemetry.csv."""

    class Loop(AgentLoop):
        def __init__(self, agent: Any, link: Any, bus: Any) -> None:
            if agent.cfg.vehicle_id == VID and lost:
                bus = _LostStates(bus, k, lost)
            super().__init__(agent, link, bus)

    class Link(offline.InMemoryVehicleLink):
        def send_setpoint(self, sp: Any) -> None:
            if not (vehicle_miss and self.vehicle_id == VID and self.seq == k):
                super().send_setpoint(sp)  # else: the step flies the previous command

    made: list[Link] = []

    def link(*args: Any) -> Link:
        made.append(lk := Link(*args))
        lk.vehicle_id = len(made)  # the scenario's vehicles in order: ids 1, 2, 3
        return lk

    saved = offline.AgentLoop, offline.InMemoryVehicleLink
    offline.AgentLoop, offline.InMemoryVehicleLink = Loop, link  # type: ignore[misc, assignment]
    try:
        out.mkdir(parents=True, exist_ok=True)
        offline.run_scenario(load_scenario(FIG9B, SETS), out, record_timing=False, plots=False)
    finally:
        offline.AgentLoop, offline.InMemoryVehicleLink = saved  # type: ignore[misc]
    return out / "telemetry.csv"


def compare(clean: Path, faulty: Path) -> str:
    a, b = read_tracks(clean), read_tracks(faulty)
    d = np.abs(a[VID].pos - b[VID].pos).max(axis=1)
    nz = np.nonzero(d > 0)[0]
    first = f"from t = {a[VID].t_s[nz[0]]:.2f} s" if len(nz) else "none"
    others = max(float(np.abs(a[v].pos - b[v].pos).max()) for v in a if v != VID)
    return f"vehicle {VID}: max {d.max() * 1e6:.0f} um, {first}; others max {others * 1e6:.0f} um"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--k", type=int, default=866, help="the faulty step (default 866: 17.32 s)")
    p.add_argument("--lost", type=int, nargs="*", default=[1, 3, 5])
    p.add_argument("--vehicle-miss", action="store_true")
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        clean = fly(Path(tmp) / "clean", a.k)
        for n in a.lost:
            got = compare(clean, fly(Path(tmp) / f"lost{n}", a.k, lost=n))
            print(f"vehicle 1's states of steps {a.k}..{a.k + n - 1} lost: {got}")
        if a.vehicle_miss:
            got = compare(clean, fly(Path(tmp) / "miss", a.k, vehicle_miss=True))
            print(f"vehicle 2's step {a.k} on the previous command: {got}")


if __name__ == "__main__":
    main()
