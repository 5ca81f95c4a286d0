"""The receive thread of the agent's MAVLink link (``MavlinkVehicleLink`` is a ``LinkReceiver``).

It parses every datagram, keeps the vehicle's view (heartbeat, parameters, acknowledgements,
origin) and the newest LOCAL_POSITION_NED in order (duplicates re-answered, reboots and
out-of-order states counted), sends our HEARTBEAT at 1 Hz and streams the hover setpoint while
``start_offboard``/``arm`` wait. Every attribute below is the link's own, guarded by ``_cond``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from mavformation.adapters.mavlink.config import MavlinkLinkConfig
from mavformation.adapters.mavlink.handshake import VehicleInfo, offset_from_origin
from mavformation.adapters.mavlink.transport import MavlinkTransport
from mavformation.adapters.mavlink.view import VehicleView
from mavformation.agent.ports import AttitudeThrustSetpoint
from mavformation.core.frames import normalized_thrust, q_ned_frd_from_q_enu_flu

log = logging.getLogger(__name__)

MASK_IGNORE_RATES = 1 | 2 | 4  # SET_ATTITUDE_TARGET: attitude + thrust
TIME_RESET_MS = 1000  # time_boot_ms this far backwards = the vehicle rebooted
STREAM_PERIOD_S = 0.05  # hover stream of start_offboard/arm: 20 Hz (PX4 wants >= 2 Hz)


@dataclass(frozen=True)
class RawState:
    """A LOCAL_POSITION_NED as received (local NED), not yet taken by the agent."""

    time_boot_ms: int
    n: int  # index among accepted states
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    arrival_s: float


class LinkReceiver:
    """The link's receive side; the state it shares with the API side is declared here."""

    cfg: MavlinkLinkConfig
    _clock: Callable[[], float]
    _cond: threading.Condition
    _bump: Callable[..., None]
    _udp: MavlinkTransport
    _send: Callable[[Any], bool]
    _view: VehicleView
    _info: VehicleInfo | None
    _offset_enu_m: NDArray[np.float64]
    _pending: RawState | None
    _n_states: int
    _last_lpos_ms: int | None
    _took_any: bool
    _last_answer: tuple[int, Any] | None
    _stream: AttitudeThrustSetpoint | None
    _next_stream_s: float
    _next_hb_s: float
    _stop: threading.Event
    _on_state: Callable[[], None] | None
    _timesync: dict[int, tuple[int, float]]  # our TIMESYNC ts1 [ns] -> (tc1 [ns], rx Unix s)

    def _unanswering_ms(self) -> int:
        """A time_boot_ms that answers no state (the newest state's + 1 ms): in lockstep it
        releases no step, and in any mode it is never mistaken for an answer."""
        return ((self._last_lpos_ms or 0) + 1) % (1 << 32)

    def _setpoint_msg(self, sp: AttitudeThrustSetpoint, t_ms: int) -> Any | None:
        info = self._info
        if info is None:
            self._bump("setpoint_before_connect")
            return None
        q = np.asarray(sp.q_enu_flu, dtype=np.float64)
        norm = float(np.linalg.norm(q)) if q.shape == (4,) else math.nan
        if not (math.isfinite(norm) and norm > 1e-6 and math.isfinite(sp.thrust_n)):
            self._bump("setpoint_invalid", f"thrust_n={sp.thrust_n!r}, q_enu_flu={q!r}")
            return None
        if abs(norm - 1.0) > 1e-3:
            self._bump("setpoint_q_renormalized", f"|q| = {norm:.4f}")
        if not 0.0 <= sp.thrust_n <= info.max_thrust_n:
            self._bump("thrust_clipped", f"{sp.thrust_n:.3f} N outside [0, {info.max_thrust_n}]")
        q_ned = [float(c) for c in q_ned_frd_from_q_enu_flu(q)]
        thrust = normalized_thrust(sp.thrust_n, info.max_thrust_n)
        return mavlink.MAVLink_set_attitude_target_message(
            t_ms, info.sysid, info.compid, MASK_IGNORE_RATES, q_ned, 0.0, 0.0, 0.0, thrust
        )

    @contextlib.contextmanager
    def _streaming(self, sp: AttitudeThrustSetpoint | None) -> Iterator[None]:
        """Send ``sp`` every STREAM_PERIOD_S from the receive thread meanwhile (None: nothing)."""
        with self._cond:
            self._stream, self._next_stream_s = sp, self._clock()
        try:
            yield
        finally:
            with self._cond:
                self._stream = None

    # ------------------------------------------------------------------ receive thread
    def _run(self) -> None:
        while not self._stop.is_set():
            wake = self._next_hb_s if self._udp.peer is not None else math.inf
            if self._stream is not None:
                wake = min(wake, self._next_stream_s)
            ready = self._udp.wait_readable(min(0.1, wake - self._clock()))
            try:
                if ready:
                    for m, addr in self._udp.receive():
                        try:
                            self._dispatch(m, addr)
                        except Exception as exc:
                            self._bump("handler_error", f"{m.get_type()}: {exc!r}")
                self._timers()
            except Exception as exc:  # never let the thread die
                self._bump("handler_error", f"{type(exc).__name__}: {exc}")

    def _dispatch(self, m: Any, addr: tuple[str, int]) -> None:
        mtype, src, comp = m.get_type(), m.get_srcSystem(), m.get_srcComponent()
        with self._cond:
            v = self._view
            if v.sysid is None:
                if not self._is_vehicle_heartbeat(m, comp):
                    self._bump("before_vehicle", log_first=False)
                    return
                v.sysid = src
                log.info("mavlink link %d: vehicle sysid %d", self.cfg.listen_port, src)
            if src != v.sysid:
                self._bump("other_sysid", f"{mtype} from sysid {src}")
                return
            if comp != v.compid:
                self._bump("other_component", f"{mtype} from component {comp}")
                return
            if getattr(m, "target_system", 0) not in (0, self.cfg.own_sysid):
                self._bump("wrong_target", f"{mtype} for sysid {m.target_system}")
                return
            self._udp.heard_from(addr)
            v.frames += 1
            now = self._clock()
            if mtype == "LOCAL_POSITION_NED":
                self._on_local_position(m, now)
            elif mtype == "TIMESYNC":
                if m.tc1 != 0 and len(self._timesync) < 64:  # an answer to one of our probes
                    self._timesync[int(m.ts1)] = (int(m.tc1), time.time())
            else:
                v.on_message(m, now, self._bump)
                if mtype == "GPS_GLOBAL_ORIGIN":
                    self._on_origin()
            self._cond.notify_all()

    def _is_vehicle_heartbeat(self, m: Any, comp: int) -> bool:
        return (
            m.get_type() == "HEARTBEAT"
            and comp == self.cfg.vehicle_compid
            and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID
            and m.type not in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        )

    def _on_origin(self) -> None:
        info, origin = self._info, self._view.gps_origin
        if info is None or origin is None or info.origin_source != "GPS_GLOBAL_ORIGIN":
            return
        assert self.cfg.world_ref is not None
        new = np.array(offset_from_origin(self.cfg.world_ref, origin))
        if np.max(np.abs(new - self._offset_enu_m)) > 1e-3:
            self._bump("origin_changed", f"world ENU offset now {new.round(3).tolist()} m")
            self._offset_enu_m = new

    def _on_local_position(self, m: Any, now: float) -> None:
        pos = (float(m.x), float(m.y), float(m.z))
        vel = (float(m.vx), float(m.vy), float(m.vz))
        if not all(math.isfinite(c) for c in pos + vel):
            self._bump("nonfinite_state", f"time_boot_ms {m.time_boot_ms}")
            return
        t, last = int(m.time_boot_ms), self._last_lpos_ms
        if last is not None and t <= last:
            if t < last - TIME_RESET_MS:
                self._bump("vehicle_time_reset", f"time_boot_ms {last} -> {t} (reboot?)")
            elif t == last:  # a re-sent state (lockstep before time starts)
                self._bump("duplicate_state", log_first=False)
                answer = self._last_answer
                if answer is not None and answer[0] == t:  # our answer was lost: repeat it
                    self._send(answer[1])
                    self._bump("duplicate_state_reanswered", log_first=False)
                elif self._pending is not None:
                    self._pending = RawState(t, self._pending.n, pos, vel, self._pending.arrival_s)
                return
            else:
                self._bump("out_of_order_state", f"time_boot_ms {t} after {last}")
                return
        if self._pending is not None and self._took_any:
            self._bump("superseded", log_first=False)
        self._last_lpos_ms = t
        self._pending = RawState(t, self._n_states, pos, vel, now)
        self._n_states += 1
        if self._on_state is not None:
            self._on_state()

    def _timers(self) -> None:
        now = self._clock()
        if now >= self._next_hb_s and self._udp.peer is not None:  # the first as soon as we can
            self._next_hb_s = max(self._next_hb_s + self.cfg.heartbeat_period_s, now)
            self._send(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                    mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                    3,
                )
            )
        with self._cond:
            sp, due = self._stream, now >= self._next_stream_s
            if sp is not None and due:
                self._next_stream_s = now + STREAM_PERIOD_S
                t_ms = self._unanswering_ms()
        if sp is not None and due:
            msg = self._setpoint_msg(sp, t_ms)
            if msg is not None:
                self._send(msg)
