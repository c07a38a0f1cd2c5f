"""The operator's terminal UI (Textual): `groundstation tui`, and `groundstation demo` in a terminal.

The same ground station as the daemon (the same `Runtime`, link, mocap adapter and flight log), with
the runtime on its own thread (`backend.RuntimeThread`) and a Textual front end (`app.GroundStationApp`)
built from small widgets (`widgets/`) that only read `frame.Frame`s. See docs/tui.md.
"""
