"""plan_swarm: every child's command line, ports, keys, relays, router and spec (pure: no files)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mavformation.agent.mission_protocol import START_LEAD_S
from mavformation.core.frames import enu_to_ned
from mavformation.launch.faults import FaultSpec
from mavformation.launch.options import SwarmOptions
from mavformation.launch.plan import (
    START_ORDER,
    STOP_ORDER,
    ChildSpec,
    PlanError,
    RunFiles,
    plan_swarm,
    vehicle_spec,
)
from mavformation.launch.start import START_AFTER_READY_S, START_WAIT_S
from mavformation.scenario.load import load_scenario
from mavformation.scenario.schema import Scenario

REPO = Path(__file__).resolve().parents[2]
FIG9B = REPO / "tools" / "scenarios" / "paper_fig9b.toml"
PY = "/py"


def files(out: Path, **kw: object) -> RunFiles:
    return RunFiles(out, out / "scenario.toml", out / "vehicles.json", **kw)  # type: ignore[arg-type]


def flag(cmd: tuple[str, ...], name: str) -> str:
    """The value after ``name`` in ``cmd`` (exactly once)."""
    hits = [i for i, a in enumerate(cmd) if a == name]
    assert len(hits) == 1, f"{name} appears {len(hits)} times in {cmd}"
    return cmd[hits[0] + 1]


def flags(cmd: tuple[str, ...], name: str) -> list[str]:
    return [cmd[i + 1] for i, a in enumerate(cmd) if a == name]


@pytest.fixture(scope="module")
def fig9b() -> Scenario:
    return load_scenario(FIG9B)


def test_default_plan_px4_sitl_layout(fig9b: Scenario, tmp_path: Path) -> None:
    out = tmp_path / "run"
    plan = plan_swarm(fig9b, SwarmOptions(out_dir=out), files(out), python=PY)
    assert not out.exists(), "plan_swarm must not write anything"
    assert [c.name for c in plan.children] == ["sim-vehicles", "agent_1", "agent_2", "agent_3"]
    assert [c.role for c in plan.children] == ["vehicles", "agent", "agent", "agent"]
    v = plan.of("vehicles")[0]
    assert v.cmd[:3] == (PY, "-m", "sim_vehicles.cli") and v.await_ready
    assert flag(v.cmd, "--spec") == str(out / "vehicles.json")
    assert "--in-air" in v.cmd and "--lockstep" not in v.cmd and "--common-origin" not in v.cmd
    assert flag(v.cmd, "--api-port-base") == "14540" and flag(v.cmd, "--gcs-port") == "14550"
    assert flag(v.cmd, "--api-local-base") == "14580"
    assert flag(v.cmd, "--gcs-local-base") == "18570"
    assert flag(v.cmd, "--tlog") == str(out / "tlog") and "--exit-with-parent" in v.cmd
    assert "--signing-key" not in v.cmd
    # Real time: t = 0 given by the launcher once every agent is ready (launch/start.py), the
    # offboard lead plus a second after the request; the vehicles hold until then (stdin is
    # their pipe). The relays' wall bound covers twice the longest wait for it and the flight,
    # plus a minute. The vehicles have none: on a machine too loaded to fly in real time their
    # loop drops ticks and the mission takes longer than any bound from its length (a 50-vehicle
    # swarm's sim-vehicles ended at its bound with the mission half flown); they end with their
    # parent (--exit-with-parent, above) or when the launcher stops them.
    assert plan.launcher_starts and plan.lead_s == START_AFTER_READY_S == START_LEAD_S + 1.0
    assert "--start-from-stdin" in v.cmd and v.takes_start
    assert "mission_start_s" not in plan.vehicle_spec
    assert plan.wall_bound_s == 2.0 * (START_WAIT_S + plan.lead_s + fig9b.duration_s) + 60.0
    assert "--duration" not in v.cmd
    endpoints = [f"tcp/127.0.0.1:{7450 + i}" for i in range(3)]
    for i, a in enumerate(plan.of("agent")):
        assert a.vehicle_ids == (i + 1,) and not a.await_ready and a.ready_count == 1
        assert a.cmd[:5] == (PY, "-m", "mavformation.cli", "agent", str(out / "scenario.toml"))
        assert flag(a.cmd, "--vehicle-id") == str(i + 1)
        assert flag(a.cmd, "--api-port") == str(14540 + i)
        assert "--mission-start-s" not in a.cmd and "--start-from-stdin" in a.cmd
        assert a.takes_start and flag(a.cmd, "--clock-wait-s") == f"{START_WAIT_S:g}"
        assert flag(a.cmd, "--out") == str(out / "agents")
        assert flag(a.cmd, "--swarm") == "default" and "--exit-with-parent" in a.cmd
        assert flags(a.cmd, "--zenoh-listen") == [endpoints[i]]
        assert flags(a.cmd, "--zenoh-connect") == [e for j, e in enumerate(endpoints) if j != i]
        assert "--lockstep" not in a.cmd and "--fault-seed" not in a.cmd


def test_spec_is_the_scenario_in_ned(fig9b: Scenario, tmp_path: Path) -> None:
    plan = plan_swarm(fig9b, SwarmOptions(), files(tmp_path), python=PY)
    spec = plan.vehicle_spec
    assert spec == vehicle_spec(fig9b, None) and "mission_start_s" not in spec  # on stdin
    assert vehicle_spec(fig9b, 1.5)["mission_start_s"] == 1.5
    assert spec["world"]["lat_deg"] == fig9b.world.lat_deg
    for i, (v, sv) in enumerate(zip(fig9b.vehicles, spec["vehicles"], strict=True)):
        assert sv["sysid"] == v.vehicle_id and sv["instance"] == i
        np.testing.assert_array_equal(sv["start_ned_m"], enu_to_ned(v.start_enu_m))
        # The paper's zero heading is body x East: a NED yaw of +90 degrees.
        assert sv["yaw_rad"] == pytest.approx(math.pi / 2 - fig9b.controller.heading_enu_rad)
    (d,) = fig9b.disturbances
    (sd,) = spec["vehicles"][[v.vehicle_id for v in fig9b.vehicles].index(d.vehicle_id)][
        "disturbances"
    ]
    assert sd["kind"] == d.kind == "step" and sd["start_s"] == d.start_s
    np.testing.assert_array_equal(sd["force_ned_n"], enu_to_ned(d.force_enu_n))


def test_mavlink_faults_put_one_relay_per_vehicle(fig9b: Scenario, tmp_path: Path) -> None:
    spec = FaultSpec(loss=0.1, jitter_ms=50.0)
    opts = SwarmOptions(mavlink_faults=spec, fault_seed=7)
    plan = plan_swarm(fig9b, opts, files(tmp_path), python=PY)
    relays = plan.of("relay")
    assert [c.name for c in plan.children[:3]] == ["relay_1", "relay_2", "relay_3"]
    for i, r in enumerate(relays):
        assert r.cmd[:3] == (PY, "-m", "mavformation.launch.udp_relay") and r.await_ready
        assert flag(r.cmd, "--listen") == f"127.0.0.1:{14640 + i}"
        assert flag(r.cmd, "--forward") == f"127.0.0.1:{14540 + i}"
        assert flag(r.cmd, "--seed") == str(2 * (7 + i))  # each direction: seed, seed + 1
        assert flag(r.cmd, "--loss") == "0.1" and flag(r.cmd, "--jitter-ms") == "50.0"
        assert "--delay-ms" not in r.cmd
    v = plan.of("vehicles")[0]
    assert flag(v.cmd, "--api-port-base") == "14640"  # the vehicles stream into the relays
    for i, a in enumerate(plan.of("agent")):
        assert flag(a.cmd, "--api-port") == str(14540 + i)  # the agents still listen on PX4's
    inactive = plan_swarm(fig9b, SwarmOptions(mavlink_faults=FaultSpec()), files(tmp_path))
    assert not inactive.of("relay")


def test_zenoh_faults_and_signing_reach_every_agent(fig9b: Scenario, tmp_path: Path) -> None:
    key = tmp_path / "k.key"
    opts = SwarmOptions(zenoh_faults=FaultSpec(loss=0.2), fault_seed=3)
    plan = plan_swarm(fig9b, opts, files(tmp_path, signing_key=key), python=PY)
    assert not plan.of("relay")
    assert flag(plan.of("vehicles")[0].cmd, "--signing-key") == str(key)
    for i, a in enumerate(plan.of("agent")):
        assert flag(a.cmd, "--zenoh-loss") == "0.2" and flag(a.cmd, "--fault-seed") == str(3 + i)
        assert flag(a.cmd, "--signing-key") == str(key)


def test_lockstep_and_ground(fig9b: Scenario, tmp_path: Path) -> None:
    plan = plan_swarm(fig9b, SwarmOptions(lockstep=True), files(tmp_path), python=PY)
    v = plan.of("vehicles")[0]
    assert plan.lead_s == 0.0 and plan.wall_bound_s == 3.0 * fig9b.duration_s + 120.0
    assert flag(v.cmd, "--lockstep-timeout") == "2.0" and "--common-origin" in v.cmd
    assert all("--lockstep" in a.cmd for a in plan.of("agent"))
    # Lockstep: t = 0 is step 0 of every vehicle, as before (no start protocol, no pipe).
    assert not plan.launcher_starts and plan.vehicle_spec["mission_start_s"] == 0.0
    assert not any(c.takes_start for c in plan.children)
    assert not any("--start-from-stdin" in c.cmd for c in plan.children)
    own = plan_swarm(fig9b, SwarmOptions(lockstep=True, common_origin=False), files(tmp_path))
    assert "--common-origin" not in own.of("vehicles")[0].cmd
    ground = load_scenario(FIG9B, ['start="ground"'])
    with pytest.raises(PlanError, match="start: a ground start needs real time"):
        plan_swarm(ground, SwarmOptions(lockstep=True), files(tmp_path))
    g = plan_swarm(ground, SwarmOptions(), files(tmp_path))
    assert "--in-air" not in g.of("vehicles")[0].cmd
    # A ground start climbs before its agent is ready: no extra lead for the takeoff.
    assert g.launcher_starts and g.lead_s == START_AFTER_READY_S
    assert plan_swarm(fig9b, SwarmOptions(lead_s=2.5), files(tmp_path)).lead_s == 2.5


def test_agent_hosts(fig9b: Scenario, tmp_path: Path) -> None:
    opts = SwarmOptions(vehicles_per_process=2, host_drive="threads", zenoh_port_base=9000)
    plan = plan_swarm(fig9b, opts, files(tmp_path), python=PY)
    hosts = plan.of("agent")
    assert [h.name for h in hosts] == ["agents_1-2", "agents_3-3"]
    assert [h.vehicle_ids for h in hosts] == [(1, 2), (3,)]
    assert [h.ready_count for h in hosts] == [2, 1]
    assert flag(hosts[0].cmd, "--vehicle-ids") == "1,2"
    assert flag(hosts[0].cmd, "--api-ports") == "14540,14541"
    assert flag(hosts[1].cmd, "--vehicle-ids") == "3" and "--vehicle-id" not in hosts[1].cmd
    assert flag(hosts[1].cmd, "--api-ports") == "14542"
    assert flag(hosts[0].cmd, "--host-drive") == "threads"
    # One Zenoh session per host: host h listens on base + h.
    assert flags(hosts[0].cmd, "--zenoh-listen") == ["tcp/127.0.0.1:9000"]
    assert flags(hosts[0].cmd, "--zenoh-connect") == ["tcp/127.0.0.1:9001"]
    assert flags(hosts[1].cmd, "--zenoh-listen") == ["tcp/127.0.0.1:9001"]


def test_secure_mode_adds_the_router(fig9b: Scenario, tmp_path: Path) -> None:
    cfgs = {v: tmp_path / f"agent_{v}.json5" for v in (1, 2, 3)}
    f = files(tmp_path, router_config=tmp_path / "router.json5", agent_zenoh_configs=cfgs)
    plan = plan_swarm(fig9b, SwarmOptions(secure=True), f, python=PY)
    assert [c.role for c in plan.children] == ["vehicles", "router", "agent", "agent", "agent"]
    (r,) = plan.of("router")
    assert r.cmd == (
        PY,
        "-m",
        "mavformation.cli",
        "router",
        "--config",
        str(tmp_path / "router.json5"),
    )
    for vid, a in zip((1, 2, 3), plan.of("agent"), strict=True):
        assert flag(a.cmd, "--zenoh-mode") == "client"
        assert flag(a.cmd, "--zenoh-config") == str(cfgs[vid])
        assert "--zenoh-listen" not in a.cmd and "--zenoh-connect" not in a.cmd
    with pytest.raises(PlanError, match="router's config"):
        plan_swarm(fig9b, SwarmOptions(secure=True), files(tmp_path))


def test_orders_cover_every_role() -> None:
    assert set(START_ORDER) == {r for group in STOP_ORDER for r in group}
    assert STOP_ORDER[0] == ("agent",) and STOP_ORDER[1] == ("vehicles",)
    assert ChildSpec("a", "agent", ("x",), (1, 2)).ready_count == 2


def test_options_are_validated() -> None:
    with pytest.raises(ValueError, match="vehicles_per_process"):
        SwarmOptions(vehicles_per_process=0)
    with pytest.raises(ValueError, match="host_drive"):
        SwarmOptions(host_drive="fibres")
