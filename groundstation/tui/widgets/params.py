"""Admittance M, D, K per axis and the switching threshold/dwell in force, and the line that edits them."""

from __future__ import annotations

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Vertical
from textual.message import Message
from textual.widgets import Input, Static

from groundstation.tui.widgets.base import DIM, THRESHOLD, WARN, FrameWidget


class ParamsPanel(FrameWidget):
    DEFAULT_CSS = """
    ParamsPanel { height: 2; padding: 0 1; }
    """

    def draw(self) -> Text:
        f = self.frame
        t = Text(no_wrap=True, overflow="crop")
        for name, v, unit in (("M", f.mass, "kg"), ("D", f.damping, "N·s/m"), ("K", f.stiffness, "N/m")):
            t.append(f"{name} ", style="bold")
            t.append(" ".join(f"{x:.2f}" for x in v) + f" {unit}  ")
        t.append("\nthreshold ", style="bold")
        t.append(f"{f.threshold:.2f} N", style=THRESHOLD)
        t.append("  dwell ", style="bold")
        t.append(f"{f.dwell:.2f} s")
        t.append("  admittance ", style="bold")
        t.append("on" if f.admittance_enabled else "OFF", style="#3fbf5f" if f.admittance_enabled else f"bold {WARN}")
        t.append("   e: edit", style=DIM)
        return t


class ParamEditor(Vertical):
    """`M=0.8 Dz=1.5 threshold=0.4 dwell=0.5` + Enter; Esc closes. Errors stay on the line below."""

    DEFAULT_CSS = """
    ParamEditor { height: 2; dock: bottom; display: none; background: $panel; }
    ParamEditor.open { display: block; }
    ParamEditor Input { height: 1; border: none; padding: 0 1; background: $boost; }
    ParamEditor #edit-msg { height: 1; padding: 0 1; color: #8a8a8a; }
    ParamEditor #edit-msg.error { color: #ff5f5f; text-style: bold; }
    """

    class Submitted(Message):
        def __init__(self, text: str) -> None:
            super().__init__()
            self.text = text

    class Closed(Message):
        pass

    HINT = "Enter applies, Esc cancels; e.g. M=0.8 Dz=1.5 K=0,0,2 threshold=0.4 dwell=0.5"

    def compose(self) -> ComposeResult:
        yield Input(id="edit-input", placeholder="M=… D=… K=… threshold=… dwell=…")
        yield Static(Text(self.HINT), id="edit-msg")

    def open(self, text: str, vehicle: str | None = None) -> None:
        """Open the line with `text`; `vehicle` (a fleet): the vehicle it changes, named in the hint."""
        self.add_class("open")
        self.vehicle = vehicle
        self.message("")
        inp = self.query_one(Input)
        inp.value = text
        inp.cursor_position = len(text)
        inp.focus()

    def close(self) -> None:
        self.remove_class("open")
        self.post_message(self.Closed())

    @property
    def is_open(self) -> bool:
        return self.has_class("open")

    vehicle: str | None = None

    def message(self, text: str, error: bool = False) -> None:
        msg = self.query_one("#edit-msg", Static)
        hint = f"{self.vehicle} only: {self.HINT}" if self.vehicle else self.HINT
        msg.update(Text(text or hint))  # literal: a ConfigError names "[section] key"
        msg.set_class(error, "error")

    def on_input_submitted(self, event: Input.Submitted) -> None:
        event.stop()
        self.post_message(self.Submitted(event.value))

    def on_key(self, event) -> None:
        if event.key == "escape":
            event.stop()
            self.close()
