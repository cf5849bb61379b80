"""Flight modes as PX4 and ArduCopter encode them in HEARTBEAT.custom_mode.

fmulink's vehicle has six modes: manual, offboard (PX4 OFFBOARD, ArduCopter GUIDED), takeoff,
hold, land and rtl. PX4 packs ``(main << 16) | (sub << 24)`` (main 4 = AUTO with sub-modes TAKEOFF 2,
LOITER 3, RTL 5, LAND 6); ArduCopter sends its mode number (GUIDED 4, LOITER 5, RTL 6, LAND 9, BRAKE 17).
"""

from __future__ import annotations

from pymavlink import mavutil

PX4_MAIN = {"manual": 1, "altctl": 2, "posctl": 3, "auto": 4, "acro": 5, "offboard": 6, "stabilized": 7}
PX4_AUTO_SUB = {"ready": 1, "takeoff": 2, "loiter": 3, "mission": 4, "rtl": 5, "land": 6}

# fmulink's vehicle modes (manual, offboard, takeoff, hold, land, rtl), and what each flavour calls them
_PX4_CODE = {"manual": (1, 0), "offboard": (6, 0), "takeoff": (4, 2), "hold": (4, 3), "land": (4, 6), "rtl": (4, 5)}
_COPTER_CODE = {"manual": 0, "offboard": 4, "takeoff": 4, "hold": 5, "land": 9, "rtl": 6}


def autopilot_name(heartbeat) -> str:
    """The mode's name as the autopilot itself calls it (ArduCopter LOITER, PX4 OFFBOARD, ...): pymavlink's
    reading of HEARTBEAT.custom_mode for the heartbeat's autopilot and vehicle type."""
    return mavutil.mode_string_v10(heartbeat)


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def decode_mode(flavour: str, custom_mode: int) -> str | None:
    """fmulink's mode name for an autopilot custom_mode (None if it has none)."""
    if flavour == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        for name, code in _PX4_CODE.items():
            if code == (main, sub) or (code[1] == 0 and code[0] == main):
                return name
        if main == PX4_MAIN["auto"] and sub == PX4_AUTO_SUB["loiter"]:
            return "hold"
        return None
    return {0: "manual", 4: "offboard", 5: "hold", 17: "hold", 9: "land", 6: "rtl"}.get(custom_mode)


def encode_mode(flavour: str, mode: str) -> int:
    if flavour == "px4":
        return px4_custom_mode(*_PX4_CODE[mode])
    return _COPTER_CODE[mode]
