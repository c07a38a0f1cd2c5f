"""The control mode, large and coloured; it also carries the kill confirmation and quit prompts."""

from __future__ import annotations

from rich.text import Text

from groundstation.tui.widgets.base import MODE_COLOURS, FrameWidget

LABELS = {"idle": "IDLE", "takeoff": "TAKE-OFF", "calibrating": "CALIBRATING", "position": "POSITION",
          "interaction": "INTERACTION", "landing": "LANDING", "landed": "LANDED", "failsafe": "FAILSAFE"}


class ModeBanner(FrameWidget):
    DEFAULT_CSS = """
    ModeBanner { width: 24; height: 3; }
    """

    def __init__(self, **kw):
        super().__init__(**kw)
        self.prompt: str | None = None  # e.g. "KILL? press y", shown instead of the sub-line
        self.show_vehicle = False  # a fleet: the first line names the vehicle shown

    def set_prompt(self, prompt: str | None) -> None:
        self.prompt = prompt
        self.invalidate()

    def draw(self) -> Text:
        f = self.frame
        width = max(self.size.width, 1)
        if not f.connected and f.mode == "idle":
            bg, fg, label = "#303030", "#bbbbbb", "NO VEHICLE"
        else:
            bg, fg = MODE_COLOURS.get(f.mode, ("#4a4a4a", "#ffffff"))
            label = LABELS.get(f.mode, f.mode.upper())
        sub = "admittance on" if f.admittance_enabled else "admittance OFF"
        if self.prompt:
            bg, fg, sub = "#c0001a", "#ffffff", self.prompt
        text = Text(justify="center", style=f"{fg} on {bg}")
        top = f"v{f.sysid} {f.body}".strip() if self.show_vehicle else ""
        text.append(top.center(width)[:width] + "\n", style=f"bold {fg} on {bg}" if top else None)
        text.append(label.center(width)[:width] + "\n", style=f"bold {fg} on {bg}")
        text.append(sub.center(width)[:width], style=f"{'bold ' if self.prompt else ''}{fg} on {bg}")
        return text
