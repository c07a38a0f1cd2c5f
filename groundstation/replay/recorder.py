"""The ControlLoop the runtime flies, with every call into it written to the input log first.

A proxy, not a subclass: the loop calls its own methods too (a hold from the estimator watch, a
failsafe from the mocap check), and only the calls from outside are inputs; a replay makes the inner
ones again. Each input method of the loop (interface.input_methods: all public ones but the
queries) is wrapped when this module is imported, so a method added to the loop is recorded without
a change here. Reading attributes goes through to the loop; setting any but the loop's `events`
(an output the runtime drains) is refused, because a change made that way would not be recorded.
"""

from __future__ import annotations

import functools

from groundstation.config import Config
from groundstation.loop import ControlLoop
from groundstation.replay.inputlog import InputLogWriter
from groundstation.replay.interface import input_methods

WRITABLE = frozenset({"events"})


class RecordingLoop:
    def __init__(self, cfg: Config, log: InputLogWriter):
        log.call("__init__", (cfg,), {})
        object.__setattr__(self, "_loop", ControlLoop(cfg))
        object.__setattr__(self, "_log", log)
        object.__setattr__(self, "_values", None)  # (now_s, log_values) of the last step, for the runtime's own call

    def __getattr__(self, name: str):
        return getattr(self._loop, name)

    def __setattr__(self, name: str, value) -> None:
        if name not in WRITABLE:
            raise AttributeError(f"ControlLoop.{name} cannot be set from outside: the input log would not see "
                                 "it (give the loop a method for it)")
        setattr(self._loop, name, value)

    def step(self, pose, now_s: float, vehicle):
        log, loop = self._log, self._loop
        object.__setattr__(self, "_values", None)
        log.step(pose, now_s, vehicle)
        try:
            cmd = loop.step(pose, now_s, vehicle)
        except BaseException:
            log.raised()
            raise
        values = loop.log_values(now_s)
        log.outputs(cmd, values)
        object.__setattr__(self, "_values", (now_s, values))
        return cmd

    def on_imu(self, sample) -> None:
        object.__setattr__(self, "_values", None)
        self._log.imu(sample)
        self._loop.on_imu(sample)

    def log_values(self, now_s: float) -> tuple:
        """The flight CSV's row: the one the step just computed for the input log, when nothing
        came in since (a query: a pure function of the loop's state and now_s)."""
        cached = self._values
        if cached is not None and cached[0] == now_s:
            return cached[1]
        return self._loop.log_values(now_s)


def _recorded(name: str):
    method = getattr(ControlLoop, name)

    @functools.wraps(method)
    def call(self, *args, **kwargs):
        object.__setattr__(self, "_values", None)
        self._log.call(name, args, kwargs)
        return method(self._loop, *args, **kwargs)

    return call


for _name in input_methods():
    if _name not in vars(RecordingLoop):
        setattr(RecordingLoop, _name, _recorded(_name))
