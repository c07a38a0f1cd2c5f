"""PX4's custom modes as they appear in HEARTBEAT.custom_mode (px4_custom_mode.h)."""

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_AUTO_READY, SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER, SUB_AUTO_MISSION, SUB_AUTO_RTL, SUB_AUTO_LAND = 1, 2, 3, 4, 5, 6

_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}

KILL_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in flight


def custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def mode_name(custom: int) -> str:
    """'OFFBOARD', 'AUTO.LAND', ... for a PX4 custom_mode value."""
    main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
    name = _MAIN.get(main, f"MODE{main}")
    if main == MAIN_AUTO:
        return f"{name}.{_AUTO_SUB.get(sub, sub)}"
    return name


OFFBOARD = custom_mode(MAIN_OFFBOARD)
AUTO_LOITER = custom_mode(MAIN_AUTO, SUB_AUTO_LOITER)
AUTO_LAND = custom_mode(MAIN_AUTO, SUB_AUTO_LAND)
