"""``MavlinkVehicleLink``: the agent's VehicleLink over MAVLink 2 / UDP (see docs/agent_mavlink.md).

One UDP socket (default 127.0.0.1:14540+i, the PX4 API port of instance i), pymavlink's generated
``common`` codec (no mavutil connections), replies to the address the vehicle's frames come from.
A daemon receive thread parses every datagram on its own, keeps the vehicle's view (heartbeat,
parameters, acknowledgements, origin) and the newest LOCAL_POSITION_NED, and sends our HEARTBEAT
at 1 Hz; bad input is dropped, counted per kind and logged once per kind, never raised.

Frames: ``latest_state`` returns the world ENU frame (origin offset + ned_to_enu(local NED));
``send_setpoint`` converts the controller's ``q_enu_flu`` to MAVLink's ``q_ned_frd``. Time: the
swarm clock in SIL is the vehicle's boot clock (``t_s = time_boot_ms / 1000``; in lockstep every
vehicle's boot clock is step * step_ms).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from mavformation.adapters.mavlink.config import PX4_API_PORT_BASE, MavlinkLinkConfig
from mavformation.adapters.mavlink.handshake import VehicleInfo, checked_offset, run_handshake
from mavformation.adapters.mavlink.hover import HoverLearner, learned_info, relearn_hover
from mavformation.adapters.mavlink.receive import LinkReceiver, RawState
from mavformation.adapters.mavlink.session import AutopilotKind, LinkError, Session
from mavformation.adapters.mavlink.timesync import probe_clock
from mavformation.adapters.mavlink.transport import Counters, MavlinkTransport
from mavformation.adapters.mavlink.view import (
    PX4_MAIN_OFFBOARD,
    VehicleView,
    ardupilot_mode_is,
    px4_mode_is,
    result_name,
    statustext_message,
)
from mavformation.agent.mission_clock import ClockSync
from mavformation.agent.ports import AttitudeThrustSetpoint, MissionLink, OwnState
from mavformation.core.frames import (
    ned_to_enu,
    q_enu_flu_from_q_ned_frd,
)
from mavlink_common.geo import LatLonAlt
from mavlink_common.links import ByteLink, UdpLink, open_link

__all__ = [
    "PX4_API_PORT_BASE",
    "AutopilotKind",
    "LinkError",
    "LinkStatus",
    "MavlinkLinkConfig",
    "MavlinkVehicleLink",
    "VehicleInfo",
]

log = logging.getLogger(__name__)
F64 = NDArray[np.float64]

_KEEP_TAKEN = 256  # states remembered for answering (seq -> time_boot_ms)


@dataclass(frozen=True)
class LinkStatus:
    """The vehicle as seen by its last HEARTBEAT."""

    alive: bool
    armed: bool
    base_mode: int
    custom_mode: int  # PX4: main << 16 | sub << 24; ArduPilot: mode number
    heartbeat_age_s: float | None


class MavlinkVehicleLink(LinkReceiver):
    """ports.VehicleLink over MAVLink. Thread-safe; blocking helpers are bounded by timeouts."""

    def __init__(
        self,
        cfg: MavlinkLinkConfig,
        clock: Callable[[], float] = time.monotonic,
        on_state: Callable[[], None] | None = None,
    ):
        """``on_state()``: called on the receive thread whenever a new LOCAL_POSITION_NED is
        pending (an agent host's loop sleeps on it); must be quick and must not raise."""
        self.cfg = cfg
        self._on_state = on_state
        self._clock = clock
        self._cond = threading.Condition()  # guards everything the receive thread writes
        self._counters = Counters(f"mavlink link :{cfg.listen_port}")
        self._bump = self._counters.bump
        try:
            if cfg.url is None:
                byte_link: ByteLink = UdpLink(
                    (cfg.listen_host, cfg.listen_port), cfg.remote, follow_sender=True
                )
            else:
                byte_link = open_link(cfg.url)
            self._udp = MavlinkTransport(
                byte_link, cfg.own_sysid, cfg.own_compid, self._counters, cfg.signing_key
            )
        except OSError as exc:
            raise LinkError(str(exc)) from exc
        self._send = self._udp.send
        self._view = VehicleView(cfg.vehicle_sysid, cfg.vehicle_compid)
        self._session = Session(
            self._send, self._cond, self._view, clock, cfg.command_timeout_s, cfg.command_retries
        )
        self._info: VehicleInfo | None = None
        self._hover: HoverLearner | None = None  # ArduPilot: hover thrust learned in flight
        self._offset_enu_m = np.zeros(3)
        self._world_pending = cfg.world_from_vehicle  # no state until set_world
        self._pending: RawState | None = None
        self._n_states = 0
        self._last_lpos_ms: int | None = None
        self._took_any = False
        self._taken: dict[int, tuple[int, float]] = {}  # seq -> (time_boot_ms, arrival_s)
        self._last_answer: tuple[int, Any] | None = None  # (time_boot_ms, SET_ATTITUDE_TARGET)
        self._latency_s: deque[float] = deque(maxlen=65536)
        self._stream: AttitudeThrustSetpoint | None = None
        self._next_stream_s = 0.0
        self._next_hb_s = clock()
        self._timesync: dict[int, tuple[int, float]] = {}  # our ts1 [ns] -> (tc1 [ns], rx Unix s)
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(
            target=self._run, name=f"mavlink-rx-{cfg.listen_port}", daemon=True
        )
        self._thread.start()

    # ------------------------------------------------------------------ public API
    @property
    def info(self) -> VehicleInfo | None:
        """What ``connect`` learnt (None before)."""
        return self._info

    def connect(self, timeout_s: float = 10.0) -> VehicleInfo:
        """The handshake (mavlink_handshake.py), then the first LOCAL_POSITION_NED; raises
        LinkError naming the step that failed."""
        t0 = self._clock()
        info = run_handshake(self._session, self.cfg, self._clock, timeout_s)
        left = max(0.5, timeout_s - (self._clock() - t0))
        if not self._session.wait(lambda: self._pending is not None, left):
            raise LinkError(f"vehicle {info.sysid}: no LOCAL_POSITION_NED within {left:.1f} s")
        with self._cond:
            self._offset_enu_m = np.array(info.origin_offset_enu_m)
            self._info = info
            self._cond.notify_all()
        log.info("vehicle %d: %s, max thrust %.2f N", info.sysid, info.kind, info.max_thrust_n)
        ardupilot = info.kind is AutopilotKind.ARDUPILOT
        if ardupilot and info.hover_source == "MOT_THST_HOVER":
            self._hover = HoverLearner(info.sysid, info.hover_thrust_norm, self.cfg.g_m_s2)
        if ardupilot:  # its heading (kept by the mission): not streamed
            try:
                self.request_message_rate(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 10.0)
            except LinkError as exc:
                log.warning("vehicle %d: ATTITUDE_QUATERNION not streamed: %s", info.sysid, exc)
        return info

    def latest_state(self) -> OwnState | None:
        """The newest LOCAL_POSITION_NED not yet returned, in the world ENU frame; None when
        nothing new arrived (or before ``connect``). ``seq``: time_boot_ms // step_ms in
        lockstep, else the count of states received."""
        with self._cond:
            raw, info = self._pending, self._info
            if raw is None or info is None or self._world_pending:
                return None
            self._pending = None
            seq = raw.time_boot_ms // info.step_ms if info.step_ms else raw.n
            self._taken[seq] = (raw.time_boot_ms, raw.arrival_s)
            while len(self._taken) > _KEEP_TAKEN:
                del self._taken[next(iter(self._taken))]
            self._took_any = True
            offset = self._offset_enu_m
        own = OwnState(
            t_s=raw.time_boot_ms / 1000.0,
            pos_enu_m=offset + ned_to_enu(raw.pos_ned_m),
            vel_enu_m_s=ned_to_enu(raw.vel_ned_m_s),
            seq=seq,
        )
        if self._hover is not None:
            self._learn_hover(own)
        return own

    def _learn_hover(self, own: OwnState) -> None:
        """ArduPilot: fly with the hover thrust learned in flight (hover.py)."""
        with self._cond:
            sent, info = self._last_answer, self._info
        assert self._hover is not None and info is not None
        thrust = None if sent is None else float(sent[1].thrust)
        new = learned_info(self._hover, info, self.cfg, own, thrust, self.in_offboard() is True)
        if new is not None:
            with self._cond:
                self._info = new

    def set_world(self, world: LatLonAlt) -> None:
        """world = "from_vehicle": map the states into ``world`` from now on; LinkError when
        the vehicle's origin is farther than max_origin_distance_m from it."""
        info = self._require_info()
        if info.origin is None:
            raise LinkError(f"vehicle {info.sysid}: no origin to map into the world")
        offset = checked_offset(info.sysid, self.cfg, info.origin, world)
        with self._cond:
            self._offset_enu_m = np.array(offset)
            self._info = dataclasses.replace(info, origin_offset_enu_m=offset)
            self._world_pending = False

    def wait_state(self, timeout_s: float) -> OwnState | None:
        """Block until a new state arrives (event-driven agent loops), at most ``timeout_s``."""
        self._session.wait(lambda: self._pending is not None and self._info is not None, timeout_s)
        return self.latest_state()

    def send_setpoint(self, sp: AttitudeThrustSetpoint) -> None:
        """SET_ATTITUDE_TARGET (attitude + thrust) answering state ``sp.answers_seq``: its
        time_boot_ms is echoed (this releases the step in lockstep). Invalid setpoints (NaN,
        zero quaternion) are counted and not sent."""
        with self._cond:
            taken = self._taken.get(sp.answers_seq)
            t_ms = taken[0] if taken is not None else self._unanswering_ms()
        if taken is None:
            self._bump("setpoint_unknown_seq", f"answers_seq {sp.answers_seq} was never returned")
        msg = self._setpoint_msg(sp, t_ms)
        if msg is None or not self._send(msg):
            return
        now = self._clock()
        with self._cond:
            self._last_answer = (t_ms, msg)
            if taken is not None:
                self._latency_s.append(now - taken[1])
        self._bump("setpoints_sent", log_first=False)

    def start_offboard(self, hover: AttitudeThrustSetpoint, stream_for_s: float = 0.6) -> None:
        """Stream ``hover`` (20 Hz, answering no state) for ``stream_for_s`` and while switching
        to PX4 OFFBOARD (or ArduPilot GUIDED_NOGPS); confirmed by ACK and HEARTBEAT. The caller's
        own stream must follow at once (PX4 fails safe after COM_OF_LOSS_T without it)."""
        info = self._require_info()
        if info.kind is AutopilotKind.ARDUPILOT and info.hover_source == "MOT_THST_HOVER":
            info = relearn_hover(self._session, self.cfg, info)
            with self._cond:
                self._info = info
            if self._hover is not None:
                self._hover.param = info.hover_thrust_norm
        if self._setpoint_msg(hover, 0) is None:
            raise LinkError("start_offboard: the hover setpoint is invalid (NaN or zero q)")
        with self._streaming(hover):
            self._stop.wait(stream_for_s)
            self._session.enter_offboard(
                info.kind, self.cfg.ardupilot_guided_mode, self.cfg.mode_timeout_s
            )

    def arm(self, stream: AttitudeThrustSetpoint | None = None) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(1), confirmed by HEARTBEAT; already armed is fine.
        ``stream`` (e.g. the hover setpoint) is streamed meanwhile (PX4 OFFBOARD needs it)."""
        self._require_info()
        with self._streaming(stream):
            self._session.arm(self.cfg.mode_timeout_s, self.cfg.arm_not_ready_s)

    def takeoff(self, alt_m: float) -> None:
        """Climb ``alt_m`` above the vehicle's home with its own controller: ArduPilot switches
        to GUIDED first (its takeoff is refused in STABILIZE) and reads param7 above home; PX4
        reads param7 as AMSL: home's altitude (HOME_POSITION) + ``alt_m``. Returns once the
        command is accepted (the climb takes its time)."""
        info = self._require_info()
        if info.kind is AutopilotKind.ARDUPILOT:
            guided = self.cfg.ardupilot_takeoff_mode
            self._session.set_mode(guided, 0, ardupilot_mode_is(guided), f"GUIDED ({guided})",
                                   self.cfg.mode_timeout_s)  # fmt: skip
            param7 = alt_m
        else:
            param7 = self._home_amsl_m() + alt_m
        self._session.arm(self.cfg.mode_timeout_s, self.cfg.arm_not_ready_s)
        nan = float("nan")
        self._session.require(
            mavlink.MAV_CMD_NAV_TAKEOFF, [nan, 0.0, 0.0, nan, nan, nan, param7], "takeoff"
        )

    def _home_amsl_m(self) -> float:
        with self._cond:
            home = self._view.home
        if home is None:
            self._session.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            if not self._session.wait(lambda: self._view.home is not None, 2.0):
                raise LinkError("takeoff: no HOME_POSITION, so no height above home to climb to")
            with self._cond:
                home = self._view.home
        assert home is not None
        return float(home[0].alt_m)

    def sync_clock(self, timeout_s: float = 2.0, probes: int = 40) -> ClockSync:
        """The vehicle's boot clock against Unix time (adapters/mavlink/timesync.py)."""
        sysid = self._require_info().sysid
        return probe_clock(self._send, self._session, self._cond, self._timesync, self._stop,
                           sysid, timeout_s, probes)  # fmt: skip

    def hold(self) -> None:
        """Hand back: PX4 AUTO.LOITER (ArduPilot: ``ardupilot_hold_mode``), HEARTBEAT-confirmed."""
        kind = self._require_info().kind
        self._session.hold(kind, self.cfg.ardupilot_hold_mode, self.cfg.mode_timeout_s)

    def land(self) -> None:
        """Hand back: MAV_CMD_NAV_LAND (PX4 AUTO.LAND, ArduPilot LAND), HEARTBEAT-confirmed."""
        kind = self._require_info().kind
        self._session.land(kind, self.cfg.ardupilot_land_mode, self.cfg.mode_timeout_s)

    def request_message_rate(self, msg_id: int, rate_hz: float) -> str:
        """MAV_CMD_SET_MESSAGE_INTERVAL for ``msg_id`` at ``rate_hz``; the MAV_RESULT's name."""
        self._require_info()
        cmd = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        return result_name(self._session.command(cmd, [msg_id, 1e6 / rate_hz]))

    def notify(self, text: str) -> None:
        """STATUSTEXT (NOTICE) to the vehicle, which shows it to its GCS (docs/mavlink.md)."""
        self._send(statustext_message(text))

    def vehicle_alive(self) -> bool:
        """A vehicle HEARTBEAT arrived within ``heartbeat_timeout_s``."""
        with self._cond:
            last = self._view.last_heartbeat_s
        return last is not None and self._clock() - last < self.cfg.heartbeat_timeout_s

    def attitude_q_enu_flu(self) -> F64 | None:
        """The vehicle's attitude (ATTITUDE_QUATERNION) as q_enu_flu (w, x, y, z), if streamed."""
        with self._cond:
            q = self._view.q_ned_frd
        return None if q is None else q_enu_flu_from_q_ned_frd(q)

    def in_offboard(self) -> bool | None:
        """Whether the last HEARTBEAT shows the mode the agent flies in (PX4 OFFBOARD, ArduPilot
        GUIDED_NOGPS); None before the handshake or any heartbeat."""
        info = self._info
        with self._cond:
            seen = self._view.last_heartbeat_s is not None
            mode = self._view.custom_mode
        if info is None or not seen:
            return None
        if info.kind is AutopilotKind.PX4:
            return px4_mode_is(PX4_MAIN_OFFBOARD)(mode)
        return ardupilot_mode_is(self.cfg.ardupilot_guided_mode)(mode)

    def mode_name(self) -> str:
        """The last HEARTBEAT's mode, for messages."""
        with self._cond:
            return f"custom_mode 0x{self._view.custom_mode:08x}"

    def status(self) -> LinkStatus:
        with self._cond:
            v = self._view
            age = None if v.last_heartbeat_s is None else self._clock() - v.last_heartbeat_s
            return LinkStatus(self.vehicle_alive(), v.armed, v.base_mode, v.custom_mode, age)

    def counters(self) -> dict[str, int]:
        """Event counts by kind (bad input, drops, sends); a copy."""
        return self._counters.snapshot()

    def latency_stats(self) -> dict[str, float]:
        """LOCAL_POSITION_NED arrival -> answering SET_ATTITUDE_TARGET sent, over this link [ms]."""
        with self._cond:
            lat = np.array(self._latency_s) * 1e3
        if lat.size == 0:
            return {"n": 0.0}
        p50, p99 = np.percentile(lat, [50, 99])
        return {"n": float(lat.size), "p50_ms": p50, "p99_ms": p99, "max_ms": float(lat.max())}

    def close(self) -> None:
        """Stop the receive thread and close the socket (idempotent; sends nothing)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._udp.close()

    def __enter__(self) -> MavlinkVehicleLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals
    def _require_info(self) -> VehicleInfo:
        if self._info is None:
            raise LinkError("not connected: call connect() first")
        return self._info


if TYPE_CHECKING:  # mypy checks that the adapter satisfies the port

    def _satisfies_port(link: MavlinkVehicleLink) -> MissionLink:
        return link
