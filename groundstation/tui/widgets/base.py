"""What every frame-driven widget shares: it keeps the last `Frame` and redraws from it alone."""

from __future__ import annotations

from functools import lru_cache

from rich.segment import Segment
from rich.style import Style
from rich.text import Text
from textual.strip import Strip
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
    """Subclasses draw a Rich `Text` in `draw()` from `self.frame`. It is turned into strips here
    (Textual's line API: no Text → Content → Strip conversion per refresh, which is most of a
    refresh's CPU time) and repainted only when it changed. The UI thread shares the GIL with the
    control loop, so every millisecond saved here is one the loop does not wait."""

    def __init__(self, *, id: str | None = None, classes: str | None = None):
        super().__init__(id=id, classes=classes)
        self.frame = Frame()
        self._drawn: Text | None = None
        self._strips: list[Strip] = []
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
            self._set(new)
            self.refresh()

    def invalidate(self) -> None:
        self._drawn = None
        self.refresh()

    def _set(self, text: Text) -> None:
        self._drawn, self._drawn_size = text, self.size
        self._strips = text_to_strips(text, self.size.width)

    def render_line(self, y: int) -> Strip:
        if self._drawn is None or self._drawn_size != self.size:
            self._set(self.draw())
        if y < len(self._strips):
            return self._strips[y]
        return Strip.blank(self.size.width, self.rich_style)


@lru_cache(maxsize=512)
def _style(spec: str) -> Style:
    return Style.parse(spec) if spec else Style.null()


def text_to_strips(text: Text, width: int) -> list[Strip]:
    """Lines of strips for a Text made of plain runs and non-overlapping spans (what `Runs` and
    `Text.append` make), cropped or padded to `width` cells."""
    base = str(text.style) if text.style else ""
    plain = text.plain
    cuts: list[tuple[int, int, str]] = []
    pos = 0
    for span in sorted(text.spans, key=lambda s: s.start):
        if span.start > pos:
            cuts.append((pos, span.start, base))
        start = max(span.start, pos)
        if span.end > start:
            cuts.append((start, span.end, f"{base} {span.style}".strip()))
            pos = span.end
    if pos < len(plain):
        cuts.append((pos, len(plain), base))
    lines: list[list[Segment]] = [[]]
    for start, end, spec in cuts:
        style = _style(spec)
        parts = plain[start:end].split("\n")
        for i, part in enumerate(parts):
            if i:
                lines.append([])
            if part:
                lines[-1].append(Segment(part, style))
    return [Strip(segs).crop_extend(0, width, None) for segs in lines]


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
