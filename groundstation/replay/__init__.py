"""Recording a flight at the control loop's boundary and re-running it (`groundstation replay`).

recorder.py  the loop the runtime flies, every input call written to the input log first
inputlog.py  the input log's format (STEM.inputs): writer and reader
codec.py     the rare inputs' values (config, operator commands) as exact JSON
engine.py    a fresh loop fed the recorded calls, with the commands the vehicle really got
tlog.py      the same calls, as far as a .tlog carries them
figures.py   switches, false switches, detection delays, noise floor: recorded beside replayed
cli.py       the command
"""
