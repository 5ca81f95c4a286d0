"""MAVLink parameter protocol over a vehicle's ParamTable.

PARAM_REQUEST_LIST -> every PARAM_VALUE (param_count = table size, param_index 0..n-1);
PARAM_REQUEST_READ by index (>= 0) or by id (index -1); PARAM_SET -> the stored value echoed as
PARAM_VALUE on every link, or, if refused, the current value echoed to the sender plus a
STATUSTEXT saying why. Integer parameters are bytewise-encoded (see vehicle_params_table).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicles.autopilot.param_table import (
    PARAM_TYPE_REAL32,
    ParamError,
    decode_wire_value,
    encode_wire_value,
)

if TYPE_CHECKING:
    from sim_vehicles.mavlink.endpoint import MavLink
    from sim_vehicles.mavlink.handler_context import VehicleContext


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00")


def param_value(v: VehicleContext, name: str) -> Any:
    """PARAM_VALUE message for ``name``."""
    spec = v.table.spec(name)
    return mavlink.MAVLink_param_value_message(
        name.encode("ascii"),
        encode_wire_value(spec, v.table.get(name)),
        spec.param_type,
        len(v.table),
        v.table.index_of(name),
    )


def broadcast_param(v: VehicleContext, name: str) -> None:
    """Announce a changed value on every link (as autopilots do after PARAM_SET)."""
    for link in v.links:
        link.send(param_value(v, name))


def _on_request_list(v: VehicleContext, link: MavLink, msg: Any) -> None:
    for name in v.table.names():
        link.send(param_value(v, name))


def _on_request_read(v: VehicleContext, link: MavLink, msg: Any) -> None:
    if msg.param_index >= 0:
        if msg.param_index >= len(v.table):
            v.reject(link, "param_unknown", f"PARAM_REQUEST_READ: no index {msg.param_index}")
            return
        name = v.table.spec_at(msg.param_index).name
    else:
        name = _param_id(msg.param_id)
        if name not in v.table:
            v.reject(link, "param_unknown", f"PARAM_REQUEST_READ: no parameter {name}")
            return
    link.send(param_value(v, name))


def _on_set(v: VehicleContext, link: MavLink, msg: Any) -> None:
    name = _param_id(msg.param_id)
    if name not in v.table:
        v.reject(link, "param_unknown", f"PARAM_SET: no parameter {name}")
        return
    spec = v.table.spec(name)
    try:
        # a sender that declares REAL32 for an integer parameter C-casts: take the number
        wire_type = spec.param_type if msg.param_type != PARAM_TYPE_REAL32 else PARAM_TYPE_REAL32
        value = decode_wire_value(wire_type, msg.param_value)
        v.table.set(name, value)
    except ParamError as exc:
        v.reject(link, "param_set_rejected", f"PARAM_SET refused: {exc}")
        link.send(param_value(v, name))
        return
    broadcast_param(v, name)


HANDLERS = {
    "PARAM_REQUEST_LIST": _on_request_list,
    "PARAM_REQUEST_READ": _on_request_read,
    "PARAM_SET": _on_set,
}
