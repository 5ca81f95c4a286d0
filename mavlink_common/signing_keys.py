"""MAVLink 2 signing key files: load (64 hex digits or 32 raw bytes, mode 0600) and generate.

The same format ``sim-vehicles --signing-key FILE`` reads (``mavlink_common.signing.load_key``).
A generated file holds 64 lowercase hex digits and a newline, created with mode 0600 (never
over an existing file unless ``overwrite``). Errors are ``SigningKeyError`` (a ValueError) with
the path and what to do; the key itself is never put in a message.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from mavlink_common.signing import KEY_LEN, SigningKeyError, load_key, parse_key

__all__ = [
    "KEY_LEN",
    "SigningKeyError",
    "generate_key",
    "generate_key_file",
    "load_key",
    "parse_key",
]


def generate_key() -> bytes:
    """A fresh random 32-byte key (``secrets``)."""
    return secrets.token_bytes(KEY_LEN)


def generate_key_file(path: str | os.PathLike[str], overwrite: bool = False) -> bytes:
    """Write a new key to ``path`` (hex, mode 0600) and return it."""
    p = Path(path)
    key = generate_key()
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(p, flags, 0o600)
    except FileExistsError:
        raise SigningKeyError(
            f"signing key {p}: already exists (refusing to overwrite a key)"
        ) from None
    except OSError as exc:
        raise SigningKeyError(f"signing key {p}: cannot create: {exc.strerror or exc}") from None
    try:
        os.fchmod(fd, 0o600)  # an existing file (overwrite) keeps its mode otherwise
        os.write(fd, (key.hex() + "\n").encode("ascii"))
    finally:
        os.close(fd)
    return key
