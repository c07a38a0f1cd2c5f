"""The TUI's widgets: each one draws one part of a `Frame` (see groundstation/tui/frame.py)."""

from groundstation.tui.widgets.forcebar import ForceBar
from groundstation.tui.widgets.log import EventLog
from groundstation.tui.widgets.mode import ModeBanner
from groundstation.tui.widgets.params import ParamEditor, ParamsPanel
from groundstation.tui.widgets.plot import ForcePlot
from groundstation.tui.widgets.state import StatePanel
from groundstation.tui.widgets.vehicle import VehiclePanel

__all__ = ["EventLog", "ForceBar", "ForcePlot", "ModeBanner", "ParamEditor", "ParamsPanel", "StatePanel",
           "VehiclePanel"]
