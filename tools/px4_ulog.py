"""A minimal reader of PX4 ULog files (``*.ulg``, the log PX4 SITL writes under its working
directory): the topics asked for, as numpy structured arrays, and the parameter changes.

Format: PX4's ULog file format (docs.px4.io, "ULog File Format"): a 16-byte header, then
messages ``uint16 size, uint8 type, payload``; ``F`` formats (``name:type field;...``), ``A``
subscriptions (multi id, message id, name), ``D`` data (message id, then the packed fields;
trailing padding may be left out), ``P`` parameters (after the header: changes, timed by the last
data sample seen). Nested types are not needed for the topics read here and are refused.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from pathlib import Path

import numpy as np

_MAGIC = b"ULog\x01\x12\x35"
_BASIC = {
    "int8_t": "i1", "uint8_t": "u1", "int16_t": "<i2", "uint16_t": "<u2", "int32_t": "<i4",
    "uint32_t": "<u4", "int64_t": "<i8", "uint64_t": "<u8", "float": "<f4", "double": "<f8",
    "bool": "u1", "char": "S1",
}  # fmt: skip


def _dtype(fmt: str) -> np.dtype | None:
    """numpy dtype of a ``type name;type name;...`` field list (None: a nested type)."""
    fields = []
    for item in filter(None, fmt.split(";")):
        typ, name = item.rsplit(" ", 1)
        base, _, n = typ.partition("[")
        if base not in _BASIC:
            return None
        shape = (int(n.rstrip("]")),) if n else ()
        fields.append((name, _BASIC[base], shape) if shape else (name, _BASIC[base]))
    return np.dtype(fields)


class ULog:
    """``topics``: {name: structured array} of multi id 0; ``param_changes``: (time_s, name,
    value) in file order; ``params``: the initial values."""

    def __init__(self, path: str | Path, wanted: Iterable[str]) -> None:
        data = Path(path).read_bytes()
        if not data.startswith(_MAGIC):
            raise ValueError(f"{path}: not a ULog file (bad magic)")
        want = set(wanted)
        formats: dict[str, str] = {}
        subs: dict[int, tuple[str, np.dtype]] = {}
        chunks: dict[str, list[bytes]] = {w: [] for w in want}
        self.params: dict[str, float] = {}
        self.param_changes: list[tuple[float, str, float]] = []
        last_t_us, seen_data, pos = 0, False, 16
        while pos + 3 <= len(data):
            size, kind = struct.unpack_from("<HB", data, pos)
            body = data[pos + 3 : pos + 3 + size]
            pos += 3 + size
            if len(body) < size:
                break  # a truncated last message
            if kind == ord("F"):
                name, _, fmt = body.decode(errors="replace").partition(":")
                formats[name] = fmt
            elif kind == ord("A"):
                multi, msg_id = struct.unpack_from("<BH", body)
                name = body[3:].decode(errors="replace")
                if name in want and multi == 0:
                    dt = _dtype(formats[name])
                    if dt is None:
                        raise ValueError(f"{path}: {name}: nested types are not supported")
                    subs[msg_id] = (name, dt)
            elif kind == ord("D"):
                (msg_id,) = struct.unpack_from("<H", body)
                seen_data = True
                if msg_id in subs:
                    name, dt = subs[msg_id]
                    rec = body[2:].ljust(dt.itemsize, b"\0")[: dt.itemsize]
                    chunks[name].append(rec)
                    last_t_us = struct.unpack_from("<Q", rec)[0]
            elif kind == ord("P"):
                klen = body[0]
                typ, name = body[1 : 1 + klen].decode(errors="replace").split(" ", 1)
                raw = body[1 + klen :]
                value = float(struct.unpack_from("<f" if typ == "float" else "<i", raw)[0])
                if seen_data:
                    self.param_changes.append((last_t_us / 1e6, name, value))
                else:
                    self.params[name] = value
        self.topics: dict[str, np.ndarray] = {}
        for name, recs in chunks.items():
            dt = next((d for n, d in subs.values() if n == name), None)
            if dt is not None and recs:
                self.topics[name] = np.frombuffer(b"".join(recs), dtype=dt)
