"""What every frame-driven widget shares: it keeps the last `Frame` and redraws from it alone."""

from __future__ import annotations

from textual.widget import Widget

from groundstation.tui.frame import Frame

# (background, foreground) of each ground-station mode; the plot's shading uses INTERACTION_SHADE
MODE_COLOURS = {
    "idle": ("#4a4a4a", "#ffffff"),
    "takeoff": ("#1d64b0", "#ffffff"),
    "calibrating": ("#107a88", "#ffffff"),
    "position": ("#1d8a3a", "#ffffff"),
    "interaction": ("#e07800", "#000000"),
    "landing": ("#c8a000", "#000000"),
    "landed": ("#4a4a4a", "#ffffff"),
    "failsafe": ("#c0001a", "#ffffff"),
}
INTERACTION_SHADE = "#4a2a00"
ABOVE = "#ff9d2e"  # |f̂| over the threshold
BELOW = "#3fbf5f"
THRESHOLD = "#ffe14d"
AXIS_COLOURS = ("#ff5f5f", "#5fd75f", "#5fafff")  # x, y, z
NORM_COLOUR = "#ffffff"
DIM = "#8a8a8a"
WARN = "#ff5f5f"


class FrameWidget(Widget):
    def __init__(self, *, id: str | None = None, classes: str | None = None):
        super().__init__(id=id, classes=classes)
        self.frame = Frame()

    def show(self, frame: Frame) -> None:
        self.frame = frame
        self.refresh()


def vec(v, fmt: str = "{:+7.3f}") -> str:
    return " ".join(fmt.format(x) for x in v)
