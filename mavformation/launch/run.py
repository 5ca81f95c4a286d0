"""``run_swarm``: prepare the run's files, plan, supervise, collect."""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from mavformation.launch import security
from mavformation.launch.collect import collect
from mavformation.launch.options import SwarmOptions
from mavformation.launch.plan import ChildSpec, PlanError, RunFiles, check_options, plan_swarm
from mavformation.launch.sitl_prep import AutopilotPrep, prepare_autopilots
from mavformation.launch.sitl_run import start_winds
from mavformation.launch.start import START_WAIT_S, give_start
from mavformation.launch.supervisor import Child, StartFailed, Supervisor
from mavformation.scenario.load import write_scenario_copy
from mavformation.scenario.schema import Scenario

_WATCH_S = 0.1  # the longest the watch goes without looking at Ctrl-C and the progress line
_STARTING = {
    "relay": "the MAVLink fault relays did not start",
    "vehicles": "sim-vehicles failed to start",
    "router": "zenoh router failed to start",
}


def prepare_files(
    scenario: Scenario, opts: SwarmOptions, prep: AutopilotPrep | None = None
) -> RunFiles:
    """The run directory and every file the plan refers to but the vehicle spec (SigningKeyError,
    a ValueError, for a bad --signing-key); real autopilots: a working directory each."""
    out = opts.out_dir
    (out / "agents").mkdir(parents=True, exist_ok=True)
    key = security.signing_key_path(opts.signing_key, out)
    src = out / "scenario.toml"
    if not write_scenario_copy(scenario, src):
        src = Path(scenario.source)  # flown as written
    router_config, agent_configs = None, {}
    if opts.secure:
        ids = [v.vehicle_id for v in scenario.vehicles]
        sec = security.prepare_zenoh(out, opts.swarm_name, ids, opts.zenoh_port_base)
        router_config, agent_configs = sec.router_config, dict(sec.agent_configs)
    if prep is None:
        return RunFiles(out, src, out / "vehicles.json", key, router_config, agent_configs)
    files = RunFiles(out, src, out / "vehicles.json", key, router_config, agent_configs,
                     prep.bin_path, prep.instances)  # fmt: skip
    return files


def progress_line(agents: list[Child], t0: float) -> str:
    parts = []
    pos = {}
    for c in agents:
        ready = {m.get("vehicle") for m in c.ready}
        for vid in c.spec.vehicle_ids:
            s = c.status.get(vid)
            if s:
                pos[vid] = s["pos_enu_m"]
                parts.append(
                    f"v{vid} t={s['t_s']:.1f} err={s['pos_err_m']:.2f}m qp={s['qp_us']:.0f}us"
                )
            else:
                parts.append(f"v{vid}: {'starting' if vid in ready else 'connecting'}")
    sep = ""
    ids = sorted(pos)
    if len(ids) > 1:
        d = min(math.dist(pos[a], pos[b]) for i, a in enumerate(ids) for b in ids[i + 1 :])
        sep = f" | min sep {d:.2f} m"
    return f"[{time.monotonic() - t0:5.1f}s] " + "  ".join(parts) + sep


def progress_printer(
    sup: Supervisor, agents: list[Child], opts: SwarmOptions, t0: float
) -> Callable[[], None]:
    """The progress line on stderr, at most every 0.5 s (a terminal) or 5 s (a log)."""
    tty, last = sys.stderr.isatty(), [0.0]

    def show() -> None:
        now = time.monotonic()
        if opts.progress and now - last[0] >= (0.5 if tty else 5.0):
            last[0] = now
            line = sup.snapshot(lambda: progress_line(agents, t0))
            sys.stderr.write(("\r" + line[:200]) if tty else line + "\n")
            sys.stderr.flush()

    return show


def run_swarm(scenario: Scenario, opts: SwarmOptions) -> int:
    """The SIL swarm of ``scenario``; the exit status (0 ok, 1 a child failed, 2 bad options,
    130 interrupted)."""
    prep = None
    try:
        check_options(scenario, opts)
        if opts.real_autopilots:
            prep = prepare_autopilots(scenario, opts)
    except PlanError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if prep is not None:
        scenario = prep.scenario
        for note in prep.notes:
            print(f"note: {note}", file=sys.stderr)
    try:
        files = prepare_files(scenario, opts, prep)
    except ValueError as exc:  # SigningKeyError is a ValueError
        print(f"error: --signing-key: {exc}", file=sys.stderr)
        return 2
    plan = plan_swarm(scenario, opts, files)
    if prep is None:
        files.spec_file.write_text(json.dumps(plan.vehicle_spec, indent=2) + "\n")
    for c in plan.children:
        if c.cwd is not None:
            c.cwd.mkdir(parents=True, exist_ok=True)
    interrupted = threading.Event()
    old = signal.signal(signal.SIGINT, lambda *_: interrupted.set())
    # SIGTERM as Ctrl-C: the autopilots have no --exit-with-parent, they must be stopped
    old_term = signal.signal(signal.SIGTERM, lambda *_: interrupted.set())
    rc = 0
    try:
        with Supervisor(opts.out_dir, stop_timeout_s=opts.stop_timeout_s) as sup:
            start_lead = plan.lead_s if plan.launcher_starts else None
            rc = _supervise(sup, plan.children, opts, interrupted, prep, start_lead)
            sup.stop_all()
            relays, agents = sup.of("relay"), sup.of("agent")
        # Leaving the supervisor joined every reader: the records are final.
    finally:
        signal.signal(signal.SIGINT, old)
        signal.signal(signal.SIGTERM, old_term)
    if not agents:  # a child failed to start: there is no flight to collect
        return rc
    return collect(scenario, opts, relays, agents, rc)


def _supervise(
    sup: Supervisor,
    specs: tuple[ChildSpec, ...],
    opts: SwarmOptions,
    interrupted: threading.Event,
    prep: AutopilotPrep | None = None,
    start_lead_s: float | None = None,
) -> int:
    """Start the groups in order; ``start_lead_s``: give t = 0 once every agent is ready
    (launch/start.py); then watch the agents until they end (or a vehicle does, or Ctrl-C); the
    exit status so far."""
    t0 = time.monotonic()
    for role in ("relay", "vehicles", "router"):
        group = [s for s in specs if s.role == role]
        if not group:
            continue
        try:
            sup.start_group(group, opts.ready_timeout_s, interrupted.is_set)
        except StartFailed as exc:
            print(f"{_STARTING[role]}: {exc}", file=sys.stderr)
            return 130 if interrupted.is_set() else 1
    agents = [sup.start(s) for s in specs if s.role == "agent"]
    vehicles = sup.of("vehicles")
    if start_lead_s is not None:
        show = progress_printer(sup, agents, opts, t0)
        given = give_start(agents, vehicles[0], sup.send, sup.wait_for, start_lead_s,
                           START_WAIT_S, interrupted.is_set, on_wait=show)  # fmt: skip
        if isinstance(given, str) and interrupted.is_set():
            print("interrupted: stopping agents, then vehicles", file=sys.stderr)
            return 130
        if isinstance(given, str):
            print(f"no mission start: {given}", file=sys.stderr)
            return 1
    winds = None if prep is None else start_winds(sup, opts, prep)
    try:
        return _watch(sup, agents, vehicles, opts, interrupted, t0)
    finally:
        if winds is not None:
            winds.close()


def _watch(
    sup: Supervisor,
    agents: list[Child],
    vehicles: list[Child],
    opts: SwarmOptions,
    interrupted: threading.Event,
    t0: float,
) -> int:
    """Watch the agents until they end, a vehicle process does (sim-vehicles: the swarm; an
    autopilot: its agent fails by itself, the others fly on, unless none is left), or Ctrl-C."""
    show = progress_printer(sup, agents, opts, t0)
    tty = sys.stderr.isatty()
    rc = 0
    gone: set[str] = set()
    while not all(a.eof for a in agents):
        if interrupted.is_set():
            print("\ninterrupted: stopping agents, then vehicles", file=sys.stderr)
            rc = 130
            break
        ended = [v for v in vehicles if v.eof or not v.running()]
        for v in ended:
            if v.name not in gone:
                gone.add(v.name)
                print(f"{v.name} exited during the mission (see {v.log.name})", file=sys.stderr)
                rc = 1
        if ended and len(ended) == len(vehicles):
            break
        show()
        sup.wait_for(
            lambda: all(a.eof for a in agents) or len(gone) < sum(v.eof for v in vehicles),
            _WATCH_S,
        )
    if opts.progress and tty:
        sys.stderr.write("\n")
    for a in agents:  # those that closed their output are exiting by themselves: reap them
        if a.eof and rc == 0:
            sup.reap(a, opts.stop_timeout_s)
    return rc
