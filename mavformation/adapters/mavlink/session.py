"""The request/answer exchanges of the agent's MAVLink link with its vehicle.

What the link knows of the vehicle (``VehicleView``) and the wire helpers: ``mavlink_view.py``.
``Session`` runs commands
(COMMAND_LONG, retried, COMMAND_ACK checked), parameter reads/writes (PX4 bytewise or ArduPilot
C-cast integer encoding) and mode changes confirmed by HEARTBEAT, all waiting on the link's
Condition. The connection handshake built from these lives in ``mavlink_handshake.py``.
"""

from __future__ import annotations

import enum
import functools
import logging
import math
import threading
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavformation.adapters.mavlink.view import (
    MSG_HEARTBEAT,
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_SUB_LAND,
    PX4_SUB_LOITER,
    VehicleView,
    ardupilot_mode_is,
    command_name,
    decode_param,
    encode_param,
    px4_mode_is,
    result_name,
)
from mavformation.agent.ports import VehicleLinkError

log = logging.getLogger(__name__)


class LinkError(VehicleLinkError):
    """The vehicle could not be reached, or refused a step; the message says which and why."""


class AutopilotKind(enum.Enum):
    """Which offboard dialect the link speaks."""

    PX4 = "px4"  # OFFBOARD, MPC_THR_HOVER, thrust normalised (linear)
    ARDUPILOT = "ardupilot"  # GUIDED_NOGPS, MOT_THST_HOVER, GUID_OPTIONS bit 3 (real thrust)


class Session:
    """Commands, parameters and mode changes over a link (caller's thread; blocking, bounded)."""

    def __init__(
        self,
        send: Callable[[Any], bool],
        cond: threading.Condition,
        view: VehicleView,
        clock: Callable[[], float],
        command_timeout_s: float,
        command_retries: int,
    ) -> None:
        self._send = send
        self._cond = cond
        self.lock = cond  # hold it to read ``view`` consistently
        self.view = view
        self._clock = clock
        self._command_timeout_s = command_timeout_s
        self._command_retries = command_retries
        self._command_lock = threading.Lock()
        self.bytewise = True  # integer parameter encoding; set by the handshake

    def wait(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        """Wait (Condition held while testing) until ``pred()`` or the timeout; its last value."""
        with self._cond:
            return self._cond.wait_for(pred, max(0.0, timeout_s))

    def _acks_of(self, command: int) -> int:
        return self.view.acks.get(command, (0, 0))[1]

    def _acked_since(self, command: int, n: int) -> bool:
        return self._acks_of(command) > n

    def _target(self) -> tuple[int, int]:
        if self.view.sysid is None:
            raise LinkError("no vehicle heard yet: call connect() first")
        return self.view.sysid, self.view.compid

    # ------------------------------------------------------------------ commands
    def command(self, command: int, params: Sequence[float], timeout_s: float | None = None) -> int:
        """COMMAND_LONG (retried with rising ``confirmation``) -> the COMMAND_ACK result.

        IN_PROGRESS extends the wait. Raises LinkError when no ACK arrives."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        timeout = self._command_timeout_s if timeout_s is None else timeout_s
        sysid, compid = self._target()
        with self._command_lock:
            for attempt in range(self._command_retries + 1):
                with self._cond:
                    seen = self._acks_of(command)
                self._send(
                    mavlink.MAVLink_command_long_message(sysid, compid, command, attempt, *p)
                )
                deadline = self._clock() + timeout
                while True:
                    acked = functools.partial(self._acked_since, command, seen)
                    if not self.wait(acked, deadline - self._clock()):
                        break
                    with self._cond:
                        result, seen = self.view.acks[command]
                    if result != mavlink.MAV_RESULT_IN_PROGRESS:
                        return result
                    deadline = self._clock() + timeout  # IN_PROGRESS: the vehicle is working
        raise LinkError(
            f"{command_name(command)}: no COMMAND_ACK from vehicle {sysid} after "
            f"{self._command_retries + 1} tries of {timeout:g} s"
        )

    def require(self, command: int, params: Sequence[float], what: str) -> None:
        """:meth:`command`, raising LinkError unless ACCEPTED."""
        result = self.command(command, params)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise LinkError(f"{what} refused: {result_name(result)}{self.view.last_words()}")

    def request_message(self, msg_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE without waiting for its ACK (the message is the answer)."""
        sysid, compid = self._target()
        self._send(
            mavlink.MAVLink_command_long_message(
                sysid, compid, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0
            )
        )

    # ------------------------------------------------------------------ parameters
    def read_params(
        self, required: Iterable[str], optional: Iterable[str], timeout_s: float, optional_s: float
    ) -> dict[str, float]:
        """Fresh values of the named parameters (PARAM_REQUEST_READ, re-asked every 0.5 s).

        Waits up to ``timeout_s`` for the required ones and ``optional_s`` for the others (a
        vehicle that lacks a parameter stays silent); raises LinkError if a required one is
        missing. Returns the decoded values of those that answered."""
        req, opt = list(required), list(optional)
        names = req + opt
        sysid, compid = self._target()
        with self._cond:
            for n in names:
                self.view.params.pop(n, None)
        t0 = self._clock()
        while True:
            with self._cond:
                missing = [n for n in names if n not in self.view.params]
            now = self._clock()
            missing_req = [n for n in missing if n in req]
            if not missing_req and (not missing or now - t0 >= optional_s):
                break
            if missing_req and now - t0 >= timeout_s:
                raise LinkError(
                    f"vehicle {sysid} did not report parameter(s) {', '.join(missing_req)} "
                    f"within {timeout_s:g} s"
                )
            for n in missing:
                self._send(
                    mavlink.MAVLink_param_request_read_message(sysid, compid, n.encode(), -1)
                )
            self.wait(lambda: all(n in self.view.params for n in names), 0.5)
        with self._cond:
            return {
                n: decode_param(*self.view.params[n], self.bytewise)
                for n in names
                if n in self.view.params
            }

    def param_type(self, name: str) -> int:
        with self._cond:
            return self.view.params[name][1] if name in self.view.params else 9

    def set_param(self, name: str, value: float, timeout_s: float) -> float:
        """PARAM_SET and wait for the echo; raises LinkError if the vehicle kept another value."""
        sysid, compid = self._target()
        ptype = self.param_type(name)
        wire = encode_param(value, ptype, self.bytewise)
        with self._cond:
            self.view.params.pop(name, None)
        deadline = self._clock() + timeout_s
        while self._clock() < deadline:
            self._send(mavlink.MAVLink_param_set_message(sysid, compid, name.encode(), wire, ptype))
            if self.wait(lambda: name in self.view.params, min(0.5, deadline - self._clock())):
                break
        with self._cond:
            echo = self.view.params.get(name)
        if echo is None:
            raise LinkError(f"PARAM_SET {name} = {value:g}: no PARAM_VALUE within {timeout_s:g} s")
        got = decode_param(*echo, self.bytewise)
        if not math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-6):
            raise LinkError(
                f"PARAM_SET {name} = {value:g} refused: vehicle kept {got:g}"
                f"{self.view.last_words()}"
            )
        log.info("vehicle %d: %s set to %g", sysid, name, got)
        return got

    # ------------------------------------------------------------------ modes
    def set_mode(
        self,
        custom_main: int,
        custom_sub: int,
        is_mode: Callable[[int], bool],
        what: str,
        timeout_s: float,
    ) -> None:
        """MAV_CMD_DO_SET_MODE (custom mode), ACCEPTED, then a HEARTBEAT in that mode."""
        flags = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        self.require(mavlink.MAV_CMD_DO_SET_MODE, [flags, custom_main, custom_sub], what)
        self.wait_mode(is_mode, what, timeout_s)

    def wait_mode(self, is_mode: Callable[[int], bool], what: str, timeout_s: float) -> None:
        """Wait for a HEARTBEAT whose custom_mode satisfies ``is_mode`` (asks for one at once)."""
        self.request_message(MSG_HEARTBEAT)
        if not self.wait(lambda: is_mode(self.view.custom_mode), timeout_s):
            raise LinkError(
                f"{what}: accepted but the HEARTBEAT still shows custom_mode "
                f"0x{self.view.custom_mode:08x} after {timeout_s:g} s{self.view.last_words()}"
            )

    # ------------------------------------------------------------------ procedures
    def enter_offboard(self, kind: AutopilotKind, guided_mode: int, timeout_s: float) -> None:
        """PX4 OFFBOARD (custom main mode 6) or ArduPilot ``guided_mode`` (GUIDED_NOGPS 20)."""
        if kind is AutopilotKind.PX4:
            is_offboard = px4_mode_is(PX4_MAIN_OFFBOARD)
            self.set_mode(PX4_MAIN_OFFBOARD, 0, is_offboard, "OFFBOARD", timeout_s)
        else:
            is_guided = ardupilot_mode_is(guided_mode)
            self.set_mode(guided_mode, 0, is_guided, f"GUIDED_NOGPS ({guided_mode})", timeout_s)

    def arm(self, timeout_s: float, not_ready_s: float = 0.0) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(1) until the HEARTBEAT shows armed (already armed: ok).

        A vehicle whose preflight checks do not pass yet (TEMPORARILY_REJECTED: PX4 "no heading
        reference" while its EKF settles after boot) is asked again every second for up to
        ``not_ready_s``; any other refusal ends at once."""
        with self._cond:
            if self.view.armed:
                return
        t_end = self._clock() + not_ready_s
        while True:
            result = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
            if result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED or self._clock() >= t_end:
                break
            log.info("vehicle %s not ready to arm yet%s: asking again", self.view.sysid,
                     self.view.last_words())  # fmt: skip
            if self.wait(lambda: self.view.armed, 1.0):
                return
        self.request_message(MSG_HEARTBEAT)
        if not self.wait(lambda: self.view.armed, timeout_s):
            raise LinkError(
                f"arming: {result_name(result)} and the HEARTBEAT does not show armed"
                f"{self.view.last_words()}"
            )

    def hold(self, kind: AutopilotKind, hold_mode: int, timeout_s: float) -> None:
        """PX4 AUTO.LOITER (4/3) or ArduPilot ``hold_mode`` (LOITER 5)."""
        if kind is AutopilotKind.PX4:
            pred = px4_mode_is(PX4_MAIN_AUTO, PX4_SUB_LOITER)
            self.set_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER, pred, "HOLD (AUTO.LOITER)", timeout_s)
        else:
            self.set_mode(
                hold_mode, 0, ardupilot_mode_is(hold_mode), f"mode {hold_mode}", timeout_s
            )

    def land(self, kind: AutopilotKind, land_mode: int, timeout_s: float) -> None:
        """MAV_CMD_NAV_LAND here, until the HEARTBEAT shows AUTO.LAND (ArduPilot: ``land_mode``)."""
        nan = math.nan
        self.require(mavlink.MAV_CMD_NAV_LAND, [0, 0, 0, nan, nan, nan, nan], "LAND")
        if kind is AutopilotKind.PX4:
            self.wait_mode(px4_mode_is(PX4_MAIN_AUTO, PX4_SUB_LAND), "LAND", timeout_s)
        else:
            self.wait_mode(ardupilot_mode_is(land_mode), "LAND", timeout_s)
