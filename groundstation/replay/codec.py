"""The loop's rare inputs (its config, operator commands, what the vehicle tells) as JSON that reads
back to exactly what was passed.

Floats are written as Python's repr, the shortest text that reads back to the same 8 bytes (NaN and
±Infinity as JSON's extensions). Lists are JSON arrays; every other value is a JSON object with one
tag:
  {"tuple": [...]}   {"dict": {...}} (string keys)   {"ndarray": [...], "dtype": "<f8"}
  {"enum": "LandedState", "value": 1}   {"dataclass": "Pose", "fields": {...}}
  {"config": {...}, "origins": {...}}   a Config as config.as_data gives it, read back over today's
                                        defaults and validated (a key added since keeps its default)
Only the classes the loop's input methods take (interface.argument_classes) are read back.
"""

from __future__ import annotations

import dataclasses
import enum
import json

import numpy as np

from groundstation import config
from groundstation.config import Config, ConfigError, FleetEntry
from groundstation.replay.interface import Unrecordable, argument_classes

ARRAY_KINDS = "biuf"  # booleans, integers, floats: what the loop's arrays hold


class CodecError(ValueError):
    """A recorded value that does not read back (the message says what is wrong)."""


def dumps(value) -> bytes:
    return json.dumps(encode(value), separators=(",", ":")).encode()


def loads(text: bytes):
    try:
        data = json.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CodecError(f"not JSON: {exc}") from None
    return decode(data)


def encode(value):
    if value is None or isinstance(value, (bool, str)) and not isinstance(value, enum.Enum):
        return value
    if isinstance(value, enum.Enum):
        return {"enum": type(value).__name__, "value": encode(value.value)}
    if isinstance(value, (int, float)):
        return value
    if isinstance(value, np.generic):
        return encode(value.item())
    if isinstance(value, Config):
        return {"config": encode(config.as_data(value)), "origins": encode(dict(value.origins))}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {"dataclass": type(value).__name__,
                "fields": {f.name: encode(getattr(value, f.name)) for f in dataclasses.fields(value) if f.init}}
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in ARRAY_KINDS:
            raise Unrecordable(f"an array of {value.dtype}")
        return {"ndarray": value.tolist(), "dtype": value.dtype.str}
    if isinstance(value, tuple):
        return {"tuple": [encode(v) for v in value]}
    if isinstance(value, list):
        return [encode(v) for v in value]
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise Unrecordable("a dict with keys that are not strings")
        return {"dict": {k: encode(v) for k, v in value.items()}}
    raise Unrecordable(f"a {type(value).__name__}")


def decode(data):
    if data is None or isinstance(data, (bool, int, float, str)):
        return data
    if isinstance(data, list):
        return [decode(v) for v in data]
    if not isinstance(data, dict):
        raise CodecError(f"unexpected {type(data).__name__}")
    tag = next(iter(data), None)
    body = data.get(tag)
    if tag == "tuple" and isinstance(body, list):
        return tuple(decode(v) for v in body)
    if tag == "dict" and isinstance(body, dict):
        return {k: decode(v) for k, v in body.items()}
    if tag == "ndarray" and isinstance(body, list):
        return _array(body, data.get("dtype"))
    if tag == "enum":
        return _enum(body, data.get("value"))
    if tag == "dataclass" and isinstance(data.get("fields"), dict):
        return _dataclass(body, data["fields"])
    if tag == "config":
        return _config(decode(body), decode(data.get("origins", {"dict": {}})))
    raise CodecError(f"unknown value {json.dumps(data)[:60]}")


def _array(values: list, dtype) -> np.ndarray:
    try:
        kind = np.dtype(dtype)
    except TypeError:
        raise CodecError(f"array dtype {dtype!r} is not a numpy dtype") from None
    if kind.kind not in ARRAY_KINDS:
        raise CodecError(f"array dtype {dtype!r}: expected numbers")
    try:
        return np.array(values, dtype=kind)
    except (TypeError, ValueError) as exc:
        raise CodecError(f"array: {exc}") from None


def _enum(name, value):
    cls = argument_classes().get(name)
    if not isinstance(cls, type) or not issubclass(cls, enum.Enum):
        raise CodecError(f"unknown enum {name!r}")
    try:
        return cls(decode(value))
    except ValueError:
        raise CodecError(f"{name} has no value {value!r}") from None


def _dataclass(name, fields: dict):
    cls = FleetEntry if name == "FleetEntry" else argument_classes().get(name)
    if cls is None or not dataclasses.is_dataclass(cls):
        raise CodecError(f"unknown class {name!r} (not one the loop's inputs take)")
    try:
        return cls(**{k: decode(v) for k, v in fields.items()})
    except TypeError as exc:
        raise CodecError(f"{name}: {exc}") from None


def _config(data, origins) -> Config:
    if not isinstance(data, dict) or not isinstance(origins, dict):
        raise CodecError("config: expected a table of sections")
    if isinstance(data.get("link"), dict):
        # a replay talks to no vehicle: the signing key the flight had is neither needed nor read
        data["link"]["signing_key_file"] = ""
    try:
        cfg = config.from_data(data, "recorded config")
    except ConfigError as exc:
        raise CodecError(str(exc)) from None
    cfg.origins.update(origins)
    return cfg
