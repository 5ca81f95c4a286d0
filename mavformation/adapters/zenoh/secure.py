"""Secured Zenoh mode: a run's own certificate authority, mutual TLS and access control.

One call (``prepare_secure_run``) writes everything a secured run needs into a directory (the
certificates: mavformation/adapters/zenoh/certs.py):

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

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavformation.adapters.zenoh import wire
from mavformation.adapters.zenoh.certs import (
    DEFAULT_ROUTER_HOSTS,
    DEFAULT_VALID_DAYS,
    PUBLIC_MODE,
    RunCredentials,
    agent_common_name,
    check_vehicle_id,
    check_vehicle_ids,
    generate_credentials,
    write_file,
)

DEFAULT_ROUTER_LISTEN = ("tls/127.0.0.1:7447",)
ROUTER_CONFIG_FILE = "router.json5"


def agent_config_file(directory: str | os.PathLike[str], vehicle_id: int) -> Path:
    """Where ``prepare_secure_run`` writes vehicle ``vehicle_id``'s client config."""
    return Path(directory) / f"{agent_common_name(vehicle_id)}.json5"


@dataclass(frozen=True)
class SecureRun:
    """Credentials and the config files written for them (``prepare_secure_run``)."""

    credentials: RunCredentials
    swarm: str
    router_config: Path
    agent_configs: Mapping[int, Path]
    router_listen: tuple[str, ...]
    agent_connect: tuple[str, ...]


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
    ids = check_vehicle_ids(vehicle_ids)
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
        pair = credentials.agents[check_vehicle_id(vehicle_id)]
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
    write_file(out, (json.dumps(config, indent=2) + "\n").encode(), PUBLIC_MODE)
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
    ids = check_vehicle_ids(vehicle_ids)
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
