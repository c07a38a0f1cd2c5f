"""The log pane: every mode switch, command, ack and warning, newest at the bottom."""

from __future__ import annotations

import time

from rich.text import Text
from textual.widgets import RichLog

from groundstation.tui.backend import ACK, CMD, WARN, Event

KIND_STYLES = {WARN: "bold #ff5f5f", CMD: "bold #5fafff", ACK: "#8a8a8a"}


class EventLog(RichLog):
    DEFAULT_CSS = """
    EventLog { height: 1fr; min-height: 3; border-top: solid #8a8a8a; border-title-align: left;
               scrollbar-size-vertical: 1; overflow-x: hidden; background: $surface; }
    """

    def __init__(self, t0: float | None = None, **kw):
        super().__init__(max_lines=2000, wrap=False, markup=False, min_width=20, **kw)
        self.t0 = time.monotonic() if t0 is None else t0
        self.border_title = "log"

    def add(self, event: Event) -> None:
        line = Text(no_wrap=True)
        line.append(f"{event.t - self.t0:7.2f} ", style="#8a8a8a")
        line.append(event.text, style=KIND_STYLES.get(event.kind, ""))
        self.write(line)
