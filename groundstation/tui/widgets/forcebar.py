"""|f̂| against the switching threshold, as a bar with the threshold marked, and the dwell timer."""

from __future__ import annotations

from rich.text import Text

from groundstation.tui.widgets.base import ABOVE, BELOW, DIM, THRESHOLD, FrameWidget, Runs

EIGHTHS = " ▏▎▍▌▋▊▉█"
TROUGH = "#262626"
NICE = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 8.0, 10.0, 15.0, 20.0, 30.0, 50.0, 100.0)


def nice_above(x: float) -> float:
    return next((n for n in NICE if n >= x), NICE[-1])


def bar_scale(threshold_n: float) -> float:
    """Full scale of the bar: fixed for a given threshold, so the bar never rescales under a push."""
    return nice_above(max(5.0 * threshold_n, 1.5))


def bar(value: float, full: float, width: int, colour: str, mark: float | None = None) -> Text:
    """A horizontal bar `width` cells wide, 1/8-cell resolution, with an optional marker at `mark`."""
    width = max(width, 1)
    frac = 0.0 if full <= 0 else max(0.0, value / full)
    eighths = min(int(round(frac * width * 8)), width * 8)
    mark_at = None if mark is None or full <= 0 else min(int(mark / full * width + 1e-9), width - 1)
    out = Runs()
    for i in range(width):
        filled = min(max(eighths - 8 * i, 0), 8)
        if mark_at == i:
            out.add("┃", f"bold {THRESHOLD} on {colour if filled >= 4 else TROUGH}")
        elif i == width - 1 and frac > 1.0:
            out.add("▶", f"bold {colour} on {TROUGH}")
        else:
            out.add(EIGHTHS[filled], f"{colour} on {TROUGH}")
    return out.done()


class ForceBar(FrameWidget):
    DEFAULT_CSS = """
    ForceBar { height: 2; padding: 0 1; }
    """

    def draw(self) -> Text:
        f = self.frame
        width = max(self.size.width - 2, 20)
        over = f.f_hat_norm > f.threshold
        colour = ABOVE if over else BELOW
        full = bar_scale(f.threshold)
        t = Text(no_wrap=True, overflow="crop")
        t.append("|f̂| ", style="bold")
        t.append(f"{f.f_hat_norm:5.2f} N ", style=f"bold {colour}")
        tail = f" thr {f.threshold:.2f} N  full {full:g} N"
        t.append_text(bar(f.f_hat_norm, full, width - 12 - len(tail), colour, f.threshold))
        t.append(" thr ", style=DIM)
        t.append(f"{f.threshold:.2f} N", style=f"bold {THRESHOLD}")
        t.append(f"  full {full:g} N", style=DIM)
        t.append("\ndwell ", style="bold")
        running = f.dwell_elapsed > 0.0 and f.mode in ("position", "interaction")
        frac_colour = ABOVE if f.mode == "position" else BELOW
        t.append_text(bar(f.dwell_elapsed if running else 0.0, max(f.dwell, 1e-6), 14, frac_colour))
        t.append(f" {f.dwell_elapsed if running else 0.0:4.2f}/{f.dwell:.2f} s", style="bold" if running else DIM)
        if running:
            t.append("  → interaction" if f.mode == "position" else "  → position", style=f"bold {frac_colour}")
        elif f.mode == "interaction":
            t.append("  interacting", style=f"bold {ABOVE}")
        elif f.mode == "position":
            t.append("  waiting for a push" if f.admittance_enabled else "  admittance off", style=DIM)
        sx, sy, sz = f.f_sigma
        t.append(f"   σf̂ {sx:.2f} {sy:.2f} {sz:.2f} N", style=DIM)
        return t
