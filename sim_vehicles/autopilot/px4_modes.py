"""Flight-mode encoding in HEARTBEAT.custom_mode and MAV_CMD_DO_SET_MODE.

PX4: custom_mode = main_mode << 16 | sub_mode << 24 (``px4_custom_mode``). ArduCopter (vehicles
run with ``--autopilot ardupilot``): custom_mode is the mode number (GUIDED_NOGPS 20, ...).
Pure, standard library.
"""

from __future__ import annotations

import enum


class MainMode(enum.IntEnum):
    """PX4 main modes (``PX4_CUSTOM_MAIN_MODE_*``)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class AutoSubMode(enum.IntEnum):
    """PX4 AUTO sub modes (``PX4_CUSTOM_SUB_MODE_AUTO_*``)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class FlightMode(enum.Enum):
    """The modes this simulated autopilot flies."""

    HOLD = "HOLD"  # AUTO.LOITER
    POSCTL = "POSCTL"  # flown as a position hold (no sticks in SITL)
    TAKEOFF = "TAKEOFF"  # AUTO.TAKEOFF
    LAND = "LAND"  # AUTO.LAND
    OFFBOARD = "OFFBOARD"


_ENCODING: dict[FlightMode, tuple[int, int]] = {
    FlightMode.HOLD: (MainMode.AUTO, AutoSubMode.LOITER),
    FlightMode.POSCTL: (MainMode.POSCTL, 0),
    FlightMode.TAKEOFF: (MainMode.AUTO, AutoSubMode.TAKEOFF),
    FlightMode.LAND: (MainMode.AUTO, AutoSubMode.LAND),
    FlightMode.OFFBOARD: (MainMode.OFFBOARD, 0),
}


def encode_custom_mode(mode: FlightMode) -> int:
    """HEARTBEAT.custom_mode of ``mode``."""
    main, sub = _ENCODING[mode]
    return (main << 16) | (sub << 24)


def decode_custom_mode(main_mode: int, sub_mode: int) -> FlightMode | None:
    """FlightMode for PX4 (main, sub) numbers, or None if this vehicle does not fly that mode.

    A sub mode of 0 with main AUTO means AUTO.LOITER (PX4 treats a bare AUTO as loiter);
    sub modes are ignored for main modes that have none.
    """
    if main_mode == MainMode.AUTO and sub_mode == 0:
        sub_mode = AutoSubMode.LOITER
    for mode, (main, sub) in _ENCODING.items():
        if main == main_mode and (sub == sub_mode or main != MainMode.AUTO):
            return mode
    return None


def split_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) of a 32-bit custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


# ArduCopter mode numbers (copter ``Mode::Number``) of the modes this vehicle flies.
ARDUCOPTER_GUIDED = 4
ARDUCOPTER_LOITER = 5
ARDUCOPTER_LAND = 9
ARDUCOPTER_POSHOLD = 16
ARDUCOPTER_BRAKE = 17  # holds position with no pilot input (the agent's ArduPilot hand-back)
ARDUCOPTER_GUIDED_NOGPS = 20
_ARDUCOPTER_ENCODING: dict[FlightMode, int] = {
    FlightMode.HOLD: ARDUCOPTER_LOITER,
    FlightMode.POSCTL: ARDUCOPTER_POSHOLD,
    FlightMode.TAKEOFF: ARDUCOPTER_GUIDED,  # ArduCopter takes off in GUIDED
    FlightMode.LAND: ARDUCOPTER_LAND,
    FlightMode.OFFBOARD: ARDUCOPTER_GUIDED_NOGPS,
}
_ARDUCOPTER_DECODING: dict[int, FlightMode] = {
    ARDUCOPTER_GUIDED_NOGPS: FlightMode.OFFBOARD,
    ARDUCOPTER_GUIDED: FlightMode.OFFBOARD,  # SET_ATTITUDE_TARGET is accepted in both
    ARDUCOPTER_LOITER: FlightMode.HOLD,
    ARDUCOPTER_BRAKE: FlightMode.HOLD,  # both flown as the same hold, reported as asked
    ARDUCOPTER_POSHOLD: FlightMode.POSCTL,
    ARDUCOPTER_LAND: FlightMode.LAND,
}


def encode_arducopter_mode(mode: FlightMode, hold_number: int = ARDUCOPTER_LOITER) -> int:
    """HEARTBEAT.custom_mode of ``mode`` for a vehicle reporting MAV_AUTOPILOT_ARDUPILOTMEGA
    (``hold_number``: the hold mode last asked for, LOITER or BRAKE)."""
    return hold_number if mode is FlightMode.HOLD else _ARDUCOPTER_ENCODING[mode]


def decode_arducopter_mode(number: int) -> FlightMode | None:
    """FlightMode for an ArduCopter mode number, or None if this vehicle does not fly it."""
    return _ARDUCOPTER_DECODING.get(number)


def encode_mode(mode: FlightMode, ardupilot: bool, hold_number: int = ARDUCOPTER_LOITER) -> int:
    """HEARTBEAT.custom_mode of ``mode``: ArduCopter's numbers (``hold_number``: the hold asked
    for, LOITER or BRAKE) or PX4's main/sub mode."""
    return encode_arducopter_mode(mode, hold_number) if ardupilot else encode_custom_mode(mode)
