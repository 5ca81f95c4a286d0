"""A swarm of real autopilots, without them: the plan (one autopilot per vehicle, homed at its
start, in its own directory), the refusals before anything starts (binary, port, disturbance),
PX4's machine-wide instance locks, the readiness of a child that prints no ready line, and the
CLI's exit status. The flights themselves: tests/real_autopilots/test_swarm_autopilots.py."""

from __future__ import annotations

import dataclasses
import fcntl
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mavformation.launch import autopilots
from mavformation.launch.autopilots import (
    AutopilotError,
    check_binary,
    free_px4_instances,
    home_of,
)
from mavformation.launch.options import SwarmOptions
from mavformation.launch.plan import ChildSpec, PlanError, RunFiles, plan_swarm
from mavformation.launch.sitl_prep import prepare_autopilots
from mavformation.launch.supervisor import Supervisor
from mavformation.scenario.load import load_scenario
from mavformation.scenario.schema import Scenario
from mavlink_common.geo import enu_from_geodetic

REPO = Path(__file__).resolve().parents[2]
FIG10 = REPO / "tools" / "scenarios" / "paper_fig10.toml"
PY = "/py"


def flag(cmd: tuple[str, ...], name: str) -> str:
    hits = [i for i, a in enumerate(cmd) if a == name]
    assert len(hits) == 1, f"{name} appears {len(hits)} times in {cmd}"
    return cmd[hits[0] + 1]


@pytest.fixture(scope="module")
def fig10() -> Scenario:
    return load_scenario(FIG10)


@pytest.fixture
def fake_bin(tmp_path: Path) -> Path:
    """An executable file where the build puts px4 (<build>/bin/px4, <build>/etc beside)."""
    b = tmp_path / "build" / "bin" / "px4"
    b.parent.mkdir(parents=True)
    b.write_text("#!/bin/sh\nexit 0\n")
    b.chmod(0o755)
    return b


def plan_for(sc: Scenario, kind: str, out: Path, bin_path: Path, instances: tuple[int, ...]):
    opts = SwarmOptions(out_dir=out, vehicles=kind, autopilot_bin=bin_path)
    files = RunFiles(out, out / "scenario.toml", out / "vehicles.json", autopilot_bin=bin_path,
                     autopilot_instances=instances)  # fmt: skip
    return plan_swarm(sc, opts, files, python=PY)


def test_px4_plan_one_instance_per_vehicle_homed_at_its_start(
    fig10: Scenario, tmp_path: Path, fake_bin: Path
) -> None:
    out = tmp_path / "run"
    plan = plan_for(fig10, "px4-sih", out, fake_bin, (0, 3, 4))  # instances 1, 2 held elsewhere
    assert not out.exists(), "plan_swarm must not write anything"
    vehicles, agents = plan.of("vehicles"), plan.of("agent")
    assert [c.name for c in vehicles] == ["px4_1", "px4_2", "px4_3"]
    assert len({c.cwd for c in vehicles}) == 3 and all(c.cwd.parent == out for c in vehicles)
    for c, v, k, a in zip(vehicles, fig10.vehicles, (0, 3, 4), agents, strict=True):
        env = dict(c.env)
        assert c.cmd == (str(fake_bin), "-i", str(k), "-d", str(fake_bin.parent.parent / "etc"))
        assert env["PX4_PARAM_MAV_SYS_ID"] == str(v.vehicle_id)  # not instance + 1
        home = [float(env[f"PX4_HOME_{x}"]) for x in ("LAT", "LON", "ALT")]
        enu = enu_from_geodetic(fig10.world, type(fig10.world)(*home))
        np.testing.assert_allclose(enu, [v.start_enu_m[0], v.start_enu_m[1], 0.0], atol=2e-3)
        assert c.ready_text == "Ready for takeoff" and c.await_ready
        # each agent listens where its instance sends, agrees t = 0 over Zenoh, speaks PX4
        assert flag(a.cmd, "--api-port") == str(14540 + k)
        assert "--mission-start-s" not in a.cmd and flag(a.cmd, "--autopilot") == "px4"
        assert flag(a.cmd, "--disturbances") == "ignore"  # the launcher plays them as wind


def test_arducopter_plan_serial_ports(fig10: Scenario, tmp_path: Path, fake_bin: Path) -> None:
    plan = plan_for(fig10, "ardupilot-sitl", tmp_path, fake_bin, (0, 1, 2))
    for k, (c, a) in enumerate(zip(plan.of("vehicles"), plan.of("agent"), strict=True)):
        assert flag(c.cmd, "-I") == str(k) and flag(c.cmd, "--sysid") == str(k + 1)
        assert flag(c.cmd, "--serial0") == f"udpclient:127.0.0.1:{14540 + k}"
        assert flag(c.cmd, "--serial1") == "udpclient:127.0.0.1:14550"  # the launcher's GCS
        assert flag(a.cmd, "--api-port") == str(14540 + k)
        assert flag(a.cmd, "--autopilot") == "ardupilot"


def test_home_is_the_start_on_the_ground(fig10: Scenario) -> None:
    h = home_of(fig10.world, (30.0, -40.0, 2.0))
    np.testing.assert_allclose(enu_from_geodetic(fig10.world, h), [30.0, -40.0, 0.0], atol=1e-6)


@pytest.mark.parametrize(
    ("make", "says"),
    [
        (lambda p: p / "nope", "no such file"),
        (lambda p: p, "not a file"),
        (lambda p: (p / "f").write_text("") or p / "f", "not executable"),
    ],
)
def test_binary_refusals(tmp_path: Path, make: object, says: str) -> None:
    path = make(tmp_path)  # type: ignore[operator]
    with pytest.raises(AutopilotError, match=says) as err:
        check_binary(path, "--px4-bin", "X_UNSET_ENV")
    assert "--px4-bin" in str(err.value)


def test_no_binary_names_flag_and_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("MAVFORMATION_PX4_BIN", raising=False)
    with pytest.raises(AutopilotError, match="--px4-bin: required .*MAVFORMATION_PX4_BIN"):
        check_binary(None, "--px4-bin", "MAVFORMATION_PX4_BIN")


def test_px4_instances_skip_those_another_px4_holds(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(autopilots, "PX4_LOCK", str(tmp_path / "px4_lock-{}"))
    held = []
    for k in (0, 2):  # another PX4 (any namespace) holds instances 0 and 2: it keeps a lock
        r, w = os.pipe()
        child = subprocess.Popen(
            [sys.executable, "-c", "import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_RDWR | "
             "os.O_CREAT); fcntl.lockf(fd, fcntl.LOCK_EX); os.write(int(sys.argv[2]), b'x'); "
             "sys.stdin.read()", str(tmp_path / f"px4_lock-{k}"), str(w)],
            stdin=subprocess.PIPE, pass_fds=(w,),
        )  # fmt: skip
        os.close(w)
        assert os.read(r, 1) == b"x"
        os.close(r)
        held.append(child)
    try:
        assert free_px4_instances(3) == [1, 3, 4]
        with pytest.raises(AutopilotError, match="only 8 of 0-9 are free"):
            free_px4_instances(9)
    finally:
        for c in held:
            assert c.stdin is not None
            c.stdin.close()
            c.wait(timeout=10)
    fd = os.open(tmp_path / "px4_lock-0", os.O_RDWR)
    fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released with its holder
    os.close(fd)


@pytest.mark.parametrize(
    ("kind", "port", "says"),
    [(socket.SOCK_DGRAM, 14541, r"UDP 127\.0\.0\.1:14541 \(agent 2's API link\)"),
     (socket.SOCK_STREAM, 7451, r"TCP 127\.0\.0\.1:7451 \(a Zenoh listener"),
     (socket.SOCK_STREAM, 5773, r"TCP 127\.0\.0\.1:5773 \(ardupilot-sitl of vehicle 2\)")],
)  # fmt: skip
def test_port_in_use_is_refused_naming_it(
    fig10: Scenario, tmp_path: Path, fake_bin: Path, kind: int, port: int, says: str
) -> None:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", port))
        if kind == socket.SOCK_STREAM:
            s.listen(1)
        opts = SwarmOptions(out_dir=tmp_path, vehicles="ardupilot-sitl", autopilot_bin=fake_bin)
        with pytest.raises(PlanError, match=says):
            prepare_autopilots(fig10, opts)


def test_vertical_disturbance_refused_unless_ignored(tmp_path: Path, fake_bin: Path) -> None:
    f = tmp_path / "up.toml"
    f.write_text(FIG10.read_text().replace("[0.0, -1.58, 0.0]", "[0.0, -1.0, 0.5]"))
    sc = load_scenario(f)
    opts = SwarmOptions(out_dir=tmp_path, vehicles="px4-sih", autopilot_bin=fake_bin,
                        gcs_port=24550, zenoh_port_base=27450)  # fmt: skip
    with pytest.raises(PlanError, match=r"step \[0.0, -1.0, 0.5\] N on vehicle 2 .*vertical"):
        prepare_autopilots(sc, opts)
    prep = prepare_autopilots(sc, dataclasses.replace(opts, ignore_disturbances=True))
    assert prep.winds == {} and any("ignored" in n for n in prep.notes)
    assert prep.scenario.start == "ground" and "start=" in " ".join(prep.scenario.overrides)


@pytest.mark.parametrize(
    ("kw", "says"),
    [({"lockstep": True}, "--lockstep"), ({"vehicles_per_process": 2}, "--vehicles-per-process"),
     ({"signing_key": "generate"}, "--signing-key")],
)  # fmt: skip
def test_refused_options(fig10: Scenario, tmp_path: Path, kw: dict[str, object], says: str) -> None:
    opts = SwarmOptions(out_dir=tmp_path, vehicles="px4-sih", **kw)  # type: ignore[arg-type]
    with pytest.raises(PlanError, match=f"--vehicles px4-sih: cannot be flown with {says}"):
        plan_swarm(fig10, opts, RunFiles(tmp_path, tmp_path / "s.toml", tmp_path / "v.json"))


def test_ready_on_a_line_of_text(tmp_path: Path) -> None:
    body = "import time\nprint('booting', flush=True)\nprint('INFO Ready for takeoff!', " \
           "flush=True)\ntime.sleep(30)\n"  # fmt: skip
    spec = ChildSpec("px4_1", "vehicles", (sys.executable, "-c", body), (1,), cwd=tmp_path / "d",
                     env=(("X_SEEN", "1"),), ready_text="Ready for takeoff")  # fmt: skip
    spec.cwd.mkdir()  # type: ignore[union-attr]
    with Supervisor(tmp_path) as sup:
        (c,) = sup.start_group([spec], 20.0)
        assert c.is_ready and c.ready[0]["line"] == "INFO Ready for takeoff!"
        assert c.lines[0] == "booting"


def test_cli_missing_binary_exits_2_before_anything_starts(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = subprocess.run(
        [sys.executable, "-m", "mavformation.cli", "swarm", str(FIG10), "--vehicles", "px4-sih",
         "--px4-bin", str(tmp_path / "missing"), "--out", str(out), "--quiet"],
        capture_output=True, text=True, timeout=120, cwd=REPO,
        env={k: v for k, v in os.environ.items() if k != "MAVFORMATION_PX4_BIN"},
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert f"--px4-bin {tmp_path / 'missing'}: no such file" in r.stderr
    assert not out.exists()


@pytest.mark.integration
def test_sigterm_stops_the_swarm_as_ctrl_c_does(tmp_path: Path) -> None:
    """SIGTERM to the launcher (its autopilots have no --exit-with-parent): the agents are
    stopped first, then the vehicles, status 130, and no child of the run is left."""
    import signal
    import time

    from tests.launch.test_run import running_with
    from tests.support.ports import random_block

    out = tmp_path / "run"
    ports = random_block()
    cmd = [sys.executable, "-m", "mavformation.cli", "swarm", str(REPO / "tools" / "scenarios" /
           "paper_fig9b.toml"), "--out", str(out), "--quiet", *ports.cli_args(),
           "--zenoh-port-base", str(ports.zenoh_port_base)]  # fmt: skip
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        log = out / "agent_1.log"
        while not (log.exists() and '"ready": "agent"' in log.read_text()):
            assert p.poll() is None and time.monotonic() < deadline, p.stdout and p.stdout.read()
            time.sleep(0.1)
        p.send_signal(signal.SIGTERM)
        text, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, text
    assert "interrupted: stopping agents, then vehicles" in text
    assert running_with(str(out / "agents")) == [] and running_with(str(out / "tlog")) == []


def test_cli_binary_flag_without_its_vehicles(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mavformation.cli.main import main

    out = tmp_path / "run"
    rc = main(["swarm", str(FIG10), "--px4-bin", "/x/px4", "--out", str(out)])
    assert rc == 2 and "--px4-bin flies only with --vehicles px4-sih" in capsys.readouterr().err
    assert not out.exists()
