"""The secured Zenoh mode's certificates: a run's own certificate authority and the router's and
agents' certificates it signs (mavformation/adapters/zenoh/secure.py writes the configs that use
them).

The CA's private key is never written: once the run's certificates are signed nobody, not even
the launcher, can mint another one. Private keys are created 0600 and existing files are never
overwritten.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from mavformation.adapters.zenoh import wire

ROUTER_COMMON_NAME = "mavformation-router"
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1")
DEFAULT_VALID_DAYS = 30
CA_FILE = "ca.pem"

KEY_MODE = 0o600
PUBLIC_MODE = 0o644
_CLOCK_SKEW = dt.timedelta(hours=1)  # certificates are valid from an hour ago


def agent_common_name(vehicle_id: int) -> str:
    """The certificate common name of vehicle ``vehicle_id``'s session: ``agent-<id>``."""
    return f"agent-{check_vehicle_id(vehicle_id)}"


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
    ids = check_vehicle_ids(vehicle_ids)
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
    write_file(ca_path, ca_cert.public_bytes(serialization.Encoding.PEM), PUBLIC_MODE)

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
        write_file(pair.private_key, key_pem, KEY_MODE)
        write_file(pair.certificate, cert.public_bytes(serialization.Encoding.PEM), PUBLIC_MODE)
        return pair

    router = issue("router", ROUTER_COMMON_NAME, [_san(h) for h in router_hosts])
    agents = {
        vid: issue(agent_common_name(vid), agent_common_name(vid), [_san(agent_common_name(vid))])
        for vid in ids
    }
    return RunCredentials(out, ca_path, router, agents)


def check_vehicle_id(vehicle_id: int) -> int:
    if isinstance(vehicle_id, bool) or not isinstance(vehicle_id, int):
        raise ValueError(f"vehicle id must be an int, got {vehicle_id!r}")
    if not 1 <= vehicle_id <= wire.MAX_VEHICLE_ID:
        raise ValueError(f"vehicle id must be in 1..{wire.MAX_VEHICLE_ID}, got {vehicle_id}")
    return vehicle_id


def check_vehicle_ids(vehicle_ids: Iterable[int]) -> list[int]:
    ids = [check_vehicle_id(v) for v in vehicle_ids]
    if not ids:
        raise ValueError("need at least one vehicle id")
    if len(set(ids)) != len(ids):
        raise ValueError(f"duplicate vehicle ids in {ids}")
    return sorted(ids)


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


def write_file(path: Path, data: bytes, mode: int) -> None:
    """Create ``path`` with ``mode`` (never wider: no umask race, no overwrite)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as f:
        os.fchmod(fd, mode)
        f.write(data)
