"""Offline runner: the same agent code per vehicle against simulated airframes, in memory.

No sockets and a simulated clock: a scenario file always gives the same trajectories (and, with
``record_timing=False``, the same bytes). Each control step k (t = k Ts):
  1. every vehicle's state at t is published (ENU, seq = k) — what LOCAL_POSITION_NED carries;
  2. every agent solves with the neighbours' states of step k and sends its setpoint (the
     agents' QPs solved together: mavformation/scenario/batch_step.py);
  3. each setpoint is converted to MAVLink's form (q_ned_frd, normalized thrust) and the airframe
     advances one step with its disturbance force.
The lockstep SIL performs exactly these steps across processes (docs/lockstep.md).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mavformation.agent.control import AgentConfig, AgentLoop, FormationAgent, StepReport
from mavformation.agent.ports import AttitudeThrustSetpoint, InMemoryBus, NeighbourState, OwnState
from mavformation.core.formation import VirtualStructure
from mavformation.core.frames import (
    enu_to_ned,
    max_thrust_from_hover,
    normalized_thrust,
    q_ned_frd_from_q_enu_flu,
)
from mavformation.core.leg_reference import agent_reference
from mavformation.launch.faults import FaultSpec
from mavformation.scenario.airframes import to_plant_disturbance, vehicle_params
from mavformation.scenario.batch_step import SwarmStep
from mavformation.scenario.faulty_medium import FaultyMediumBus
from mavformation.scenario.legs_report import write_leg_history
from mavformation.scenario.load import write_scenario_copy
from mavformation.scenario.plot_worker import PlotJob
from mavformation.scenario.report import Track, build_report, read_tracks
from mavformation.scenario.schema import Scenario, VehicleSpec
from mavformation.scenario.telemetry import TelemetryWriter
from sim_vehicles.physics.airframe import Airframe
from sim_vehicles.physics.attitude_control import AttitudeThrustCmd
from sim_vehicles.physics.disturbance import Disturbance, force_at
from sim_vehicles.physics.fleet import profile_airframe, step_many
from sim_vehicles.physics.profiles import advertised_hover_thrust


def agent_config(scenario: Scenario, v: VehicleSpec) -> AgentConfig:
    return AgentConfig(vehicle_id=v.vehicle_id, mpc=scenario.controller, collision=v.collision)


def _f32(v: np.ndarray) -> np.ndarray:
    """Rounded through MAVLink's float fields (LOCAL_POSITION_NED, SET_ATTITUDE_TARGET)."""
    return np.asarray(v, dtype=np.float32).astype(np.float64)


class InMemoryVehicleLink:
    """VehicleLink onto an Airframe, converting at the boundary exactly as the MAVLink path does.

    States and setpoints pass through float32 as MAVLink's fields do, the thrust scale is learnt
    from the hover thrust as the vehicle reports it (a float32 parameter), and the step time is
    k * Ts as in the vehicle's time_boot_ms, so an offline run equals a lockstep SIL run of the
    same scenario (tests/integration).
    """

    def __init__(self, airframe: Airframe, mass_kg: float, g_m_s2: float, ts_s: float) -> None:
        self.airframe = airframe
        self._step_ms = int(round(ts_s * 1000))
        # The agent learns the thrust scale from the vehicle's hover thrust (PX4 MPC_THR_HOVER),
        # as the vehicle's profile advertises it.
        loop = airframe.inner_loop
        hover = advertised_hover_thrust(None if loop is None else loop.gains, airframe.params)
        hover_wire = float(np.float32(hover))
        self.max_thrust_n = max_thrust_from_hover(mass_kg, g_m_s2, hover_wire)
        self.seq = 0
        self._fresh = True
        self.cmd = AttitudeThrustCmd((1.0, 0.0, 0.0, 0.0), airframe.params.hover_thrust_norm)

    def latest_state(self) -> OwnState | None:
        if not self._fresh:
            return None
        self._fresh = False
        t_s = self.seq * self._step_ms / 1000.0  # time_boot_ms / 1000
        # Through float32 and NED -> ENU: what _f32 and ned_to_enu do, on 6 floats at once.
        n, e, d, vn, ve, vd = np.array(
            self.airframe.reported_pos_vel_ned, dtype=np.float32
        ).tolist()
        return OwnState(t_s, np.array([e, n, -d]), np.array([ve, vn, -vd]), self.seq)

    def send_setpoint(self, sp: AttitudeThrustSetpoint) -> None:
        q = _f32(q_ned_frd_from_q_enu_flu(sp.q_enu_flu))
        q = q / math.sqrt(q.dot(q))  # np.linalg.norm(q), without its Python overhead
        w, x, y, z = (-q if q[0] < 0 else q).tolist()
        thrust = float(np.float32(normalized_thrust(sp.thrust_n, self.max_thrust_n)))
        self.cmd = AttitudeThrustCmd((w, x, y, z), thrust)

    def advance(self, dt_s: float, force_ned_n: np.ndarray) -> None:
        self.airframe.step(self.cmd, dt_s, force_ned_n)
        self.stepped()

    def stepped(self) -> None:
        """The airframe has advanced one step (by ``advance`` or by ``step_many``)."""
        self.seq += 1
        self._fresh = True


def advance_all(
    links: list[InMemoryVehicleLink], dists: list[list[Disturbance]], dt_s: float
) -> None:
    """Every link's ``advance``, the airframes stepped together
    (sim_vehicles.physics.fleet.step_many: the same bits as one by one)."""
    forces = [force_at(d, link.airframe.t_s) for link, d in zip(links, dists, strict=True)]
    step_many([link.airframe for link in links], [link.cmd for link in links], dt_s, forces)
    for link in links:
        link.stepped()


class _MediumView(Mapping[int, NeighbourState]):
    """The shared medium seen by one vehicle, own id excluded, without a copy per step."""

    def __init__(self, own_id: int, medium: dict[int, NeighbourState]) -> None:
        self._own_id = own_id
        self._medium = medium

    def __getitem__(self, key: int) -> NeighbourState:
        if key == self._own_id:
            raise KeyError(key)
        return self._medium[key]

    def get(self, key: int, default: Any = None) -> Any:  # the agent's lookup, kept cheap
        return default if key == self._own_id else self._medium.get(key, default)

    def __iter__(self) -> Iterator[int]:
        return (k for k in self._medium if k != self._own_id)

    def __len__(self) -> int:
        return len(self._medium) - (self._own_id in self._medium)


class _MediumBus(InMemoryBus):
    """InMemoryBus whose ``neighbours()`` is a live view rather than a fresh dict: in the runner
    every vehicle publishes (step 1) before any agent reads (step 2), so the view is that dict."""

    def __init__(self, own_id: int, medium: dict[int, NeighbourState]) -> None:
        super().__init__(own_id, medium)
        self._view = _MediumView(own_id, medium)

    def neighbours(self) -> Mapping[int, NeighbourState]:
        return self._view


@dataclass
class RunResult:
    out_dir: Path
    summary: dict[str, object]
    steps: int
    tracks: dict[int, Track] | None = None  # telemetry.csv as read for the summary


def run_scenario(
    scenario: Scenario,
    out_dir: Path,
    *,
    record_timing: bool = True,
    plots: bool = True,
    progress: Callable[[int, int], None] | None = None,
    on_step: Callable[[int, StepReport], None] | None = None,
    medium_faults: FaultSpec | None = None,
    fault_seed: int = 0,
    observe: Callable[[dict[int, StepReport], dict[int, np.ndarray]], None] | None = None,
    estimator_tilt_ne_m_s2: Mapping[int, tuple[float, float]] | None = None,
    after_flight: Callable[[], None] | None = None,
    plot_job: PlotJob | None = None,
) -> RunResult:
    """Fly ``scenario`` offline into ``out_dir``. ``medium_faults``: the neighbour states go
    through that network fault model (mavformation/scenario/faulty_medium.py), seeded per receiver
    from ``fault_seed``. ``observe``: called once per control step with every vehicle's report and
    its airframe's attitude q_ned_frd (the view's recorder, mavformation/view).
    ``estimator_tilt_ne_m_s2``: per vehicle id, a px4-profile vehicle's constant estimator tilt
    error (sim_vehicles.physics.fleet.profile_airframe; tools/real_autopilots_compare.py).
    ``after_flight``: called once telemetry.csv is closed, before the summary and the plots (the
    view's writer is told its input has ended, and finishes while the plots are drawn).
    ``plot_job``: the plots' process, already started (the CLI starts it before it imports this
    module, so that its matplotlib import uses the second core from the start); with
    ``plots=False`` it is cancelled."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_scenario_copy(scenario, out_dir / "scenario.toml")
    ts = scenario.controller.ts_s
    structure = VirtualStructure(scenario.formation)
    medium: dict[int, NeighbourState] = {}
    clock_k = [0]

    def bus_for(vid: int) -> Any:
        if medium_faults is None or not medium_faults.active:
            return _MediumBus(vid, medium)
        return FaultyMediumBus(
            vid, medium, medium_faults, fault_seed * 1000 + vid, lambda: clock_k[0] * ts
        )

    loops: list[tuple[int, AgentLoop, InMemoryVehicleLink, list[Disturbance]]] = []
    for v in scenario.vehicles:
        # Start facing the controller's chosen heading (ENU yaw psi is NED yaw pi/2 - psi).
        yaw_ned = math.pi / 2 - scenario.controller.heading_enu_rad
        air = profile_airframe(
            v.profile, vehicle_params(v), enu_to_ned(v.start_enu_m), yaw_rad=yaw_ned,
            estimator_tilt_ne_m_s2=(estimator_tilt_ne_m_s2 or {}).get(v.vehicle_id),
        )  # fmt: skip
        c = scenario.controller
        link = InMemoryVehicleLink(air, c.mass_kg, c.g_m_s2, c.ts_s)
        reference = agent_reference(scenario.formation, scenario.legs, v.vehicle_id, structure)
        agent = FormationAgent(agent_config(scenario, v), reference)
        dist = [
            to_plant_disturbance(d) for d in scenario.disturbances if d.vehicle_id == v.vehicle_id
        ]
        loops.append((v.vehicle_id, AgentLoop(agent, link, bus_for(v.vehicle_id)), link, dist))
    steps = int(round(scenario.duration_s / ts))
    links = [link for _, _, link, _ in loops]
    dists = [dist for _, _, _, dist in loops]
    swarm = SwarmStep([loop for _, loop, _, _ in loops])  # step 2 for all agents together
    writer = TelemetryWriter(out_dir / "telemetry.csv", record_timing=record_timing)
    # The plots' process imports matplotlib while the swarm flies; it draws once the telemetry
    # is closed (mavformation/scenario/plot_worker.py).
    if not plots and plot_job is not None:
        plot_job.cancel()
        plot_job = None
    elif plots and plot_job is None:
        plot_job = PlotJob.start()
    try:
        for k in range(steps + 1):
            clock_k[0] = k
            for _, loop, _, _ in loops:
                loop.sense()
            reports: dict[int, StepReport] = {}
            for (vid, _, _, _), report in zip(loops, swarm.act(), strict=True):
                writer.write(vid, report)
                if on_step is not None:
                    on_step(vid, report)
                reports[vid] = report
            if observe is not None:
                observe(reports, {vid: lk.airframe.state.q_ned_frd for vid, _, lk, _ in loops})
            if k == steps:
                break
            advance_all(links, dists, ts)
            if progress is not None:
                progress(k + 1, steps)
    except BaseException:
        if plot_job is not None:
            plot_job.cancel()
        raise
    finally:
        writer.close()
    if after_flight is not None:
        after_flight()
    if scenario.legs:  # when each agent began each leg (mavformation/scenario/legs_report.py)
        write_leg_history(out_dir, scenario, {vid: loop.agent for vid, loop, _, _ in loops})
    try:
        tracks = read_tracks(out_dir / "telemetry.csv")
        summary = build_report(out_dir, scenario, plots=False, tracks=tracks)
    except BaseException:
        if plot_job is not None:
            plot_job.cancel()
        raise
    if plot_job is not None:
        plot_job.draw(out_dir, scenario, tracks)
    return RunResult(out_dir, summary, steps, tracks)


def terminal_progress(label: str) -> Callable[[int, int], None]:
    """A one-line progress bar on stderr (only when it is a terminal)."""
    tty = sys.stderr.isatty()
    last = [-1]

    def show(done: int, total: int) -> None:
        pct = int(100 * done / max(total, 1))
        if pct == last[0]:
            return
        last[0] = pct
        if tty:
            bar = "#" * (pct // 4)
            sys.stderr.write(f"\r{label} [{bar:<25}] {pct:3d}%")
            if done >= total:
                sys.stderr.write("\n")
            sys.stderr.flush()
        elif done >= total:
            sys.stderr.write(f"{label}: done\n")

    return show
