"""A scrolling braille plot of |f̂| and its x, y, z over the last seconds, like the paper's Fig. 4.

Each character cell holds a 2×4 braille dot matrix, so an 80-column, 7-row plot has 148×28 dots.
The threshold is a dotted line, interaction intervals are shaded (cell background), the newest
sample is at the right edge. Drawing is pure (`draw_plot`), so it is deterministic for a given history.
"""

from __future__ import annotations

import numpy as np
from rich.text import Text

from groundstation.tui.frame import History, Sample
from groundstation.tui.widgets.base import (AXIS_COLOURS, DIM, INTERACTION_SHADE, NORM_COLOUR, THRESHOLD,
                                            FrameWidget, Runs)
from groundstation.tui.widgets.forcebar import nice_above

BRAILLE = 0x2800
DOT = ((0x01, 0x02, 0x04, 0x40), (0x08, 0x10, 0x20, 0x80))  # DOT[column][row] within a cell
GUTTER = 6  # y-axis labels
# layers, lowest priority first: the colour of a cell is that of the highest layer with a dot in it
LAYERS = ("threshold", "z", "y", "x", "norm")
LAYER_COLOURS = {"threshold": THRESHOLD, "x": AXIS_COLOURS[0], "y": AXIS_COLOURS[1], "z": AXIS_COLOURS[2],
                 "norm": NORM_COLOUR}
JOIN_PX = 4  # samples closer than this (dots) are joined by a line


def y_range(samples: list[Sample], threshold: float) -> float:
    peak = max((max(abs(s.f[0]), abs(s.f[1]), abs(s.f[2]), s.norm) for s in samples), default=0.0)
    return nice_above(max(peak * 1.05, 1.5 * threshold, 0.5))


def _image(x: np.ndarray, y: np.ndarray, join: np.ndarray, pw: int, ph: int) -> np.ndarray:
    """A (ph, pw) dot image: each sample a vertical run at its column from the previous sample's y
    (when joined) to its own, so a trace is connected without gaps."""
    y0 = np.where(join, np.roll(y, 1), y)
    lo, hi = np.minimum(y0, y), np.maximum(y0, y)
    keep = (x >= 0) & (x < pw)
    x, lo, hi = x[keep], np.clip(lo[keep], 0, ph - 1), np.clip(hi[keep], 0, ph - 1)
    acc = np.zeros((ph + 1, pw), np.int32)
    np.add.at(acc, (lo, x), 1)
    np.add.at(acc, (hi + 1, x), -1)
    return np.cumsum(acc, axis=0)[:ph] > 0


_WEIGHTS = np.array([[DOT[c][r] for c in range(2)] for r in range(4)])  # (4 rows, 2 columns)


def _braille_bits(img: np.ndarray, rows: int, cw: int) -> np.ndarray:
    """(rows, cw) braille bit masks of a (4·rows, 2·cw) dot image."""
    return (img.reshape(rows, 4, cw, 2) * _WEIGHTS[None, :, None, :]).sum(axis=(1, 3))


def draw_plot(samples: list[Sample], now: float, span_s: float, threshold: float, cols: int, rows: int) -> Text:
    """The plot as `rows` lines of `cols` cells (gutter included)."""
    cols, rows = max(cols, GUTTER + 4), max(rows, 2)
    cw = cols - GUTTER
    pw, ph = 2 * cw, 4 * rows
    t0 = now - span_s
    visible = [s for s in samples if t0 - 0.5 <= s.t <= now + 1e-9]
    ymax = y_range(visible, threshold)
    xscale, yscale = (pw - 1) / span_s, (ph - 1) / (2 * ymax)

    def py(v):
        return np.rint((ymax - np.clip(v, -ymax, ymax)) * yscale).astype(int)

    yt = int(py(np.array(threshold)))
    layers: dict[str, np.ndarray] = {}
    img = np.zeros((ph, pw), bool)
    img[yt, ::3] = True
    layers["threshold"] = img
    shade = np.zeros(cw, bool)
    if visible:
        data = np.array([(s.t, s.f[0], s.f[1], s.f[2], s.norm, s.interacting) for s in visible], float)
        x = np.rint((data[:, 0] - t0) * xscale).astype(int)
        join = np.r_[False, np.diff(x) <= JOIN_PX]
        for name, col in (("x", 1), ("y", 2), ("z", 3), ("norm", 4)):
            layers[name] = _image(x, py(data[:, col]), join, pw, ph)
        inter = data[:, 5] > 0
        x_next = np.r_[x[1:], x[-1:]]
        for xa, xb in zip(x[inter], x_next[inter]):  # shade from each interacting sample to the next
            shade[max(xa, 0) // 2: min(xb, pw - 1) // 2 + 1] = True
    bits = {name: _braille_bits(img, rows, cw) for name, img in layers.items()}
    mask = np.zeros((rows, cw), int)
    colour_index = np.full((rows, cw), -1)
    for i, name in enumerate(LAYERS):
        if name in bits:
            b = bits[name]
            mask |= b
            colour_index[b > 0] = i
    colours = [LAYER_COLOURS[name] for name in LAYERS]

    labels = {0: f"{ymax:+.1f}", rows // 2: "0", rows - 1: f"{-ymax:+.1f}"}
    trow = yt // 4
    thr_label = f"{threshold:.2f}"
    if trow not in labels and 0 <= trow < rows:
        labels[trow] = thr_label
    out = Runs()
    shade_l = shade.tolist()
    for r in range(rows):
        label = labels.get(r, "")
        out.add(f"{label:>{GUTTER - 1}}" + ("┤" if label else "│"),
                THRESHOLD if r == trow and label == thr_label else DIM)
        m_row, c_row = mask[r].tolist(), colour_index[r].tolist()
        for c in range(cw):
            m = m_row[c]
            if m:
                colour = colours[c_row[c]]
                out.add(chr(BRAILLE + m), f"{colour} on {INTERACTION_SHADE}" if shade_l[c] else colour)
            else:
                out.add(" ", f"on {INTERACTION_SHADE}" if shade_l[c] else "")
        if r < rows - 1:
            out.add("\n", "")
    return out.done()


def legend(span_s: float) -> str:
    x, y, z = AXIS_COLOURS
    return (f"f̂ (N), last {span_s:g} s  [{NORM_COLOUR}]━ |f̂|[/] [{x}]━ x[/] [{y}]━ y[/] [{z}]━ z[/] "
            f"[{THRESHOLD}]┄ threshold[/] [on {INTERACTION_SHADE}] interaction [/]")


class ForcePlot(FrameWidget):
    DEFAULT_CSS = f"""
    ForcePlot {{ height: 2fr; min-height: 6; border-top: solid {DIM}; border-title-align: left; }}
    """

    def __init__(self, history: History | None = None, **kw):
        super().__init__(**kw)
        self.history = history or History()
        self.border_title = legend(self.history.span_s)

    def draw(self) -> Text:
        return draw_plot(list(self.history.samples), self.frame.t, self.history.span_s, self.frame.threshold,
                    self.size.width, self.size.height)
