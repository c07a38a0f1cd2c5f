"""Which of ControlLoop's methods are its inputs, and what types they take.

Every public method is an input — recorded, and replayed — except the queries the faces read
(QUERIES: they change nothing a later tick computes; tests/replay checks it). So a method the lead
engineer adds to the loop is recorded from the start; its argument types must be ones the input
log can write (a test walks every input method's annotations: `argument_classes` fails on any
other type).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import inspect
import types
import typing

import numpy as np

from groundstation.config import Config
from groundstation.loop import ControlLoop

QUERIES = frozenset({"status", "log_values"})
LEAVES = (type(None), bool, int, float, str, list, tuple, dict, np.ndarray)


class Unrecordable(TypeError):
    """An input the input log cannot write exactly."""


def input_methods(cls: type = ControlLoop) -> tuple[str, ...]:
    """The public methods of the loop that take input (properties are read, never called)."""
    return tuple(sorted(name for name, member in vars(cls).items()
                        if inspect.isfunction(member) and not name.startswith("_") and name not in QUERIES))


@functools.cache
def argument_classes(cls: type = ControlLoop) -> dict[str, type]:
    """name → class of every dataclass and enum an input method takes, through their fields; a
    Config is one value (its sections are keys, written as config.as_data gives them)."""
    found: dict[str, type] = {}

    def visit(hint, where: str) -> None:
        origin = typing.get_origin(hint)
        if origin is not None:
            if origin not in (typing.Union, types.UnionType, tuple, list, dict):
                raise Unrecordable(f"{where}: {hint} is not a type the input log writes")
            for arg in typing.get_args(hint):
                if arg is not Ellipsis:
                    visit(arg, where)
        elif hint is Config or hint in LEAVES:
            return
        elif isinstance(hint, type) and issubclass(hint, enum.Enum):
            found[hint.__name__] = hint
        elif dataclasses.is_dataclass(hint):
            if found.setdefault(hint.__name__, hint) is not hint:
                raise Unrecordable(f"{where}: two argument classes named {hint.__name__}")
            for name, field_hint in typing.get_type_hints(hint).items():
                visit(field_hint, f"{hint.__name__}.{name}")
        else:
            raise Unrecordable(f"{where}: {hint!r} is not a type the input log writes")

    for name in ("__init__", *input_methods(cls)):
        hints = typing.get_type_hints(getattr(cls, name))
        hints.pop("return", None)
        if name == "__init__":
            hints = {"cfg": hints["cfg"]}  # `sent` is the replay's own seam, never an input
        for arg, hint in hints.items():
            visit(hint, f"ControlLoop.{name}({arg})")
    return found
