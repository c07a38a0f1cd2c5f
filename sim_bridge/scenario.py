"""A scripted "human" as data: pushes and pulls from `config/scenarios/*.toml`.

Each `[[push]]` is a trapezoid in time: it ramps up over `ramp_s` from `start_s`, holds, and ramps
down over the last `ramp_s` of `duration_s` (the ramps are inside the duration). Forces are world NED
(N; +z is down, so an upward pull is negative z), torques body FRD (N m). Overlapping pushes add.
Time is counted from the first lift-off after arming (`time_reference = "takeoff"`, the default) or
from the start of the simulation (`"start"`).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim_bridge.kernel import LIFTOFF_ALTITUDE_M

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "config" / "scenarios"
TIME_REFERENCES = ("takeoff", "start")


class ScenarioError(ValueError):
    """A scenario problem, as one line naming the file and key."""


@dataclass(frozen=True)
class Push:
    """One trapezoidal push; force world NED (N), torque body FRD (N m)."""

    start_s: float
    duration_s: float
    force_n: tuple[float, float, float]
    torque_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ramp_s: float = 0.0

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def weight_at(self, t_s: float) -> float:
        """Trapezoid weight in [0, 1] at scenario time t_s."""
        if t_s <= self.start_s or t_s >= self.end_s:
            return 0.0
        if self.ramp_s <= 0.0:
            return 1.0
        return min(1.0, (t_s - self.start_s) / self.ramp_s, (self.end_s - t_s) / self.ramp_s)


@dataclass(frozen=True)
class Scenario:
    """A named list of pushes on a time reference."""

    name: str
    description: str = ""
    time_reference: str = "takeoff"
    pushes: tuple[Push, ...] = ()
    duration_s: float | None = None

    @property
    def end_s(self) -> float:
        """Scenario time at which it is over: `duration_s` if given, else the end of the last push."""
        last_push_s = max((p.end_s for p in self.pushes), default=0.0)
        return last_push_s if self.duration_s is None else max(self.duration_s, last_push_s)

    def force_at(self, t_s: float | None) -> tuple[np.ndarray, np.ndarray]:
        """(force world NED N, torque body FRD N m) at scenario time t_s (None: not started)."""
        force_n = np.zeros(3)
        torque_nm = np.zeros(3)
        if t_s is None:
            return force_n, torque_nm
        for push in self.pushes:
            w = push.weight_at(t_s)
            if w > 0.0:
                force_n += w * np.asarray(push.force_n)
                torque_nm += w * np.asarray(push.torque_nm)
        return force_n, torque_nm

    @classmethod
    def load(cls, name_or_path: str | Path) -> Scenario:
        """Load `config/scenarios/NAME.toml` for a bare name, else the given file."""
        text = str(name_or_path)
        is_bare_name = "/" not in text and not text.endswith(".toml")
        path = SCENARIO_DIR / f"{text}.toml" if is_bare_name else Path(text)
        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except FileNotFoundError:
            raise ScenarioError(f"scenario not found: {path}") from None
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ScenarioError(f"{path}: cannot read scenario: {e}") from None
        return _parse(data, path.name)


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _vector(where: str, value: Any) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ScenarioError(f"{where}: expected a list of 3 numbers, got {value!r}")
    x, y, z = (_number(where, v) for v in value)
    return (x, y, z)


def _unknown_keys(where: str, table: dict[str, Any], allowed: Sequence[str]) -> None:
    for key in table:
        if key not in allowed:
            raise ScenarioError(f"{where}{key}: unknown key")


def _parse_push(where: str, table: Any) -> Push:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: expected a table, got {table!r}")
    _unknown_keys(f"{where}.", table, ("start_s", "duration_s", "force_n", "torque_nm", "ramp_s"))
    for key in ("start_s", "duration_s", "force_n"):
        if key not in table:
            raise ScenarioError(f"{where}.{key}: missing")
    start_s = _number(f"{where}.start_s", table["start_s"])
    duration_s = _number(f"{where}.duration_s", table["duration_s"])
    ramp_s = _number(f"{where}.ramp_s", table.get("ramp_s", 0.0))
    if start_s < 0.0:
        raise ScenarioError(f"{where}.start_s: must be >= 0, got {start_s}")
    if duration_s <= 0.0:
        raise ScenarioError(f"{where}.duration_s: must be > 0, got {duration_s}")
    if not 0.0 <= ramp_s <= duration_s / 2.0:
        raise ScenarioError(f"{where}.ramp_s: must be in 0..duration_s/2 = {duration_s / 2.0}, got {ramp_s}")
    return Push(
        start_s=start_s,
        duration_s=duration_s,
        force_n=_vector(f"{where}.force_n", table["force_n"]),
        torque_nm=_vector(f"{where}.torque_nm", table.get("torque_nm", [0.0, 0.0, 0.0])),
        ramp_s=ramp_s,
    )


def _parse(data: dict[str, Any], file_name: str) -> Scenario:
    where = f"{file_name}: "
    # [ground_station.*]: what the ground station is asked to do on this scenario (a desired
    # trajectory): not the vehicle's business, read by groundstation.demo
    _unknown_keys(where, data, ("name", "description", "time_reference", "duration_s", "push", "ground_station"))
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{where}name: expected a non-empty string, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"{where}description: expected a string, got {description!r}")
    time_reference = data.get("time_reference", "takeoff")
    if time_reference not in TIME_REFERENCES:
        raise ScenarioError(f"{where}time_reference: must be one of {list(TIME_REFERENCES)}, got {time_reference!r}")
    pushes_data = data.get("push", [])
    if not isinstance(pushes_data, list):
        raise ScenarioError(f"{where}push: expected an array of tables ([[push]]), got {pushes_data!r}")
    pushes = tuple(_parse_push(f"{where}push[{i}]", table) for i, table in enumerate(pushes_data))
    duration_s = None
    if "duration_s" in data:
        duration_s = _number(f"{where}duration_s", data["duration_s"])
        last_push_s = max((p.end_s for p in pushes), default=0.0)
        if duration_s < last_push_s:
            raise ScenarioError(f"{where}duration_s: must cover the last push (ends at {last_push_s} s), got {duration_s}")
    return Scenario(name=name, description=description, time_reference=time_reference, pushes=pushes, duration_s=duration_s)


class ScenarioClock:
    """Scenario time from the simulation's: from the start, or from the first lift-off after arming."""

    def __init__(self, time_reference: str) -> None:
        if time_reference not in TIME_REFERENCES:
            raise ScenarioError(f"time_reference: must be one of {list(TIME_REFERENCES)}, got {time_reference!r}")
        self.time_reference = time_reference
        self.origin_s: float | None = 0.0 if time_reference == "start" else None

    def update(self, t_s: float, armed: bool, altitude_m: float) -> float | None:
        """Scenario time at simulation time t_s (s), or None before the reference event."""
        if self.origin_s is None and armed and altitude_m > LIFTOFF_ALTITUDE_M:
            self.origin_s = t_s
        return None if self.origin_s is None else t_s - self.origin_s
