"""Interface honesty: every input of the ControlLoop is recorded, exactly, and nothing else feeds it.

A public method of the loop is an input unless it is one of the declared queries; each one is wrapped
by the recorder, its arguments are of types the input log writes exactly, and a call through the
recorder lands in the log as that method with those arguments. The loop reads no VehicleStatus or
Pose field the log does not keep, and nobody can change the loop from outside but through a method.
These fail as soon as the loop gains an input the recorder does not see."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import struct
import typing
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from groundstation import config
from groundstation.estimation import ImuSample
from groundstation.loop import ControlLoop
from groundstation.replay import codec, inputlog, interface
from groundstation.replay.recorder import RecordingLoop
from groundstation.types import LandedState, Pose, VehicleStatus

CFG = config.load()
PACKAGE = Path(__file__).resolve().parents[2] / "groundstation"


def test_every_public_method_is_an_input_or_a_declared_query():
    public = {n for n, m in vars(ControlLoop).items() if inspect.isfunction(m) and not n.startswith("_")}
    assert interface.QUERIES <= public, "a declared query is no longer a method of the loop"
    assert set(interface.input_methods()) == public - interface.QUERIES
    for name in interface.input_methods():
        assert name in vars(RecordingLoop), f"ControlLoop.{name} is not wrapped by the recorder"


def test_every_input_takes_only_types_the_log_writes_exactly():
    classes = interface.argument_classes()  # raises Unrecordable naming the method and argument otherwise
    assert {"Pose", "VehicleStatus", "ImuSample", "LandedState"} <= set(classes)


def test_an_input_of_a_type_the_log_cannot_write_is_caught():
    class Gizmo:
        pass

    class Grown(ControlLoop):
        def set_gizmo(self, now_s: float, gizmo: Gizmo) -> None:
            pass

    Grown.set_gizmo.__annotations__["gizmo"] = Gizmo  # resolved, as get_type_hints would in its module
    assert "set_gizmo" in interface.input_methods(Grown)  # a new method is an input at once ...
    with pytest.raises(interface.Unrecordable, match=r"ControlLoop.set_gizmo\(gizmo\)"):
        interface.argument_classes(Grown)  # ... and one the log cannot write fails here, not in flight


def _sample(hint):
    """A value of an annotated argument type."""
    if typing.get_origin(hint) in (typing.Union, __import__("types").UnionType):
        return _sample(next(a for a in typing.get_args(hint) if a is not type(None)))
    sections = {type(getattr(CFG, f.name)): getattr(CFG, f.name) for f in dataclasses.fields(CFG)
                if dataclasses.is_dataclass(getattr(CFG, f.name))}
    known = {float: 0.25, int: 1, bool: True, str: "operator", dict: {"threshold_n": 0.4},
             Pose: Pose(1.0, np.array([0.1, 0.2, -1.0]), np.array([1.0, 0.0, 0.0, 0.0]), "", 1.001),
             VehicleStatus: VehicleStatus(connected=True, armed=True, landed_state=LandedState.IN_AIR),
             ImuSample: ImuSample(0.99, np.array([0.0, 0.0, -9.81])), **sections}
    assert hint in known, f"no sample value for {hint}: add one so this test covers the new input"
    return known[hint]


@pytest.mark.parametrize("name", interface.input_methods())
def test_a_call_through_the_recorder_is_in_the_log_as_made(name, tmp_path):
    path = tmp_path / "one.inputs"
    log = inputlog.InputLogWriter(path)
    loop = RecordingLoop(CFG, log)
    hints = typing.get_type_hints(getattr(ControlLoop, name))
    hints.pop("return", None)
    args = tuple(_sample(hint) for hint in hints.values())
    try:
        getattr(loop, name)(*args)
    except Exception:  # noqa: BLE001 - what the loop makes of sample values is not the point: the record is
        pass
    log.close()
    last = inputlog.read(path).records[-1]
    if name == "step":
        assert type(last) is inputlog.Tick and last.now_s == args[1] and last.pose.t_s == args[0].t_s
        assert np.array_equal(last.pose.position_ned_m, args[0].position_ned_m)
    elif name == "on_imu":
        assert type(last) is inputlog.Imu and last.sample.t_s == args[0].t_s
    else:
        assert type(last) is inputlog.Call and last.method == name
        assert _same(last.args, args)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b)
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b and type(a) is type(b)


def _attributes_read(paths, annotation: str) -> dict[str, str]:
    """attribute → where, for every attribute read off a parameter annotated `annotation`."""
    found = {}
    for path in paths:
        tree = ast.parse(path.read_text())
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            params = {a.arg for a in fn.args.args + fn.args.kwonlyargs
                      if a.annotation is not None and annotation in ast.unparse(a.annotation)}
            for node in ast.walk(fn):
                if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in params:
                    found.setdefault(node.attr, f"{path.name}:{node.lineno}")
    return found


def test_the_loop_reads_only_the_vehicle_fields_the_log_keeps():
    read = _attributes_read([PACKAGE / "loop.py"], "VehicleStatus")
    assert read, "the scan found no VehicleStatus parameter: has the loop's signature changed?"
    missing = {k: v for k, v in read.items() if k not in inputlog.VEHICLE_FIELDS}
    assert not missing, f"the loop reads VehicleStatus fields the input log does not record: {missing}"


def test_the_pose_fields_the_log_keeps_are_all_the_loop_reads():
    pose_fields = {f.name for f in dataclasses.fields(Pose)}
    assert pose_fields - set(inputlog.POSE_FIELDS) == {"body"}, "a new Pose field: record it (inputlog.POSE_STEP)"
    modules = [PACKAGE / "loop.py", PACKAGE / "safety.py", *sorted((PACKAGE / "estimation").glob("*.py"))]
    read = _attributes_read(modules, "Pose")
    assert "t_s" in read and "body" not in read, read


def test_nobody_changes_the_loop_around_the_recorder(tmp_path):
    loop = RecordingLoop(CFG, inputlog.InputLogWriter(tmp_path / "x.inputs"))
    loop.events = []  # an output the runtime drains: allowed
    with pytest.raises(AttributeError, match="cannot be set from outside"):
        loop.admittance_enabled = False
    with pytest.raises(AttributeError, match="cannot be set from outside"):
        loop.cfg = CFG


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_floats_read_back_to_the_same_eight_bytes(x):
    back = codec.loads(codec.dumps((x, [x], {"k": x}, np.array([x, x]))))
    for y in (back[0], back[1][0], back[2]["k"], *back[3].tolist()):
        assert struct.pack("<d", y) == struct.pack("<d", x) or (math.isnan(x) and math.isnan(y))


def test_a_config_reads_back_equal_with_where_its_values_came_from():
    cfg = config.load(None, ["switching.threshold_n=0.45", "admittance.mass_kg=[0.3,0.4,0.5]"])
    back = codec.loads(codec.dumps(cfg))
    assert back == cfg and back.origins == cfg.origins
    status = VehicleStatus(connected=True, armed=True, landed_state=LandedState.ON_GROUND, counters={"rx": 3})
    assert codec.loads(codec.dumps(status)) == status
