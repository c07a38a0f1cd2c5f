"""What every frame-driven widget shares: it keeps the last `Frame` and redraws from it alone."""

from __future__ import annotations

from rich.text import Text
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
    """Subclasses draw in `draw()` from `self.frame`; a new frame that draws the same text costs no
    repaint (most of a refresh's CPU time is Textual compositing, and it shares the GIL with the
    control loop)."""

    def __init__(self, *, id: str | None = None, classes: str | None = None):
        super().__init__(id=id, classes=classes)
        self.frame = Frame()
        self._drawn: Text | None = None
        self._drawn_size = None

    def draw(self) -> Text:
        raise NotImplementedError

    def show(self, frame: Frame) -> None:
        self.frame = frame
        if self._drawn is None or self._drawn_size != self.size:
            self.invalidate()
            return
        new = self.draw()
        if new != self._drawn:
            self._drawn = new
            self.refresh()

    def invalidate(self) -> None:
        self._drawn = None
        self.refresh()

    def render(self) -> Text:
        if self._drawn is None or self._drawn_size != self.size:
            self._drawn, self._drawn_size = self.draw(), self.size
        return self._drawn


def vec(v, fmt: str = "{:+7.3f}") -> str:
    return " ".join(fmt.format(x) for x in v)


class Runs:
    """Builds a Rich `Text` cell by cell, merging neighbours of the same style into one span
    (a span per cell costs Textual a style conversion per cell on every refresh)."""

    def __init__(self, text: Text | None = None):
        self.text = text if text is not None else Text(no_wrap=True, overflow="crop")
        self._chars: list[str] = []
        self._style = ""

    def add(self, chars: str, style: str = "") -> None:
        if style != self._style and self._chars:
            self.text.append("".join(self._chars), style=self._style or None)
            self._chars = []
        self._style = style
        self._chars.append(chars)

    def done(self) -> Text:
        if self._chars:
            self.text.append("".join(self._chars), style=self._style or None)
            self._chars = []
        return self.text
