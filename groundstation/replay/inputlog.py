"""STEM.inputs: every call into a flight's ControlLoop, in order, bit-exact.

    file    := MAGIC record*                      (little-endian throughout, no padding)
    MAGIC   := b"groundstation-inputs\\n"
    record  := tag (1 byte) payload
    'H'  u32 n, n bytes of JSON: {"format": 1, "modes": [...], "pose": [...], "vehicle": [...]}; first
    'C'  u32 n, n bytes of JSON {"method": name, "args": [...], "kwargs": {...}}, values as codec.py
         writes them; the first after 'H' is "__init__" with the config the loop was built with
    'P'  step(pose, now_s, vehicle): now_s, t_s, x y z (m, NED), qw qx qy qz (FRD→NED), received_s
         (f64, s, monotonic); armed (u8), landed_state (u8, MAV_LANDED_STATE)
    'T'  step(None, now_s, vehicle): now_s (f64); armed, landed_state (u8)
    'O'  what the step before it answered: outcome (u8: 0 nothing sent, 1 a command, 2 it raised);
         the command's t_s, thrust_norm, p q r (f64, rad/s, FRD); mode (u8, index into the header's
         modes); f̂ x y z (f64, N, NED, offset removed, as the flight CSV); reference x y z (f64, m, NED)
    'I'  on_imu(sample): t_s, specific force x y z (f64, m/s², FRD)
A step or IMU sample whose values do not fit those layouts is written as a 'C' record instead.

The loop reads only `vehicle`'s VEHICLE_FIELDS and the pose's POSE_FIELDS (the body name is the
demultiplexer's business); a replay hands it objects that have nothing else (tests/replay checks it).
Records are packed as the calls come and written every FLUSH_S of loop time (a few µs a tick in
all: bench/recording.py), so a crash loses at most that; a record cut off by it is reported, and
the ones before it replay.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundstation.config import Config
from groundstation.estimation import ImuSample
from groundstation.flightlog import FORCE_VALUES, REFERENCE_VALUES
from groundstation.replay import codec
from groundstation.types import Command, LandedState, Mode, Pose

MAGIC = b"groundstation-inputs\n"
FORMAT = 1
FLUSH_S = 0.25  # as the flight CSV: four small writes a second keep out of the tick latency's tail
POSE_FIELDS = ("t_s", "position_ned_m", "q_frd_to_ned", "received_s")
VEHICLE_FIELDS = ("armed", "landed_state")
MODES = tuple(m.value for m in Mode)
OUTCOME_NONE, OUTCOME_SENT, OUTCOME_RAISED = 0, 1, 2

LENGTH = struct.Struct("<I")
POSE_STEP = struct.Struct("<c10dBB")
STEP = struct.Struct("<cdBB")
OUTPUTS = struct.Struct("<cBdddddB6d")
IMU = struct.Struct("<c4d")
FIXED = {b"P": POSE_STEP, b"T": STEP, b"O": OUTPUTS, b"I": IMU}
_MODE_INDEX = {m: i for i, m in enumerate(MODES)}
_RAISED = OUTPUTS.pack(b"O", OUTCOME_RAISED, *(0.0,) * 5, 0, *(0.0,) * 6)


class InputLogError(ValueError):
    """A malformed input log: the message names the record and what is wrong with it."""


class InputLogWriter:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._fh = self.path.open("wb", buffering=1 << 16)
        header = {"format": FORMAT, "modes": list(MODES), "pose": list(POSE_FIELDS), "vehicle": list(VEHICLE_FIELDS)}
        self._parts: list[bytes] = [MAGIC, _framed(b"H", json.dumps(header).encode())]
        self._flushed_s = -float("inf")

    def call(self, method: str, args: tuple, kwargs: dict) -> None:
        """Any call, its values encoded now (a mutable argument may change after it)."""
        body = {"method": method, "args": codec.encode(list(args)), "kwargs": codec.encode(dict(kwargs))}
        self._parts.append(_framed(b"C", json.dumps(body, separators=(",", ":")).encode()))

    def step(self, pose: Pose | None, now_s: float, vehicle) -> None:
        if now_s - self._flushed_s >= FLUSH_S:
            self.flush(now_s)
        try:
            if pose is None:
                part = STEP.pack(b"T", now_s, vehicle.armed, vehicle.landed_state)
            else:
                part = POSE_STEP.pack(b"P", now_s, pose.t_s, *pose.position_ned_m.tolist(),
                                      *pose.q_frd_to_ned.tolist(), pose.received_s, vehicle.armed,
                                      vehicle.landed_state)
        except (struct.error, TypeError, AttributeError):  # not the usual floats: exact all the same
            self.call("step", (pose, now_s, vehicle), {})
            return
        self._parts.append(part)

    def outputs(self, cmd: Command | None, values: tuple) -> None:
        """What the step just recorded answered: its command and ControlLoop.log_values."""
        try:
            if cmd is None:
                head = (OUTCOME_NONE, 0.0, 0.0, 0.0, 0.0, 0.0)
            else:
                rates = cmd.rates_frd_rad_s
                head = (OUTCOME_SENT, cmd.t_s, cmd.thrust_norm,
                        *(rates.tolist() if isinstance(rates, np.ndarray) else rates))
            self._parts.append(OUTPUTS.pack(b"O", *head, _MODE_INDEX[values[1]], *values[FORCE_VALUES], *values[REFERENCE_VALUES]))
        except (struct.error, TypeError, KeyError):
            self.call("outputs", (cmd, values), {})  # the reader reports it: no replay compares against it

    def raised(self) -> None:
        self._parts.append(_RAISED)

    def imu(self, sample: ImuSample) -> None:
        try:
            self._parts.append(IMU.pack(b"I", sample.t_s, *sample.specific_force_frd_m_s2.tolist()))
        except (struct.error, TypeError, AttributeError):
            self.call("on_imu", (sample,), {})

    def flush(self, now_s: float | None = None) -> None:
        if self._parts:
            self._fh.write(b"".join(self._parts))
            self._parts.clear()
        self._fh.flush()
        if now_s is not None:
            self._flushed_s = now_s

    def close(self) -> None:
        if not self._fh.closed:
            self.flush()
            self._fh.close()


def _framed(tag: bytes, body: bytes) -> bytes:
    return tag + LENGTH.pack(len(body)) + body


class RecordedVehicle:
    """What an input log keeps of the VehicleStatus a step was given: a loop that reads any other
    field fails loudly in a replay, instead of replaying something else."""

    __slots__ = VEHICLE_FIELDS

    def __init__(self, armed: bool, landed_state: LandedState):
        self.armed = armed
        self.landed_state = landed_state

    def __getattr__(self, name: str):
        raise AttributeError(f"the loop read VehicleStatus.{name}, which the input log does not record "
                             f"(only {', '.join(VEHICLE_FIELDS)}: groundstation/replay/inputlog.py VEHICLE_FIELDS)")


@dataclass(frozen=True)
class Tick:
    """One step: its inputs, and what the recorded loop answered."""

    index: int  # the record's number in the file (1 = the header)
    now_s: float
    pose: Pose | None
    vehicle: object  # RecordedVehicle (a VehicleStatus if written as a 'C' record)
    outcome: int  # OUTCOME_*
    command: Command | None  # what the vehicle was sent
    mode: str
    force_ned_n: tuple[float, float, float]
    reference_ned_m: tuple[float, float, float]


@dataclass(frozen=True)
class Call:
    index: int
    method: str
    args: tuple
    kwargs: dict


@dataclass(frozen=True)
class Imu:
    index: int
    sample: ImuSample


@dataclass(frozen=True)
class Inputs:
    path: Path
    records: list  # Call | Tick | Imu, in order; records[0] is the "__init__" Call
    truncated: str | None  # the last record was cut off (a crash mid-write): what was kept

    @property
    def config(self):
        return self.records[0].args[0]


def read(path: str | Path) -> Inputs:
    """The records of an input log; InputLogError (one line: the file, the record, what is wrong)
    for anything malformed but a record cut off at the very end."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputLogError(f"{path}: {exc.strerror or exc}") from None
    if not data.startswith(MAGIC):
        raise InputLogError(f"{path}: not an input log (it does not start with {MAGIC!r})")
    reader = _Reader(path, memoryview(data), len(MAGIC))
    return reader.run()


class _Reader:
    def __init__(self, path: Path, data: memoryview, offset: int):
        self.path, self.data, self.offset = path, data, offset
        self.index = 0
        self.modes: list[str] = []
        self.records: list = []
        self.pending: tuple | None = None  # a step's inputs, waiting for its 'O'

    def fail(self, what: str) -> InputLogError:
        return InputLogError(f"{self.path}: record {self.index} (byte {self.offset}): {what}")

    def run(self) -> Inputs:
        truncated = None
        while self.offset < len(self.data):
            self.index += 1
            tag = bytes(self.data[self.offset:self.offset + 1])
            try:
                size = self._size(tag)
            except _Truncated:
                truncated = self._cut()
                break
            body = self.data[self.offset + 1:self.offset + size]
            self._record(tag, body)
            self.offset += size
        if self.pending is not None:
            if truncated is None:  # a step with no answer: the flight stopped inside it (kill -9)
                truncated = f"record {self.index}: the last step has no answer (the flight stopped inside it)"
            self.pending = None
        if not self.records:
            raise InputLogError(f"{self.path}: no \"__init__\" record with the loop's config after the header")
        return Inputs(self.path, self.records, truncated)

    def _cut(self) -> str:
        return (f"record {self.index} (byte {self.offset}) is cut off at the end of the file (the flight "
                f"stopped while writing it): the {len(self.records)} records before it are replayed")

    def _size(self, tag: bytes) -> int:
        left = len(self.data) - self.offset
        if tag in FIXED:
            size = FIXED[tag].size
        elif tag in (b"H", b"C"):
            if left < 1 + LENGTH.size:
                raise _Truncated
            size = 1 + LENGTH.size + LENGTH.unpack_from(self.data, self.offset + 1)[0]
        else:
            raise self.fail(f"unknown record type {tag!r}")
        if left < size:
            raise _Truncated
        return size

    def _record(self, tag: bytes, body: memoryview) -> None:
        if self.index == 1 and tag != b"H":
            raise self.fail("expected the header record first")
        if self.index > 1 and not self.records and tag != b"C":
            raise self.fail(f"{tag!r} before the loop's \"__init__\"")
        if self.pending is not None and tag not in (b"O", b"C"):
            raise self.fail(f"a step (record {self.pending[0]}) without its answer: {tag!r} follows it")
        if tag == b"H":
            self._header(bytes(body[LENGTH.size:]))
        elif tag == b"C":
            self._call(bytes(body[LENGTH.size:]))
        elif tag == b"P":
            now, t, x, y, z, qw, qx, qy, qz, received, armed, landed = POSE_STEP.unpack_from(self.data, self.offset)[1:]
            pose = Pose(t, np.array((x, y, z)), np.array((qw, qx, qy, qz)), "", received)
            self.pending = (self.index, now, pose, RecordedVehicle(bool(armed), self._landed(landed)))
        elif tag == b"T":
            now, armed, landed = STEP.unpack_from(self.data, self.offset)[1:]
            self.pending = (self.index, now, None, RecordedVehicle(bool(armed), self._landed(landed)))
        elif tag == b"O":
            self._outputs()
        else:  # b"I"
            t, ax, ay, az = IMU.unpack_from(self.data, self.offset)[1:]
            self.records.append(Imu(self.index, ImuSample(t, np.array((ax, ay, az)))))

    def _landed(self, value: int) -> LandedState:
        try:
            return LandedState(value)
        except ValueError:
            raise self.fail(f"landed_state {value} is not a MAV_LANDED_STATE") from None

    def _header(self, text: bytes) -> None:
        if self.index != 1:
            raise self.fail("a second header")
        try:
            header = json.loads(text)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise self.fail(f"header is not JSON: {exc}") from None
        if not isinstance(header, dict) or header.get("format") != FORMAT:
            raise self.fail(f"header: format {header.get('format') if isinstance(header, dict) else header!r}, "
                            f"this ground station reads format {FORMAT}")
        modes = header.get("modes")
        if not isinstance(modes, list) or not all(isinstance(m, str) for m in modes):
            raise self.fail("header: modes must be a list of names")
        for key, ours in (("pose", POSE_FIELDS), ("vehicle", VEHICLE_FIELDS)):
            if header.get(key) != list(ours):
                raise self.fail(f"header: {key} fields {header.get(key)!r}, this ground station reads {list(ours)}")
        self.modes = modes

    def _call(self, text: bytes) -> None:
        try:
            body = json.loads(text)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise self.fail(f"not JSON: {exc}") from None
        if not isinstance(body, dict) or not isinstance(body.get("method"), str):
            raise self.fail("a call without a method name")
        method = body["method"]
        if self.pending is not None and method != "outputs":
            raise self.fail(f"a step (record {self.pending[0]}) without its answer: a call of {method} follows it")
        try:
            args, kwargs = codec.decode(body.get("args", [])), codec.decode(body.get("kwargs", {"dict": {}}))
        except codec.CodecError as exc:
            raise self.fail(f"{method}: {exc}") from None
        if not isinstance(args, list) or not isinstance(kwargs, dict):
            raise self.fail(f"{method}: args must be a list and kwargs a table")
        if (method == "__init__") != (not self.records):
            raise self.fail("the loop's \"__init__\" must come first, once" if method == "__init__"
                            else f"{method} before the loop's \"__init__\"")
        if method == "step":
            if len(args) != 3 or kwargs:
                raise self.fail("step: expected (pose, now_s, vehicle)")
            self.pending = (self.index, *args)
        elif method == "outputs":
            if self.pending is None or len(args) != 2 or not isinstance(args[1], tuple) or len(args[1]) <= FORCE_VALUES.stop:
                raise self.fail("outputs: expected (command, log values) after a step")
            cmd, values = args
            self._answer(OUTCOME_NONE if cmd is None else OUTCOME_SENT, cmd, str(values[1]),
                         tuple(values[FORCE_VALUES]), tuple(values[REFERENCE_VALUES]))
        elif method == "on_imu" and len(args) == 1 and isinstance(args[0], ImuSample):
            self.records.append(Imu(self.index, args[0]))
        else:
            self.records.append(Call(self.index, method, tuple(args), kwargs))
        if method == "__init__" and (len(args) != 1 or not isinstance(args[0], Config)):
            raise self.fail("__init__: expected the loop's config")

    def _outputs(self) -> None:
        if self.pending is None:
            raise self.fail("an answer ('O') with no step before it")
        outcome, t, thrust, p, q, r, mode, fx, fy, fz, xr, yr, zr = OUTPUTS.unpack_from(self.data, self.offset)[1:]
        if outcome not in (OUTCOME_NONE, OUTCOME_SENT, OUTCOME_RAISED):
            raise self.fail(f"outcome {outcome}: expected 0, 1 or 2")
        if outcome != OUTCOME_RAISED and mode >= len(self.modes):
            raise self.fail(f"mode {mode}: the header names only {len(self.modes)}")
        command = Command(t, thrust, np.array((p, q, r))) if outcome == OUTCOME_SENT else None
        name = self.modes[mode] if outcome != OUTCOME_RAISED else ""
        self._answer(outcome, command, name, (fx, fy, fz), (xr, yr, zr))

    def _answer(self, outcome: int, command: Command | None, mode: str, force: tuple, reference: tuple) -> None:
        index, now, pose, vehicle = self.pending
        self.pending = None
        self.records.append(Tick(index, now, pose, vehicle, outcome, command, mode, force, reference))


class _Truncated(Exception):
    pass
