"""`mavformation swarm SCENARIO.toml`: the SIL swarm in one command.

Starts one `sim-vehicles` process hosting every vehicle of the scenario (PX4 SITL ports: API
14540+i, GCS 14550), one `mavformation agent` process per vehicle, joined by Zenoh peers on
loopback; shows live progress; at the end (or on Ctrl-C) stops the agents first (they hand their
vehicles back and flush), then the vehicles; merges the agents' telemetry into the same run
directory as the offline runner (telemetry.csv, summary.json, plots). Exits non-zero if any
child failed.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mavformation import swarm_security as security
from mavformation.config import write_scenario_copy
from mavformation.config_schema import Scenario
from mavformation.core.frames import enu_to_ned
from mavformation.faults import FaultSpec
from mavformation.report import build_report
from mavformation.router import READY_PREFIX
from mavformation.telemetry import COLUMNS


@dataclass(frozen=True)
class SwarmOptions:
    lockstep: bool = False
    out_dir: Path = Path("runs/swarm")
    swarm_name: str = "default"
    api_port_base: int = 14540
    api_local_base: int = 14580
    gcs_port: int = 14550
    gcs_local_base: int = 18570
    zenoh_port_base: int = 7450
    lead_s: float | None = None  # real time: vehicle seconds before the mission starts
    common_origin: bool | None = None  # None: on in lockstep (exact frames), off in real time
    stop_timeout_s: float = 10.0
    progress: bool = True
    extra_vehicle_args: tuple[str, ...] = ()
    # Faults (mavformation/faults.py). MAVLink: one UDP relay per vehicle, run by the launcher,
    # between the vehicle's API stream and its agent, the same spec in both directions; the
    # vehicles then send to relay_port_base + i (default api_port_base + 100). Zenoh: applied
    # by every agent to the neighbour states it receives. Seeds: fault_seed + vehicle index.
    mavlink_faults: FaultSpec | None = None
    zenoh_faults: FaultSpec | None = None
    relay_port_base: int | None = None
    fault_seed: int = 0
    signing_key: str | None = None  # a key FILE, or "generate" (a fresh key in the run directory)
    secure: bool = False  # Zenoh over TLS through a router with per-agent access control
    # Agents per process (docs/agent_host.md): 1 = one `mavformation agent` process per vehicle;
    # K > 1 = ceil(n / K) `mavformation agent --vehicle-ids ...` hosts of K consecutive vehicles,
    # each host one Zenoh session (secured mode: one session per agent, its own certificate).
    vehicles_per_process: int = 1
    host_drive: str = "loop"  # hosts: "loop" (one loop serves all) or "threads" (one each)

    def __post_init__(self) -> None:
        if self.vehicles_per_process < 1:
            raise ValueError(f"vehicles_per_process must be >= 1, got {self.vehicles_per_process}")
        if self.host_drive not in ("loop", "threads"):
            raise ValueError(f"host_drive must be 'loop' or 'threads', got {self.host_drive!r}")


def fault_flags(prefix: str, spec: FaultSpec) -> list[str]:
    """``--{prefix}loss ...`` flags that rebuild ``spec`` (the agent's and the CLI's flags)."""
    out = []
    for f in ("loss", "delay_ms", "jitter_ms", "duplicate", "reorder", "corrupt"):
        v = getattr(spec, f)
        if v:
            out += [f"--{prefix}{f.replace('_', '-')}", repr(v)]
    return out


def vehicle_spec(scenario: Scenario, mission_start_s: float) -> dict[str, Any]:
    """The sim-vehicles --spec document (docs/mavlink.md) for a scenario."""
    yaw_ned = math.pi / 2 - scenario.controller.heading_enu_rad
    vehicles = []
    for i, v in enumerate(scenario.vehicles):
        dist = []
        for d in scenario.disturbances:
            if d.vehicle_id != v.vehicle_id:
                continue
            f = [float(x) for x in enu_to_ned(d.force_enu_n)]
            item: dict[str, Any] = {"kind": d.kind, "start_s": d.start_s}
            if d.kind == "gust":
                item.update(amplitude_ned_n=f, frequency_hz=d.frequency_hz)
            else:
                item["force_ned_n"] = f
            if d.kind == "ramp":
                item["ramp_s"] = d.ramp_s
            if math.isfinite(d.end_s):
                item["end_s"] = d.end_s
            dist.append(item)
        params = {
            k: (list(val) if isinstance(val, tuple) else val)
            for k, val in dataclasses.asdict(v.params).items()
        }
        vehicles.append(
            {
                "sysid": v.vehicle_id,
                "instance": i,
                "start_ned_m": [float(x) for x in enu_to_ned(v.start_enu_m)],
                "yaw_rad": yaw_ned,
                "profile": v.profile,
                "params": params,
                "disturbances": dist,
            }
        )
    w = scenario.world
    return {
        "version": 1,
        "world": {"lat_deg": w.lat_deg, "lon_deg": w.lon_deg, "alt_m": w.alt_m},
        "mission_start_s": mission_start_s,
        "vehicles": vehicles,
    }


@dataclass
class _Child:
    """A child process; an agent (or agent host) child's JSON lines, by vehicle id."""

    name: str
    proc: subprocess.Popen[str]
    vehicle_ids: tuple[int, ...] = ()
    lines: list[str] = field(default_factory=list)
    status: dict[int, dict[str, Any]] = field(default_factory=dict)
    done: dict[int, dict[str, Any]] = field(default_factory=dict)
    bus: dict[int, dict[str, Any]] = field(default_factory=dict)
    relay: dict[str, Any] = field(default_factory=dict)


def _pump(child: _Child, stream: IO[str], log_fh: IO[str]) -> None:
    for line in stream:
        log_fh.write(line)
        log_fh.flush()
        line = line.strip()
        if line.startswith("{"):
            try:
                msg = json.loads(line)
            except json.JSONDecodeError:
                continue
            vid = msg.get("vehicle")
            if "relay" in msg:
                child.relay = msg["relay"]
            elif not isinstance(vid, int):
                continue
            elif msg.get("done"):
                child.done[vid] = msg
            elif "bus" in msg:
                child.bus[vid] = msg["bus"]
            elif "t_s" in msg:
                child.status[vid] = msg
        else:
            child.lines.append(line)


def _stop(children: list[_Child], timeout_s: float) -> None:
    for c in children:
        if c.proc.poll() is None:
            c.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    for c in children:
        try:
            c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            c.proc.kill()
            c.proc.wait(timeout=5)


def merge_telemetry(agent_dir: Path, out: Path) -> int:
    """Agents' CSVs -> one telemetry.csv sorted by (t, vehicle); returns the row count."""
    rows: list[list[str]] = []
    for f in sorted(agent_dir.glob("agent_*.csv")):
        with f.open(newline="") as fh:
            r = csv.reader(fh)
            header = next(r, None)
            if header != list(COLUMNS):
                continue
            rows.extend(row for row in r if len(row) == len(COLUMNS))
    rows.sort(key=lambda row: (float(row[0]), int(row[1])))
    with out.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        w.writerows(rows)
    return len(rows)


def _progress_line(children: list[_Child], t0: float) -> str:
    parts = []
    pos = {}
    for c in children:
        for vid in c.vehicle_ids:
            s = c.status.get(vid)
            if s:
                pos[vid] = s["pos_enu_m"]
                parts.append(
                    f"v{vid} t={s['t_s']:.1f} err={s['pos_err_m']:.2f}m qp={s['qp_us']:.0f}us"
                )
            else:
                parts.append(f"v{vid}: starting")
    sep = ""
    ids = sorted(pos)
    if len(ids) > 1:
        d = min(math.dist(pos[a], pos[b]) for i, a in enumerate(ids) for b in ids[i + 1 :])
        sep = f" | min sep {d:.2f} m"
    return f"[{time.monotonic() - t0:5.1f}s] " + "  ".join(parts) + sep


def _write_fault_report(
    path: Path, scenario: Scenario, opts: SwarmOptions, relays: list[_Child], agents: list[_Child]
) -> None:
    """faults.json: the specs, each relay's counters, each agent's bus counters and misses."""
    ids = [v.vehicle_id for v in scenario.vehicles]
    doc: dict[str, Any] = {
        "mavlink": dataclasses.asdict(opts.mavlink_faults) if opts.mavlink_faults else None,
        "zenoh": dataclasses.asdict(opts.zenoh_faults) if opts.zenoh_faults else None,
        "relays": {str(ids[i]): r.relay for i, r in enumerate(relays)},
        "agents": {
            f"agent_{vid}": {
                "bus": a.bus.get(vid, {}),
                **{
                    k: a.done.get(vid, {}).get(k)
                    for k in ("steps", "misses", "stale_steps", "own_missed")
                },
            }
            for a in agents
            for vid in a.vehicle_ids
        },
    }
    path.write_text(json.dumps(doc, indent=2) + "\n")


def run_swarm(scenario: Scenario, opts: SwarmOptions) -> int:
    out = opts.out_dir
    agents_dir = out / "agents"
    agents_dir.mkdir(parents=True, exist_ok=True)
    try:
        key_path = security.signing_key_path(opts.signing_key, out)
    except ValueError as exc:  # SigningKeyError is a ValueError
        print(f"error: --signing-key: {exc}", file=sys.stderr)
        return 2
    src = Path(scenario.source)
    if write_scenario_copy(scenario, out / "scenario.toml"):
        src = out / "scenario.toml"  # the scenario as flown (with any --set applied)
    n = len(scenario.vehicles)
    ground = scenario.start == "ground"
    if ground and opts.lockstep:
        print(
            f"{scenario.source}: start: a ground start needs real time (the vehicles' own takeoff "
            'runs on their clock); use start = "air" for --lockstep',
            file=sys.stderr,
        )
        return 2
    # Real time: vehicle seconds before t = 0, for the agents to connect (and, from the ground,
    # to take off to their start positions: 2 m at the vehicles' climb rate takes ~5 s).
    default_lead = 4.0 + 0.5 * n + (10.0 if ground else 0.0)
    lead = 0.0 if opts.lockstep else (opts.lead_s if opts.lead_s is not None else default_lead)
    spec_path = out / "vehicles.json"
    spec_path.write_text(json.dumps(vehicle_spec(scenario, lead), indent=2) + "\n")
    py = sys.executable
    common = opts.lockstep if opts.common_origin is None else opts.common_origin
    mav_faults = opts.mavlink_faults if opts.mavlink_faults and opts.mavlink_faults.active else None
    relay_base = opts.relay_port_base if opts.relay_port_base else opts.api_port_base + 100
    vehicle_api_base = relay_base if mav_faults else opts.api_port_base
    vcmd = [
        py, "-m", "sim_vehicles.cli", "--spec", str(spec_path), *([] if ground else ["--in-air"]),
        "--api-port-base", str(vehicle_api_base), "--api-local-base", str(opts.api_local_base),
        "--gcs-port", str(opts.gcs_port), "--gcs-local-base", str(opts.gcs_local_base),
        "--tlog", str(out / "tlog"),
    ]  # fmt: skip
    # A bound on the vehicles' wall time, so that they end by themselves even if this launcher
    # is killed with SIGKILL (the agents end with the mission, or with their parent).
    wall_bound = (
        (3.0 * scenario.duration_s + 120.0)
        if opts.lockstep
        else (2.0 * (lead + scenario.duration_s) + 60.0)  # a loaded machine runs them slow
    )
    vcmd += ["--duration", f"{wall_bound:.0f}", "--exit-with-parent"]
    if opts.lockstep:
        vcmd += ["--lockstep", "--lockstep-timeout", "2.0"]
    if common:
        vcmd.append("--common-origin")
    vcmd += list(opts.extra_vehicle_args)
    if key_path is not None:
        vcmd += ["--signing-key", str(key_path)]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    logs: list[IO[str]] = []
    threads: list[threading.Thread] = []

    def start(name: str, cmd: list[str], vehicle_ids: tuple[int, ...] = ()) -> _Child:
        log_fh = (out / f"{name}.log").open("w")
        logs.append(log_fh)
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=log_fh, text=True, env=env, start_new_session=True
        )
        child = _Child(name, proc, vehicle_ids)
        assert proc.stdout is not None
        t = threading.Thread(target=_pump, args=(child, proc.stdout, log_fh), daemon=True)
        t.start()
        threads.append(t)
        return child

    interrupted = threading.Event()
    old = signal.signal(signal.SIGINT, lambda *_: interrupted.set())
    rc = 0
    t0 = time.monotonic()
    relays: list[_Child] = []
    if mav_faults:
        # One relay process per vehicle (its own interpreter: a relay thread sharing the
        # launcher's GIL adds tens of ms of jitter on a loaded machine).
        for i, v in enumerate(scenario.vehicles):
            rcmd = [
                py, "-m", "mavformation.udp_relay",
                "--listen", f"127.0.0.1:{relay_base + i}",
                "--forward", f"127.0.0.1:{opts.api_port_base + i}",
                "--seed", str(2 * (opts.fault_seed + i)), "--duration", f"{wall_bound:.0f}",
                *fault_flags("", mav_faults),
            ]  # fmt: skip
            relays.append(start(f"relay_{v.vehicle_id}", rcmd))
        deadline = time.monotonic() + 10.0
        while not all(any(ln.startswith("READY") for ln in r.lines) for r in relays):
            if time.monotonic() > deadline or any(r.proc.poll() is not None for r in relays):
                _stop(relays, opts.stop_timeout_s)
                signal.signal(signal.SIGINT, old)
                print(f"the MAVLink fault relays did not start (see {out}/relay_*.log)",
                      file=sys.stderr)  # fmt: skip
                return 1
            time.sleep(0.05)
    vehicles = start("sim-vehicles", vcmd)
    agents: list[_Child] = []
    routers: list[_Child] = []
    try:
        while "READY" not in vehicles.lines:
            if vehicles.proc.poll() is not None or interrupted.is_set():
                print(f"sim-vehicles failed to start (see {out}/sim-vehicles.log)", file=sys.stderr)
                return 1
            time.sleep(0.05)
        endpoints = [f"tcp/127.0.0.1:{opts.zenoh_port_base + i}" for i in range(n)]
        sec = None
        if opts.secure:
            sec = security.prepare_zenoh(
                out,
                opts.swarm_name,
                [v.vehicle_id for v in scenario.vehicles],
                opts.zenoh_port_base,
            )
            router = start(
                "zenoh-router",
                [py, "-m", "mavformation.cli", "router", "--config", str(sec.router_config)],
            )
            routers.append(router)  # stopped after the agents
            while READY_PREFIX not in (out / "zenoh-router.log").read_text():
                if router.proc.poll() is not None or interrupted.is_set():
                    print(f"zenoh router failed to start (see {out}/zenoh-router.log)",
                          file=sys.stderr)  # fmt: skip
                    return 1
                time.sleep(0.05)
        k = opts.vehicles_per_process
        groups = [list(range(n))[g : g + k] for g in range(0, n, k)]
        if k > 1:  # one Zenoh session per host: host h listens on zenoh_port_base + h
            endpoints = [f"tcp/127.0.0.1:{opts.zenoh_port_base + h}" for h in range(len(groups))]
        for h, group in enumerate(groups):
            vs = [scenario.vehicles[i] for i in group]
            vids = tuple(v.vehicle_id for v in vs)
            i = group[0]
            acmd = [py, "-m", "mavformation.cli", "agent", str(src)]
            if k == 1:
                acmd += ["--vehicle-id", str(vids[0]), "--api-port", str(opts.api_port_base + i)]
            else:
                acmd += ["--vehicle-ids", ",".join(map(str, vids)), "--api-ports",
                         ",".join(str(opts.api_port_base + j) for j in group),
                         "--host-drive", opts.host_drive]  # fmt: skip
            acmd += [
                "--swarm", opts.swarm_name, "--out", str(agents_dir),
                "--mission-start-s", str(lead), "--exit-with-parent",
            ]  # fmt: skip
            if sec is not None:  # one session per agent, each with its own certificate
                for vid in vids:
                    acmd += security.agent_zenoh_args(sec, vid)
            else:
                me = h if k > 1 else i
                acmd += ["--zenoh-listen", endpoints[me]]
                acmd += [
                    a for j, ep in enumerate(endpoints) if j != me for a in ("--zenoh-connect", ep)
                ]
            if key_path is not None:
                acmd += ["--signing-key", str(key_path)]
            if opts.lockstep:
                acmd.append("--lockstep")
            if opts.zenoh_faults and opts.zenoh_faults.active:
                acmd += fault_flags("zenoh-", opts.zenoh_faults)
                acmd += ["--fault-seed", str(opts.fault_seed + i)]
            name = f"agent_{vids[0]}" if k == 1 else f"agents_{vids[0]}-{vids[-1]}"
            agents.append(start(name, acmd, vids))
        last_print = 0.0
        tty = sys.stderr.isatty()
        while any(a.proc.poll() is None for a in agents):
            if interrupted.is_set():
                print("\ninterrupted: stopping agents, then vehicles", file=sys.stderr)
                rc = 130
                break
            if vehicles.proc.poll() is not None:
                print("sim-vehicles exited during the mission", file=sys.stderr)
                rc = 1
                break
            now = time.monotonic()
            if opts.progress and now - last_print >= (0.5 if tty else 5.0):
                last_print = now
                line = _progress_line(agents, t0)
                sys.stderr.write(("\r" + line[:200]) if tty else line + "\n")
                sys.stderr.flush()
            time.sleep(0.1)
        if opts.progress and sys.stderr.isatty():
            sys.stderr.write("\n")
    finally:
        _stop(agents, opts.stop_timeout_s)
        _stop(routers, opts.stop_timeout_s)
        _stop([vehicles], opts.stop_timeout_s)
        _stop(relays, opts.stop_timeout_s)
        for t in threads:
            t.join(timeout=2)
        for fh in logs:
            fh.close()
        signal.signal(signal.SIGINT, old)
    failed = [a.name for a in agents if a.proc.returncode not in (0, -signal.SIGTERM)]
    if failed and rc == 0:
        rc = 1
    for name in failed:
        print(f"{name} failed (exit {next(a.proc.returncode for a in agents if a.name == name)});"
              f" see {out}/{name}.log", file=sys.stderr)  # fmt: skip
    if mav_faults or (opts.zenoh_faults and opts.zenoh_faults.active):
        _write_fault_report(out / "faults.json", scenario, opts, relays, agents)
    rows = merge_telemetry(agents_dir, out / "telemetry.csv")
    if rows:
        build_report(out, scenario)
    print(f"run directory: {out} ({rows} telemetry rows)")
    if rows:
        print(f"  summary: {out / 'summary.json'}")
        print(f"  plots: {out}/trajectories_xy.png, separation.png, position_time.png")
    return rc
