"""A scrolling braille plot of |f̂| and its x, y, z over the last seconds, like the paper's Fig. 4.

Each character cell holds a 2×4 braille dot matrix, so an 80-column, 7-row plot has 148×28 dots.
The threshold is a dotted line, interaction intervals are shaded (cell background), the newest
sample is at the right edge. Drawing is pure (`draw`), so it is deterministic for a given history.
"""

from __future__ import annotations

from rich.text import Text

from groundstation.tui.frame import History, Sample
from groundstation.tui.widgets.base import AXIS_COLOURS, DIM, INTERACTION_SHADE, NORM_COLOUR, THRESHOLD, FrameWidget
from groundstation.tui.widgets.forcebar import nice_above

BRAILLE = 0x2800
DOT = ((0x01, 0x02, 0x04, 0x40), (0x08, 0x10, 0x20, 0x80))  # DOT[column][row] within a cell
GUTTER = 6  # y-axis labels
# layers, lowest priority first: the colour of a cell is that of the highest layer with a dot in it
LAYERS = ("threshold", "z", "y", "x", "norm")
LAYER_COLOURS = {"threshold": THRESHOLD, "x": AXIS_COLOURS[0], "y": AXIS_COLOURS[1], "z": AXIS_COLOURS[2],
                 "norm": NORM_COLOUR}


def y_range(samples: list[Sample], threshold: float) -> float:
    peak = max((max(abs(s.f[0]), abs(s.f[1]), abs(s.f[2]), s.norm) for s in samples), default=0.0)
    return nice_above(max(peak * 1.05, 1.5 * threshold, 0.5))


def draw(samples: list[Sample], now: float, span_s: float, threshold: float, cols: int, rows: int) -> Text:
    """The plot as `rows` lines of `cols` cells (gutter included)."""
    cols, rows = max(cols, GUTTER + 4), max(rows, 2)
    pw, ph = 2 * (cols - GUTTER), 4 * rows
    ymax = y_range(samples, threshold)
    t0 = now - span_s
    bits = {name: [[0] * (cols - GUTTER) for _ in range(rows)] for name in LAYERS}
    shade = [False] * (cols - GUTTER)

    def px(t: float) -> int:
        return int(round((t - t0) / span_s * (pw - 1)))

    def py(v: float) -> int:
        return int(round((ymax - v) / (2 * ymax) * (ph - 1)))

    def dot(layer: str, x: int, y: int) -> None:
        if 0 <= x < pw and 0 <= y < ph:
            bits[layer][y // 4][x // 2] |= DOT[x % 2][y % 4]

    def line(layer: str, x0: int, y0: int, x1: int, y1: int) -> None:
        steps = max(abs(x1 - x0), abs(y1 - y0), 1)
        for i in range(steps + 1):
            dot(layer, x0 + round((x1 - x0) * i / steps), y0 + round((y1 - y0) * i / steps))

    yt = py(threshold)
    for x in range(0, pw, 3):
        dot("threshold", x, yt)
    visible = [s for s in samples if t0 - 0.5 <= s.t <= now + 1e-9]
    for a, b in zip(visible, visible[1:] + visible[-1:]):  # shade from each interacting sample to the next
        if a.interacting:
            for c in range(max(px(a.t), 0) // 2, min(px(b.t), pw - 1) // 2 + 1):
                shade[c] = True
    prev: dict[str, tuple[int, int]] = {}
    for s in visible:
        x = px(s.t)
        for name, v in (("x", s.f[0]), ("y", s.f[1]), ("z", s.f[2]), ("norm", s.norm)):
            y = py(max(-ymax, min(ymax, v)))
            if name in prev and x - prev[name][0] <= 4:  # join samples closer than 2 cells
                line(name, *prev[name], x, y)
            else:
                dot(name, x, y)
            prev[name] = (x, y)

    labels = {0: f"{ymax:+.1f}", rows // 2: "0", rows - 1: f"{-ymax:+.1f}"}
    trow = yt // 4
    if trow not in labels and 0 <= trow < rows:
        labels[trow] = f"{threshold:.2f}"
    out = Text(no_wrap=True, overflow="crop")
    for r in range(rows):
        label = labels.get(r, "")
        out.append(f"{label:>{GUTTER - 1}}" + ("┤" if label else "│"),
                   style=THRESHOLD if r == trow and label == f"{threshold:.2f}" else DIM)
        for c in range(cols - GUTTER):
            mask, colour = 0, DIM
            for name in LAYERS:
                b = bits[name][r][c]
                if b:
                    mask |= b
                    colour = LAYER_COLOURS[name]
            bg = f" on {INTERACTION_SHADE}" if shade[c] else ""
            ch = chr(BRAILLE + mask) if mask else " "
            out.append(ch, style=f"{colour}{bg}")
        if r < rows - 1:
            out.append("\n")
    return out


def legend(span_s: float) -> str:
    x, y, z = AXIS_COLOURS
    return (f"f̂ [N], last {span_s:g} s  [{NORM_COLOUR}]━ |f̂|[/] [{x}]━ x[/] [{y}]━ y[/] [{z}]━ z[/] "
            f"[{THRESHOLD}]┄ threshold[/] [on {INTERACTION_SHADE}] interaction [/]")


class ForcePlot(FrameWidget):
    DEFAULT_CSS = f"""
    ForcePlot {{ height: 2fr; min-height: 6; border-top: solid {DIM}; border-title-align: left; }}
    """

    def __init__(self, history: History | None = None, **kw):
        super().__init__(**kw)
        self.history = history or History()
        self.border_title = legend(self.history.span_s)

    def render(self) -> Text:
        return draw(list(self.history.samples), self.frame.t, self.history.span_s, self.frame.threshold,
                    self.size.width, self.size.height)
