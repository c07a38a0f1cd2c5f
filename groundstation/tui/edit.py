"""Run-time edits of the admittance and switching parameters, checked by the config's own validation.

The edit line takes assignments separated by spaces or `;`:

    M=0.8            all three axes of M (kg)          Mz=1.2 / M.z=1.2   one axis
    D=1,1,0.5        D per axis x,y,z (N·s/m)          K=[0, 0, 2]        K (N/m)
    threshold=0.4    switching threshold (N)           dwell=0.5          dwell time (s)

Every value goes through `Config.replace`, so an out-of-range value raises the same one-line
`ConfigError` a config file would, and nothing changes. The daemon parses the line the screen sends
(`commands.FleetCommands.edit`), against the config in force there.
"""

from __future__ import annotations

import math
import re

from groundstation.config import Config, ConfigError

VECTOR_KEYS = {
    "m": "mass_kg", "mass": "mass_kg", "mass_kg": "mass_kg",
    "d": "damping_ns_per_m", "damping": "damping_ns_per_m", "damping_ns_per_m": "damping_ns_per_m",
    "k": "stiffness_n_per_m", "stiffness": "stiffness_n_per_m", "stiffness_n_per_m": "stiffness_n_per_m",
}
SCALAR_KEYS = {
    "threshold": "threshold_n", "thr": "threshold_n", "threshold_n": "threshold_n",
    "dwell": "dwell_s", "dwell_s": "dwell_s",
}
AXES = {"x": 0, "y": 1, "z": 2}
_ASSIGN = re.compile(r"\s*([A-Za-z_]+)(?:\.([xyzXYZ]))?\s*=\s*(\[[^\]]*\]|[^\s;\[]+)\s*[;,]?")


def current_text(mass_kg, damping_ns_per_m, stiffness_n_per_m, threshold_n: float, dwell_s: float) -> str:
    """The edit line pre-filled with these values (the ones in force: the screen has them from the
    daemon's status frames)."""
    def vec(v) -> str:
        return ",".join(f"{x:g}" for x in v)

    return (f"M={vec(mass_kg)} D={vec(damping_ns_per_m)} K={vec(stiffness_n_per_m)} "
            f"threshold={threshold_n:g} dwell={dwell_s:g}")


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"{where}: {text!r} must be finite")
    return value


def parse(cfg: Config, line: str) -> tuple[Config, set[str]]:
    """The config after the edit and the sections it changes; ConfigError (one line) if invalid."""
    admittance: dict[str, list[float]] = {}
    switching: dict[str, float] = {}
    pos, line = 0, line.strip()
    if not line:
        raise ConfigError("nothing to change (e.g. M=0.8 D=1.0 threshold=0.4)")
    while pos < len(line):
        m = _ASSIGN.match(line, pos)
        if m is None:
            raise ConfigError(f"cannot read {line[pos:].strip()!r}: expected KEY=VALUE, e.g. M=0.8 or Dz=1.5")
        pos = m.end()
        raw_key, axis, raw = m.group(1), m.group(2), m.group(3)
        key = raw_key.lower()
        if axis is None and key not in VECTOR_KEYS and key[:-1] in VECTOR_KEYS and key[-1] in AXES:
            key, axis = key[:-1], key[-1]  # Mz=1.2
        where = m.group(0).strip().rstrip(";,")
        if key in VECTOR_KEYS:
            name = VECTOR_KEYS[key]
            values = [_number(v, where) for v in re.split(r"[\s,]+", raw.strip("[]").strip()) if v]
            current = admittance.get(name) or list(getattr(cfg.admittance, name))
            if axis is not None:
                if len(values) != 1:
                    raise ConfigError(f"{where}: one value for one axis")
                current[AXES[axis.lower()]] = values[0]
            elif len(values) == 1:
                current = values * 3
            elif len(values) == 3:
                current = values
            else:
                raise ConfigError(f"{where}: expected 1 or 3 values (x, y, z)")
            admittance[name] = current
        elif key in SCALAR_KEYS and axis is None:
            switching[SCALAR_KEYS[key]] = _number(raw, where)
        else:
            known = "M, D, K (per axis: Mx, D.y, ...), threshold, dwell"
            raise ConfigError(f"unknown parameter {raw_key + (axis or '')!r} (known: {known})")
    new = cfg
    try:
        if admittance:
            new = new.replace("admittance", **{k: tuple(v) for k, v in admittance.items()})
        if switching:
            new = new.replace("switching", **switching)
    except ConfigError as exc:
        raise ConfigError(str(exc).removeprefix("--set: ")) from None
    changed = {name for name in ("admittance", "switching") if getattr(new, name) != getattr(cfg, name)}
    return new, changed
