"""The launcher's security options: MAVLink 2 signing keys and the secured Zenoh mode."""

from __future__ import annotations

from pathlib import Path

from mavformation.adapters.zenoh import secure as zenoh_secure


def signing_key_path(choice: str | None, out_dir: Path) -> Path | None:
    """``--signing-key FILE|generate`` -> the key file every vehicle and agent is given.

    Raises SigningKeyError (a message for a person) before anything is started."""
    if choice is None:
        return None
    from mavlink_common.signing_keys import generate_key_file, load_key

    if choice == "generate":
        path = out_dir / "signing.key"
        generate_key_file(path, overwrite=True)
        return path
    path = Path(choice)
    load_key(path)  # fail before starting anything
    return path


def prepare_zenoh(
    out_dir: Path, swarm: str, vehicle_ids: list[int], port: int
) -> zenoh_secure.SecureRun:
    """A CA, one certificate per agent and the router's, with its access-control rules."""
    return zenoh_secure.prepare_secure_run(
        out_dir / "zenoh", swarm, vehicle_ids, router_listen=[f"tls/127.0.0.1:{port}"]
    )
