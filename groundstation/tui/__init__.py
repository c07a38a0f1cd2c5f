"""The operator's terminal UI (Textual): `groundstation tui`, and `groundstation demo` in a terminal.

The same ground station as the daemon (the same `groundstation.fleet.build`: a `Runtime`, link, mocap
adapter and flight log per vehicle), with the runtimes on their own thread (`backend.RuntimeThread`)
and a Textual front end (`app.GroundStationApp`) built from small widgets (`widgets/`) that only read
`frame.Frame`s; several vehicles get a table of all of them (`widgets/fleet.py`). See docs/tui.md.
"""
