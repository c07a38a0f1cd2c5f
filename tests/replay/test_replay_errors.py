"""A malformed input log is one line naming the record and what is wrong with it, exit code 2, and
nothing crashes; a log cut off by a crash replays what came before it, with a note."""

from __future__ import annotations

import json
import re
import struct

import numpy as np
import pytest

from groundstation import config
from groundstation.cli import main
from groundstation.replay import inputlog
from groundstation.replay.inputlog import LENGTH, MAGIC, OUTPUTS, POSE_STEP, InputLogWriter
from groundstation.replay.recorder import RecordingLoop
from groundstation.types import LandedState, Pose, VehicleStatus

TICKS = 30


def _flight(path) -> None:
    """A few ticks on the ground: enough of a log to break."""
    log = InputLogWriter(path)
    loop = RecordingLoop(config.load(), log)
    loop.set_hover_thrust(0.0, 0.55, "test")
    vehicle = VehicleStatus(connected=True, landed_state=LandedState.ON_GROUND)
    for i in range(TICKS):
        t = 0.01 * (i + 1)
        loop.step(Pose(t - 0.005, np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]), "quad1", t), t, vehicle)
    log.close()


def _records(data: bytes) -> list[bytes]:
    """The raw records of a log, in order."""
    out, at = [], len(MAGIC)
    while at < len(data):
        tag = data[at:at + 1]
        size = inputlog.FIXED[tag].size if tag in inputlog.FIXED else 1 + LENGTH.size + LENGTH.unpack_from(data, at + 1)[0]
        out.append(data[at:at + size])
        at += size
    return out


def _call(method: str, args: list, kwargs: dict | None = None) -> bytes:
    body = json.dumps({"method": method, "args": args, "kwargs": {"dict": kwargs or {}}}).encode()
    return b"C" + LENGTH.pack(len(body)) + body


@pytest.fixture
def good(tmp_path):
    path = tmp_path / "good.inputs"
    _flight(path)
    return path


def _replay(path, capsys, *extra) -> tuple[int, str, str]:
    code = main(["replay", str(path), *extra])
    out, err = capsys.readouterr()
    return code, out, err


def _broken(tmp_path, good, change) -> str:
    records = _records(good.read_bytes())
    path = tmp_path / "broken.inputs"
    path.write_bytes(MAGIC + b"".join(change(records)))
    return path


def test_the_good_log_replays(good, capsys):
    code, out, err = _replay(good, capsys)
    assert code == 0, err
    assert f"{TICKS} ticks" in out and "identical (≤ 1e-9)" in out


def _header(fmt):
    body = json.dumps({"format": fmt, "modes": ["idle"], "pose": list(inputlog.POSE_FIELDS),
                       "vehicle": list(inputlog.VEHICLE_FIELDS)}).encode()
    return b"H" + LENGTH.pack(len(body)) + body


def _bad_mode(record: bytes) -> bytes:
    values = list(OUTPUTS.unpack(record))
    values[7] = 200  # mode index
    return OUTPUTS.pack(*values)


BROKEN = [
    ("not a log", None, r"not an input log"),
    ("another format", lambda r: [_header(99)] + r[1:], r"record 1 \(byte 21\): header: format 99"),
    ("unknown record", lambda r: r[:5] + [b"Z" + bytes(40)] + r[5:], r"record 6 \(byte \d+\): unknown record type b'Z'"),
    ("not JSON", lambda r: r[:3] + [b"C" + LENGTH.pack(5) + b"{oops"] + r[3:], r"record 4 .*: not JSON"),
    ("no __init__", lambda r: r[:1] + r[2:], r"record 2 .*: set_hover_thrust before the loop's \"__init__\""),
    ("unknown class", lambda r: r[:3] + [_call("set_mass", [0.1, {"dataclass": "Evil", "fields": {}}, "x"])] + r[3:],
     r"record 4 .*: set_mass: unknown class 'Evil'"),
    ("mode out of range", lambda r: r[:4] + [_bad_mode(r[4])] + r[5:], r"record 5 .*: mode 200: the header names only 9"),
    ("step without answer", lambda r: r[:4] + r[5:], r"record 5 .*: a step \(record 4\) without its answer"),
    ("answer without step", lambda r: r[:3] + [r[4]] + r[3:], r"record 4 .*: an answer \('O'\) with no step before it"),
]


@pytest.mark.parametrize("what,change,message", BROKEN, ids=[b[0] for b in BROKEN])
def test_a_malformed_log_is_one_line_naming_the_record(what, change, message, good, tmp_path, capsys):
    path = tmp_path / "junk.inputs" if change is None else _broken(tmp_path, good, change)
    if change is None:
        path.write_bytes(b"\x00garbage" * 10)
    code, out, err = _replay(path, capsys)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("groundstation: error: "), err
    assert re.search(message, lines[0]), lines[0]


REPLAY_ERRORS = [
    ("no such method", lambda r: r[:3] + [_call("fly_to_the_moon", [0.1])] + r[3:],
     r"record 4: 'fly_to_the_moon' is not an input of ControlLoop"),
    ("wrong arguments", lambda r: r[:3] + [_call("set_mass", [0.1])] + r[3:], r"record 4: set_mass: missing a required argument"),
    ("unknown keyword", lambda r: r[:3] + [_call("set_admittance_enabled", [0.1, True], {"bogus": 1})] + r[3:],
     r"record 4: set_admittance_enabled: got an unexpected keyword argument 'bogus'"),
    ("the loop raises", lambda r: r[:3] + [_call("retune", [0.1, "admittance", 5])] + r[3:],
     r"record 4 \(retune\): the replayed loop raised TypeError: "),
]


@pytest.mark.parametrize("what,change,message", REPLAY_ERRORS, ids=[b[0] for b in REPLAY_ERRORS])
def test_a_call_the_loop_cannot_take_is_one_line_naming_the_record(what, change, message, good, tmp_path, capsys):
    code, out, err = _replay(_broken(tmp_path, good, change), capsys, "--json")
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and re.search(message, err), err


def test_a_log_cut_off_by_a_crash_replays_up_to_the_cut(good, tmp_path, capsys):
    cut = tmp_path / "cut.inputs"
    data = good.read_bytes()
    cut.write_bytes(data[:-(OUTPUTS.size + POSE_STEP.size // 2)])  # the last tick's step half written
    code, out, err = _replay(cut, capsys)
    assert code == 0, err
    assert "is cut off at the end of the file" in out and f"{TICKS - 1} ticks" in out


def test_a_bad_set_key_is_one_line_naming_it(good, capsys):
    code, out, err = _replay(good, capsys, "--set", "switching.threshold=0.6")
    assert code == 2 and err.strip() == "groundstation: error: --set: unknown key [switching] threshold"
    code, out, err = _replay(good, capsys, "--set", "switching.threshold_n=-1")
    assert code == 2 and "[switching] threshold_n = -1" in err and len(err.strip().splitlines()) == 1


def test_garbage_poses_are_the_loops_business_not_the_logs(tmp_path, capsys):
    """Non-finite and malformed poses are recorded as they came (the loop gates them) and replay."""
    path = tmp_path / "odd.inputs"
    log = InputLogWriter(path)
    loop = RecordingLoop(config.load(), log)
    vehicle = VehicleStatus(connected=True)
    loop.step(Pose(0.01, np.array([np.nan, 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]), "", 0.01), 0.01, vehicle)
    loop.step(Pose(0.02, np.array([0.0, 0.0, 0.0]), np.array([2.0, 0.0, 0.0, 0.0]), "", 0.02), 0.02, vehicle)
    with pytest.raises(Exception):  # noqa: B017 - a pose the estimator cannot take at all: the loop raises
        loop.step(Pose(0.03, [0.0, 0.0], np.array([1.0, 0.0, 0.0, 0.0]), "", 0.03), 0.03, vehicle)
    log.close()
    inputs = inputlog.read(path)
    ticks = [r for r in inputs.records if type(r) is inputlog.Tick]
    assert [t.outcome for t in ticks] == [inputlog.OUTCOME_SENT, inputlog.OUTCOME_SENT, inputlog.OUTCOME_RAISED]
    code, out, err = _replay(path, capsys)
    assert code == 0, err
    assert "the loop raised" in out and "where the flight's did" in out


@pytest.mark.parametrize("content,message", [
    (b"", r"no TIMESYNC request of ours \(sysid 255\)"),
    (b"\xfd" + bytes(300), r"no TIMESYNC request of ours"),
], ids=["empty", "garbage"])
def test_a_tlog_without_what_a_replay_needs_is_one_line(content, message, tmp_path, capsys):
    path = tmp_path / "flight.tlog"
    path.write_bytes(content)
    code, out, err = _replay(path, capsys)
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1 and re.search(message, err), err


def test_a_tlog_without_poses_is_refused_saying_why(tmp_path, capsys):
    """A flight on --mocap vehicle forwards no ODOMETRY: its .tlog has no poses to replay."""
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frames = [mav.timesync_encode(0, 5_000_000_000).pack(mav),
              mav.set_attitude_target_encode(10, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(mav)]
    path = tmp_path / "flight.tlog"
    path.write_bytes(b"".join(struct.pack(">Q", 1_700_000_000_000_000 + 4 * i) + f for i, f in enumerate(frames)))
    code, out, err = _replay(path, capsys)
    assert code == 2 and "no ODOMETRY sent: the poses are not in this .tlog" in err and len(err.strip().splitlines()) == 1
