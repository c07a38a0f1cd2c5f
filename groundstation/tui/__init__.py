"""The operator's terminal UI (Textual): `groundstation tui`, and `groundstation demo` in a terminal.

A client of the flying daemon's control socket (`backend.DaemonClient`; the daemon is usually the
TUI's own child, `daemonproc`), with a Textual front end (`app.GroundStationApp`) built from small
widgets (`widgets/`) that only read `frame.Frame`s; several vehicles get a table of all of them
(`widgets/fleet.py`). See docs/tui.md.
"""
