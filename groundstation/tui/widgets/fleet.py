"""The fleet table: one row per vehicle (a Textual `DataTable`); its cursor row is the vehicle the
detailed view below it shows, and the one the push keys and the edit line act on."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import DataTable

from groundstation.tui.frame import Frame
from groundstation.tui.widgets.base import ABOVE, DIM, MODE_COLOURS
from groundstation.tui.widgets.mode import LABELS

# (key, header, width): the last column takes what is left (and is cropped at the screen's edge)
COLUMNS = (("sysid", "v", 3), ("body", "body", 6), ("mode", "mode", 11), ("armed", "armed", 5),
           ("px4", "PX4", 9), ("force", "|f̂|/thr N", 9), ("mocap", "mocap Hz", 8), ("sp", "sp Hz", 5),
           ("failsafe", "failsafe", None))
MAX_ROWS = 8  # more vehicles scroll (fewer rows on a small terminal: see `fit`)
FAILSAFE_ROW = "bold #ffffff on #c0001a"
INTERACTION_ROW = f"bold {ABOVE}"
FAILSAFE_MODES = ("failsafe", "link-lost")


def row_style(f: Frame) -> str:
    """Interaction: orange text; failsafe (or link lost): white on red; otherwise plain."""
    if f.mode in FAILSAFE_MODES or f.failsafe_reason:
        return FAILSAFE_ROW
    if f.interacting:
        return INTERACTION_ROW
    return ""


def cells(f: Frame) -> tuple[tuple[str, str], ...]:
    """The row of one vehicle as (text, style) per column."""
    style = row_style(f)
    bg, fg = MODE_COLOURS.get(f.mode, ("#4a4a4a", "#ffffff"))
    mode = LABELS.get(f.mode, f.mode.upper()) if f.connected or f.mode != "idle" else "NO VEHICLE"
    failsafe = f.failsafe_reason or ("link lost: r resumes" if f.mode == "link-lost" else "")
    return (
        (f"{f.sysid}", style or "bold"),
        (f.body, style),
        (f"{mode:<11}", style if style == FAILSAFE_ROW else f"bold {fg} on {bg}"),
        ("ARMED" if f.armed else "-", style or ("bold #ffffff on #b00020" if f.armed else DIM)),
        (f.flight_mode, style),
        (f"{f.f_hat_norm:4.2f}/{f.threshold:.2f}", style or (ABOVE if f.f_hat_norm > f.threshold else "")),
        (f"{f.mocap_rate_hz:5.0f}", style or ("#ff5f5f" if f.mocap_rate_hz < 50 else "")),
        (f"{f.setpoint_rate_hz:4.0f}", style),
        (failsafe, style),
    )


def _text(cell: tuple[str, str]) -> Text:
    return Text(cell[0], style=cell[1], no_wrap=True, overflow="crop")


class FleetTable(DataTable):
    DEFAULT_CSS = """
    FleetTable { height: 4; overflow-x: hidden; scrollbar-size-vertical: 1; }
    """

    def __init__(self, count: int, initial: tuple[Frame, ...] = (), **kw):
        super().__init__(cursor_type="row", cursor_foreground_priority="renderable", zebra_stripes=False,
                         show_cursor=True, **kw)
        self.can_focus = False  # the keys belong to the app (arrows push with --sim): it moves the cursor
        self.count = count
        self._initial = tuple(initial) + tuple(Frame(sysid=i + 1) for i in range(len(initial), count))
        self._shown: list[tuple[tuple[str, str], ...] | None] = [None] * count
        self.fit(MAX_ROWS)

    def on_mount(self) -> None:
        for key, header, width in COLUMNS:
            self.add_column(header, key=key, width=width)
        for i in range(self.count):
            self.add_row(*map(_text, cells(self._initial[i])), key=str(i))

    def show(self, frames: tuple[Frame, ...]) -> None:
        """Update the rows of `frames` (in fleet order); only the cells that changed are redrawn."""
        for i, f in enumerate(frames[:self.count]):
            new = cells(f)
            old = self._shown[i]
            if old == new:
                continue
            for j, (key, _, _) in enumerate(COLUMNS):
                if old is None or old[j] != new[j]:
                    self.update_cell(str(i), key, _text(new[j]), update_width=key == "failsafe")
            self._shown[i] = new

    def fit(self, rows: int) -> None:
        """Show at most `rows` rows (at least 2) under the header; the others scroll."""
        self.styles.height = max(2, min(self.count, rows, MAX_ROWS)) + 1

    @property
    def selected(self) -> int:
        return self.cursor_row

    def select(self, index: int) -> None:
        self.move_cursor(row=max(0, min(index, self.count - 1)))
