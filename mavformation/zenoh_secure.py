"""Secured Zenoh mode: a run's own certificate authority, mutual TLS and access control.

One call (``prepare_secure_run``) writes everything a secured run needs into a directory:

- ``ca.pem``: a certificate authority made for this run. Its private key is never written: once
  the run's certificates are signed nobody, not even the launcher, can mint another one.
- ``router.pem`` / ``router.key``: the router's certificate (SAN: the hosts it is reached by).
- ``agent-<id>.pem`` / ``agent-<id>.key``: one client certificate per vehicle, common name
  ``agent-<id>``; the router's access-control rules are keyed on that name.
- ``router.json5`` and ``agent-<id>.json5``: zenoh configs for ``run_router(..., config_file)``
  and ``ZenohSessionConfig(mode="client", config_file=...)``.

Private keys are created 0600 and existing files are never overwritten. What the rules allow
and what this mode does not protect against: docs/zenoh.md, "Secured mode".
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from mavformation import wire

ROUTER_COMMON_NAME = "mavformation-router"
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1")
DEFAULT_ROUTER_LISTEN = ("tls/127.0.0.1:7447",)
DEFAULT_VALID_DAYS = 30
CA_FILE = "ca.pem"
ROUTER_CONFIG_FILE = "router.json5"

_KEY_MODE = 0o600
_PUBLIC_MODE = 0o644
_CLOCK_SKEW = dt.timedelta(hours=1)  # certificates are valid from an hour ago


def agent_common_name(vehicle_id: int) -> str:
    """The certificate common name of vehicle ``vehicle_id``'s session: ``agent-<id>``."""
    return f"agent-{_check_id(vehicle_id)}"


def agent_config_file(directory: str | os.PathLike[str], vehicle_id: int) -> Path:
    """Where ``prepare_secure_run`` writes vehicle ``vehicle_id``'s client config."""
    return Path(directory) / f"{agent_common_name(vehicle_id)}.json5"


@dataclass(frozen=True)
class KeyPair:
    """A PEM certificate and its PEM (PKCS#8, unencrypted, 0600) private key."""

    certificate: Path
    private_key: Path


@dataclass(frozen=True)
class RunCredentials:
    """The certificates of one run (``generate_credentials``)."""

    directory: Path
    ca_certificate: Path
    router: KeyPair
    agents: Mapping[int, KeyPair]


@dataclass(frozen=True)
class SecureRun:
    """Credentials and the config files written for them (``prepare_secure_run``)."""

    credentials: RunCredentials
    swarm: str
    router_config: Path
    agent_configs: Mapping[int, Path]
    router_listen: tuple[str, ...]
    agent_connect: tuple[str, ...]


def generate_credentials(
    directory: str | os.PathLike[str],
    vehicle_ids: Iterable[int],
    *,
    router_hosts: Sequence[str] = DEFAULT_ROUTER_HOSTS,
    valid_days: int = DEFAULT_VALID_DAYS,
) -> RunCredentials:
    """Create a CA for this run, sign the router's and every agent's certificate with it.

    ``router_hosts``: DNS names and IP addresses agents use to reach the router (its
    certificate's subject alternative names; agents verify them). The CA's private key only
    lives in memory. Raises FileExistsError rather than overwrite a file.
    """
    ids = _check_ids(vehicle_ids)
    if not router_hosts:
        raise ValueError("router_hosts must name at least one host")
    if valid_days < 1:
        raise ValueError(f"valid_days must be >= 1, got {valid_days}")
    out = Path(directory)
    out.mkdir(mode=0o700, parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC)
    not_before, not_after = now - _CLOCK_SKEW, now + dt.timedelta(days=valid_days)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name(f"mavformation run CA {now:%Y%m%dT%H%M%SZ}")
    ca_cert = (
        _builder(ca_name, ca_name, ca_key.public_key(), not_before, not_after)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    ca_path = out / CA_FILE
    _write(ca_path, ca_cert.public_bytes(serialization.Encoding.PEM), _PUBLIC_MODE)

    def issue(stem: str, common_name: str, sans: list[x509.GeneralName]) -> KeyPair:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            _builder(_name(common_name), ca_cert.subject, key.public_key(), not_before, not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_key_usage(ca=False), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
            )
            .sign(ca_key, hashes.SHA256())
        )
        pair = KeyPair(out / f"{stem}.pem", out / f"{stem}.key")
        key_pem = key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
        _write(pair.private_key, key_pem, _KEY_MODE)
        _write(pair.certificate, cert.public_bytes(serialization.Encoding.PEM), _PUBLIC_MODE)
        return pair

    router = issue("router", ROUTER_COMMON_NAME, [_san(h) for h in router_hosts])
    agents = {
        vid: issue(agent_common_name(vid), agent_common_name(vid), [_san(agent_common_name(vid))])
        for vid in ids
    }
    return RunCredentials(out, ca_path, router, agents)


def access_control_config(swarm: str, vehicle_ids: Iterable[int]) -> dict[str, Any]:
    """The router's ``access_control`` section: default deny, and per agent (by cert CN):

    - ingress ``put`` only on ``mavformation/<swarm>/vehicles/<own id>/**``;
    - ingress ``liveliness_token`` only on ``.../vehicles/<own id>/alive``;
    - ingress subscriber and liveliness-subscriber declarations on the swarm's keys
      (``mavformation/<swarm>/vehicles/**``), so every agent reads every state and token;
    - egress ``put``, ``liveliness_token`` and ``declare_subscriber`` on the swarm's keys, so the
      router delivers states and tokens (a declared Publisher only sends once it has heard of a
      matching subscriber). Nothing else: no delete, query, queryable or other key.
    """
    swarm = wire.validate_swarm(swarm)
    ids = _check_ids(vehicle_ids)
    vehicles = f"mavformation/{swarm}/vehicles"
    everyone = "swarm agents"
    rules: list[dict[str, Any]] = [
        _rule(
            "read swarm",
            "ingress",
            ["declare_subscriber", "declare_liveliness_subscriber"],
            [f"{vehicles}/**"],
        ),
        _rule(
            "deliver swarm",
            "egress",
            ["put", "liveliness_token", "declare_subscriber"],
            [f"{vehicles}/**"],
        ),
    ]
    subjects: list[dict[str, Any]] = [
        {"id": everyone, "cert_common_names": [agent_common_name(v) for v in ids]}
    ]
    policies: list[dict[str, Any]] = [
        {"id": "swarm", "rules": ["read swarm", "deliver swarm"], "subjects": [everyone]}
    ]
    for vid in ids:
        cn = agent_common_name(vid)
        rules.append(_rule(f"put own {vid}", "ingress", ["put"], [f"{vehicles}/{vid}/**"]))
        rules.append(
            _rule(f"token own {vid}", "ingress", ["liveliness_token"], [f"{vehicles}/{vid}/alive"])
        )
        subjects.append({"id": cn, "cert_common_names": [cn]})
        policies.append(
            {"id": f"own {vid}", "rules": [f"put own {vid}", f"token own {vid}"], "subjects": [cn]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    credentials: RunCredentials,
    swarm: str,
    vehicle_ids: Iterable[int],
    listen: Sequence[str] = DEFAULT_ROUTER_LISTEN,
) -> dict[str, Any]:
    """The router's zenoh config: TLS only, client certificates required, access control on."""
    endpoints = _check_tls_endpoints("listen", listen)
    return {
        "mode": "router",
        "listen": {"endpoints": endpoints},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": str(credentials.ca_certificate),
                    "listen_certificate": str(credentials.router.certificate),
                    "listen_private_key": str(credentials.router.private_key),
                    "enable_mtls": True,
                },
            }
        },
        "access_control": access_control_config(swarm, vehicle_ids),
    }


def agent_config(
    credentials: RunCredentials,
    vehicle_id: int,
    connect: Sequence[str] = DEFAULT_ROUTER_LISTEN,
) -> dict[str, Any]:
    """Vehicle ``vehicle_id``'s client config: TLS to the router with its own certificate,
    the router's certificate checked against the run's CA (name verified)."""
    endpoints = _check_tls_endpoints("connect", connect)
    try:
        pair = credentials.agents[_check_id(vehicle_id)]
    except KeyError:
        msg = f"no certificate for vehicle {vehicle_id} in {credentials.directory}"
        raise ValueError(msg) from None
    return {
        "mode": "client",
        "connect": {"endpoints": endpoints},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": str(credentials.ca_certificate),
                    "connect_certificate": str(pair.certificate),
                    "connect_private_key": str(pair.private_key),
                    "enable_mtls": True,
                    "verify_name_on_connect": True,
                },
            }
        },
    }


def write_config(config: Mapping[str, Any], path: str | os.PathLike[str]) -> Path:
    """Write a zenoh config as JSON (valid JSON5); refuses to overwrite."""
    out = Path(path)
    _write(out, (json.dumps(config, indent=2) + "\n").encode(), _PUBLIC_MODE)
    return out


def prepare_secure_run(
    directory: str | os.PathLike[str],
    swarm: str,
    vehicle_ids: Iterable[int],
    *,
    router_listen: Sequence[str] = DEFAULT_ROUTER_LISTEN,
    agent_connect: Sequence[str] | None = None,
    router_hosts: Sequence[str] = DEFAULT_ROUTER_HOSTS,
    valid_days: int = DEFAULT_VALID_DAYS,
) -> SecureRun:
    """Certificates plus ``router.json5`` and ``agent-<id>.json5`` in ``directory``.

    ``agent_connect`` defaults to ``router_listen`` (right when the router listens on a
    concrete address; give the router's reachable address when it listens on 0.0.0.0).
    """
    swarm = wire.validate_swarm(swarm)
    ids = _check_ids(vehicle_ids)
    listen = tuple(_check_tls_endpoints("router_listen", router_listen))
    connect = tuple(
        _check_tls_endpoints("agent_connect", listen if agent_connect is None else agent_connect)
    )
    creds = generate_credentials(directory, ids, router_hosts=router_hosts, valid_days=valid_days)
    router_path = write_config(
        router_config(creds, swarm, ids, listen), creds.directory / ROUTER_CONFIG_FILE
    )
    agent_paths = {
        vid: write_config(
            agent_config(creds, vid, connect), agent_config_file(creds.directory, vid)
        )
        for vid in ids
    }
    return SecureRun(creds, swarm, router_path, agent_paths, listen, connect)


# --- helpers ----------------------------------------------------------------------------------


def _check_id(vehicle_id: int) -> int:
    if isinstance(vehicle_id, bool) or not isinstance(vehicle_id, int):
        raise ValueError(f"vehicle id must be an int, got {vehicle_id!r}")
    if not 1 <= vehicle_id <= wire.MAX_VEHICLE_ID:
        raise ValueError(f"vehicle id must be in 1..{wire.MAX_VEHICLE_ID}, got {vehicle_id}")
    return vehicle_id


def _check_ids(vehicle_ids: Iterable[int]) -> list[int]:
    ids = [_check_id(v) for v in vehicle_ids]
    if not ids:
        raise ValueError("need at least one vehicle id")
    if len(set(ids)) != len(ids):
        raise ValueError(f"duplicate vehicle ids in {ids}")
    return sorted(ids)


def _check_tls_endpoints(what: str, endpoints: Sequence[str]) -> list[str]:
    if isinstance(endpoints, str):
        raise ValueError(f"{what} must be a list of endpoints, got {endpoints!r}")
    eps = list(endpoints)
    if not eps:
        raise ValueError(f"{what} needs at least one tls/<host>:<port> endpoint")
    for ep in eps:
        if not isinstance(ep, str) or not ep.startswith("tls/") or ":" not in ep[4:]:
            raise ValueError(f"{what} endpoint must look like 'tls/127.0.0.1:7447', got {ep!r}")
    return eps


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": key_exprs,
    }


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "mavformation"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _builder(
    subject: x509.Name,
    issuer: x509.Name,
    public_key: ec.EllipticCurvePublicKey,
    not_before: dt.datetime,
    not_after: dt.datetime,
) -> x509.CertificateBuilder:
    return (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(issuer)
        .public_key(public_key)
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
    )


def _key_usage(*, ca: bool) -> x509.KeyUsage:
    return x509.KeyUsage(
        digital_signature=not ca,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=not ca,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _write(path: Path, data: bytes, mode: int) -> None:
    """Create ``path`` with ``mode`` (never wider: no umask race, no overwrite)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as f:
        os.fchmod(fd, mode)
        f.write(data)
