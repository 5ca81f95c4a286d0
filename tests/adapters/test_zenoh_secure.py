"""Secured Zenoh mode: run certificates, mTLS router with access control, intruders refused.

One router subprocess per module (TLS on a free 127.0.0.1 port, the config from
``prepare_secure_run``); agents are ``ZenohNeighbourBus`` clients with their own certificates.
"""

from __future__ import annotations

import json
import signal
import socket
import stat
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import NameOID

from mavformation.adapters.zenoh import certs as zc
from mavformation.adapters.zenoh import secure as zs
from mavformation.adapters.zenoh import wire
from mavformation.adapters.zenoh.bus import ZenohNeighbourBus
from mavformation.adapters.zenoh.config import ZenohSessionConfig
from mavformation.agent.ports import NeighbourState, SimClock
from mavformation.launch.router import READY_PREFIX

SWARM = "sec"
IDS = (1, 2, 3)
REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def state(vid: int, seq: int, x: float = 0.0) -> NeighbourState:
    return NeighbourState(
        vehicle_id=vid,
        t_s=0.0,
        pos_enu_m=np.array([x, 1.0, 2.0]),
        vel_enu_m_s=np.zeros(3),
        seq=seq,
    )


def open_raw(config: dict) -> zenoh.Session:
    return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))


def close_session(session: zenoh.Session) -> None:
    session.close()  # type: ignore[no-untyped-call]


@pytest.fixture(scope="module")
def secure_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[zs.SecureRun]:
    """A secured run's files and its router, listening with TLS + mTLS + access control."""
    directory = tmp_path_factory.mktemp("secure") / "zenoh"
    run = zs.prepare_secure_run(
        directory, SWARM, IDS, router_listen=[f"tls/127.0.0.1:{free_port()}"]
    )
    code = (
        "import sys; from mavformation.launch.router import run_router; "
        "raise SystemExit(run_router([], sys.argv[1]))"
    )
    router = subprocess.Popen(
        [sys.executable, "-c", code, str(run.router_config)],
        cwd=REPO,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert router.stderr is not None
        line = router.stderr.readline()  # blocks until ready (or the router died: empty line)
        assert line.startswith(READY_PREFIX), line
        yield run
    finally:
        router.send_signal(signal.SIGTERM)
        try:
            rc = router.wait(5.0)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait()
            raise
    assert rc == 0


@pytest.fixture
def agents(secure_run: zs.SecureRun) -> Iterator[tuple[ZenohNeighbourBus, ZenohNeighbourBus]]:
    buses: list[ZenohNeighbourBus] = []
    try:
        for vid in (1, 2):
            cfg = ZenohSessionConfig(mode="client", config_file=str(secure_run.agent_configs[vid]))
            buses.append(ZenohNeighbourBus(vid, SWARM, cfg, SimClock()))
        a, b = buses
        assert a.wait_present([2], 5.0) and b.wait_present([1], 5.0)
        yield a, b
    finally:
        for bus in buses:
            bus.close()


# --- files and configs (no network) ---------------------------------------------------------


def test_generated_credentials_and_configs(tmp_path: Path) -> None:
    run = zs.prepare_secure_run(tmp_path / "z", "s", [2, 1])
    creds = run.credentials
    assert sorted(creds.agents) == [1, 2]
    names = {p.name for p in creds.directory.iterdir()}
    assert names == {
        "ca.pem",
        "router.pem",
        "router.key",
        "router.json5",
        *(f"agent-{i}.{ext}" for i in (1, 2) for ext in ("pem", "key", "json5")),
    }  # in particular no CA private key
    for pair in (creds.router, *creds.agents.values()):
        assert stat.S_IMODE(pair.private_key.stat().st_mode) == 0o600
    ca = x509.load_pem_x509_certificate(creds.ca_certificate.read_bytes())
    for vid, pair in creds.agents.items():
        cert = x509.load_pem_x509_certificate(pair.certificate.read_bytes())
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
        assert cn == zc.agent_common_name(vid) == f"agent-{vid}"
        assert cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)
    router_cert = x509.load_pem_x509_certificate(creds.router.certificate.read_bytes())
    sans = router_cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert sans.get_values_for_type(x509.DNSName) == ["localhost"]
    assert [str(ip) for ip in sans.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    # zenoh accepts the files as they are
    for path in (run.router_config, *run.agent_configs.values()):
        zenoh.Config.from_file(str(path))
    assert run.agent_configs[2] == zs.agent_config_file(creds.directory, 2)
    with pytest.raises(FileExistsError):  # a run's credentials are never overwritten
        zs.prepare_secure_run(tmp_path / "z", "s", [1])


def test_access_control_rules_are_per_agent_and_default_deny() -> None:
    acl = zs.access_control_config("s", [1, 2])
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["put own 2"] == {
        "id": "put own 2",
        "permission": "allow",
        "flows": ["ingress"],
        "messages": ["put"],
        "key_exprs": ["mavformation/s/vehicles/2/**"],
    }
    assert rules["token own 2"]["key_exprs"] == ["mavformation/s/vehicles/2/alive"]
    policy = next(p for p in acl["policies"] if p["id"] == "own 2")
    assert policy["subjects"] == ["agent-2"]
    subject = next(s for s in acl["subjects"] if s["id"] == "agent-2")
    assert subject["cert_common_names"] == ["agent-2"]
    every_put = [r for r in acl["rules"] if "put" in r["messages"] and r["flows"] == ["ingress"]]
    assert len(every_put) == 2  # no rule lets anyone put beyond their own subtree
    assert all("delete" not in r["messages"] for r in acl["rules"])


def test_bad_arguments_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="tls/"):
        zs.prepare_secure_run(tmp_path / "a", "s", [1], router_listen=["tcp/127.0.0.1:7447"])
    with pytest.raises(ValueError, match="duplicate"):
        zc.generate_credentials(tmp_path / "b", [1, 1])
    with pytest.raises(ValueError, match="vehicle id"):
        zc.generate_credentials(tmp_path / "c", [0])
    with pytest.raises(ValueError):
        zs.access_control_config("bad/swarm", [1])


# --- real sessions through the secured router ---------------------------------------------------


def test_agents_exchange_states_over_mtls(agents, capsys) -> None:
    a, b = agents
    t0 = time.monotonic()
    a.publish(state(1, 1, x=1.0))
    b.publish(state(2, 1, x=2.0))
    assert a.wait_for_step(1, [2], 5.0) and b.wait_for_step(1, [1], 5.0)
    dt_ms = (time.monotonic() - t0) * 1e3
    assert a.neighbours()[2].pos_enu_m[0] == 2.0 and b.neighbours()[1].pos_enu_m[0] == 1.0
    assert a.counters()["accepted"] == 1 and b.counters()["accepted"] == 1
    with capsys.disabled():
        print(f"\n[secure] agents 1 and 2 exchanged states over mTLS in {dt_ms:.1f} ms")


def test_sessions_without_a_valid_client_certificate_are_refused(
    secure_run: zs.SecureRun, tmp_path: Path, capsys
) -> None:
    creds = secure_run.credentials
    connect = list(secure_run.agent_connect)
    # 1. trusts the router, but brings no client certificate
    no_cert = zs.agent_config(creds, 3, connect)
    tls = no_cert["transport"]["link"]["tls"]
    del tls["connect_certificate"], tls["connect_private_key"]
    tls["enable_mtls"] = False
    # 2. a well-formed agent-1 certificate, but from another CA (another run)
    other = zc.generate_credentials(tmp_path / "other", [1])
    foreign = zs.agent_config(other, 1, connect)
    foreign["transport"]["link"]["tls"]["root_ca_certificate"] = str(creds.ca_certificate)
    # 3. plain TCP to the TLS port
    plain = {
        "mode": "client",
        "connect": {"endpoints": [connect[0].replace("tls/", "tcp/", 1)]},
        "scouting": {"multicast": {"enabled": False}},
    }
    refused = []
    for name, cfg in (("no client cert", no_cert), ("foreign CA", foreign), ("plain tcp", plain)):
        t0 = time.monotonic()
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            close_session(open_raw(cfg))
        refused.append(f"{name} ({(time.monotonic() - t0) * 1e3:.0f} ms)")
    with capsys.disabled():
        print(f"\n[secure] refused at connect: {', '.join(refused)}")


def test_valid_certificate_cannot_put_on_another_vehicles_keys(
    secure_run: zs.SecureRun, agents, capsys
) -> None:
    a, b = agents
    b.publish(state(2, 1, x=2.0))
    assert a.wait_for_step(1, [2], 5.0)
    before = a.counters()

    intruder = open_raw(zs.agent_config(secure_run.credentials, 3, list(secure_run.agent_connect)))
    tokens = []
    try:
        spoof = wire.encode_state(state(2, 1000, x=-99.0))
        vehicles = f"mavformation/{SWARM}/vehicles"
        intruder.put(wire.state_key(SWARM, 2), spoof)  # another vehicle's state key
        intruder.put(f"{vehicles}/*/state", spoof)  # wildcards covering it
        intruder.put(f"{vehicles}/**", spoof)
        intruder.delete(wire.state_key(SWARM, 2))
        intruder.put(wire.state_key(SWARM, 3), wire.encode_state(state(3, 1)))  # its own: allowed
        liveliness = intruder.liveliness()
        tokens.append(liveliness.declare_token(wire.alive_key(SWARM, 7)))
        tokens.append(liveliness.declare_token(wire.alive_key(SWARM, 3)))  # its own: allowed
        # Same session, same priority, reliable: the allowed put arrives after anything before it.
        assert a.wait_for_step(1, [3], 5.0), "the intruder's own put never arrived"
        assert a.wait_present([3], 5.0), "the intruder's own token never arrived"
        after = a.counters()  # counted with the state under one lock: nothing else came
        diff = {k: after[k] - before[k] for k in after if after[k] != before[k]}
        assert diff == {"accepted": 1}, diff  # only vehicle 3's own state; no drop counted either
        assert a.neighbours()[2].seq == 1 and a.neighbours()[2].pos_enu_m[0] == 2.0
        assert 7 not in a.present_ids()
    finally:
        for token in tokens:
            token.undeclare()
        close_session(intruder)

    b.publish(state(2, 2, x=2.5))  # vehicle 2's own puts still go through
    assert a.wait_for_step(2, [2], 5.0)
    assert a.neighbours()[2].pos_enu_m[0] == 2.5
    with capsys.disabled():
        print(
            "\n[secure] agent-3 certificate: 4 writes on vehicle 2's keys denied (0 reached "
            "agent 1), token on vehicle 7 denied; its own put and token delivered; "
            f"agent 1 counters delta {diff}"
        )
