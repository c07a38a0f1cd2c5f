"""What the vehicle reports (PX4 flight mode, armed, landed state) and the health of the link and mocap."""

from __future__ import annotations

from rich.text import Text

from groundstation.tui.widgets.base import DIM, WARN, FrameWidget

HEARTBEAT_LATE_S = 1.5
POSE_LATE_S = 0.05


class VehiclePanel(FrameWidget):
    DEFAULT_CSS = """
    VehiclePanel { height: 3; width: 1fr; padding: 0 1; }
    """

    def draw(self) -> Text:
        f = self.frame
        t = Text(no_wrap=True, overflow="ellipsis")
        t.append("PX4 ", style=DIM)
        t.append(f"{f.flight_mode:<10}", style="bold")
        t.append(" ARMED " if f.armed else " disarmed ", style="bold #ffffff on #b00020" if f.armed else DIM)
        t.append(f" {f.landed_state.replace('_', ' ')}", style=DIM)
        t.append("\nlink ", style=DIM)
        if f.heartbeat_age_s is None:
            t.append("no heartbeat", style=f"bold {WARN}")
        else:
            t.append(f"hb {f.heartbeat_age_s:4.1f}s", style=f"bold {WARN}" if f.heartbeat_age_s > HEARTBEAT_LATE_S else "")
        t.append(f"  sp {f.setpoint_rate_hz:3.0f}Hz")
        if f.packet_loss_percent is not None:
            t.append(f"  loss {f.packet_loss_percent:4.1f}%", style=WARN if f.packet_loss_percent > 1.0 else "")
        t.append(f"  bad {f.bad_packets}", style=WARN if f.bad_packets else "")
        t.append("\nmocap ", style=DIM)
        t.append(f"{f.mocap_rate_hz:3.0f}Hz", style=WARN if f.mocap_rate_hz < 50 else "")
        age = "  age   -  " if f.pose_age_s == float("inf") or f.pose_age_s > 99 else f"  age {1e3 * f.pose_age_s:4.0f}ms"
        t.append(age, style=WARN if f.pose_age_s > POSE_LATE_S else "")
        t.append(f"  drop {f.mocap_dropped}  bad {f.mocap_bad}", style=WARN if f.mocap_bad else "")
        return t
