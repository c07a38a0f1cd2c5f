"""Re-running a recorded flight: a fresh ControlLoop fed the recorded calls, in order.

The commands are the recorded ones: the vehicle flew those, so the estimator must predict with them,
whatever the replayed parameters would have commanded. The seam is the loop's `sent` (what the
vehicle was sent, given what a tick decided): here it answers each tick with the command the
recorded tick sent. With the recorded config that is the command the loop decides anyway, and
the replay reproduces the flight's f̂ and reference exactly (tests/replay: to 1e-9, in fact 0).

Live changes the flight made (retune) are replayed
too, except for the keys the replay overrides (`pinned`): those keep the override throughout.
"""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass, field

import numpy as np

from groundstation.config import Config
from groundstation.flightlog import FORCE_VALUES, REFERENCE_VALUES
from groundstation.loop import ControlLoop
from groundstation.replay.inputlog import OUTCOME_RAISED, Call, Imu, Inputs, Tick
from groundstation.replay.interface import input_methods


class ReplayError(ValueError):
    """The replay could not go on: the message names the record and why."""


@dataclass
class Run:
    """A flight's per-tick outputs (recorded, or replayed), on the flight's clock."""

    t_s: np.ndarray
    mode: np.ndarray  # mode names
    force_ned_n: np.ndarray  # (n, 3) f̂, offset removed, as the flight CSV
    reference_ned_m: np.ndarray  # (n, 3)
    threshold_n: float
    dwell_s: float
    noise_floor_n: float | None = None  # the loop's own measurement in the hover calibration
    events: list[tuple[float, str]] = field(default_factory=list)
    rows: list[tuple] = field(default_factory=list)  # (log_values, armed) per tick, for a flight CSV
    notes: list[str] = field(default_factory=list)


def recorded(inputs: Inputs) -> Run:
    """What the flight's own loop answered, tick by tick (no noise floor: the ticks do not hold it)."""
    ticks = [r for r in inputs.records if type(r) is Tick and r.outcome != OUTCOME_RAISED]
    switching = inputs.config.switching
    return Run(np.array([r.now_s for r in ticks]), np.array([r.mode for r in ticks]),
               np.array([r.force_ned_n for r in ticks]).reshape(-1, 3),
               np.array([r.reference_ned_m for r in ticks]).reshape(-1, 3), switching.threshold_n, switching.dwell_s)


class _Sent:
    """The loop's `sent`: the command the tick being replayed sent, whatever the loop decided."""

    def __init__(self):
        self.command = None

    def __call__(self, decided):
        return self.command


def replay(inputs: Inputs, cfg: Config, pinned: frozenset[str] = frozenset(), keep_rows: bool = False) -> Run:
    """Feed a fresh loop built with `cfg` every recorded call after the "__init__"; `pinned`
    ("section.key") are the keys whose recorded live changes give way to cfg's values."""
    sent = _Sent()
    loop = ControlLoop(cfg, sent=sent)
    methods = set(input_methods())
    t, modes, forces, refs, rows, events, notes = [], [], [], [], [], [], []
    for record in inputs.records[1:]:
        kind = type(record)
        if kind is Tick:
            sent.command = record.command
            try:
                loop.step(record.pose, record.now_s, record.vehicle)
            except Exception as exc:  # noqa: BLE001 - said, with the record it came from
                if record.outcome != OUTCOME_RAISED:
                    raise _failed(inputs, record, f"step at t = {record.now_s:.3f} s", exc) from exc
                notes.append(f"record {record.index}: the loop raised {type(exc).__name__} where the flight's did")
                continue
            if record.outcome == OUTCOME_RAISED:
                notes.append(f"record {record.index}: the flight's loop raised here, the replayed one did not")
                continue
            values = loop.log_values(record.now_s)
            t.append(values[0])
            modes.append(values[1])
            refs.append(values[REFERENCE_VALUES])
            forces.append(values[FORCE_VALUES])
            if keep_rows:
                rows.append((values, record.vehicle.armed))
        elif kind is Imu:
            loop.on_imu(record.sample)
        else:
            _call(inputs, loop, methods, record, cfg, pinned)
        if loop.events:
            events.extend(loop.events)
            loop.events.clear()
    nf = loop.noise_floor
    return Run(np.array(t), np.array(modes), np.array(forces).reshape(-1, 3), np.array(refs).reshape(-1, 3),
               loop.switching.cfg.threshold_n, loop.switching.cfg.dwell_s,
               None if nf is None else nf.dwell_floor_n, events, rows, notes)


def _call(inputs: Inputs, loop: ControlLoop, methods: set, record: Call, cfg: Config, pinned: frozenset) -> None:
    if record.method not in methods:
        raise ReplayError(f"{inputs.path}: record {record.index}: {record.method!r} is not an input of ControlLoop "
                          f"(its inputs: {', '.join(sorted(methods))})")
    method = getattr(ControlLoop, record.method)
    try:
        bound = inspect.signature(method).bind(loop, *record.args, **record.kwargs)
    except TypeError as exc:
        raise ReplayError(f"{inputs.path}: record {record.index}: {record.method}: {exc}") from None
    _pin(bound.arguments, cfg, pinned)
    try:
        method(*bound.args, **bound.kwargs)
    except Exception as exc:  # noqa: BLE001 - said, with the record it came from
        raise _failed(inputs, record, record.method, exc) from exc


def _pin(arguments: dict, cfg: Config, pinned: frozenset) -> None:
    """A recorded live change gives way to the replay's overrides: a config section passed whole
    keeps the pinned keys' values of cfg; a (section, values) change drops the pinned keys."""
    sections = {type(getattr(cfg, f.name)): f.name for f in dataclasses.fields(cfg)
                if dataclasses.is_dataclass(getattr(cfg, f.name))}
    for name, value in arguments.items():
        section = sections.get(type(value))
        if section is not None:
            keep = {k.partition(".")[2] for k in pinned if k.startswith(section + ".")}
            arguments[name] = dataclasses.replace(value, **{k: getattr(getattr(cfg, section), k) for k in keep})
    section, values = arguments.get("section"), arguments.get("values")
    if isinstance(section, str) and isinstance(values, dict):
        arguments["values"] = {k: v for k, v in values.items() if f"{section}.{k}" not in pinned}


def _failed(inputs: Inputs, record, what: str, exc: Exception) -> ReplayError:
    return ReplayError(f"{inputs.path}: record {record.index} ({what}): the replayed loop raised "
                       f"{type(exc).__name__}: {exc}")
