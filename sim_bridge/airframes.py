"""Airframe profiles: the simulated vehicle's physics, sensors and firmware parameters, by name.

A profile is a TOML file `config/airframes/NAME.toml` (or any file given by path) with up to three
sections, each overriding keys of the same section of `config/sim_vehicle.toml` and overridden in
turn by a user's `--config FILE`:

- `[vehicle]`: the rigid body and its rotors (sim_bridge.dynamics): mass, inertia (body FRD), rotor
  positions (FRD, m) and spin directions in PX4's motor order, per-rotor maximum thrust at the
  maximum rotor speed, idle speed (armed, ESC signal 0), motor time constants (first-order in rotor
  speed, spin-up and spin-down apart), the true yaw moment per newton of thrust, rotor drag, body
  drag and the thrust efficiency (true thrust / nominal). Units are in the key names.
- `[imu]`: gyro and accelerometer bias, noise density and vibration (sim_bridge.sensors).
- `[px4]`: what the vehicle's firmware holds, under PX4's parameter names, as the airframe's
  startup script would `param set-default` them (MPC_THR_HOVER it *believes*, THR_MDL_FAC,
  CA_ROTORn_PX/PY/KM, the MC_*RATE_* gains, ...): `sim_vehicle.toml` holds PX4's own defaults,
  so a profile names only what its airframe changes. These may disagree with `[vehicle]`, as on a
  real vehicle: that is the point.

`[vehicle] airframe` and `physics_rate_hz` belong to the simulator, not to a profile. None of the
shipped profiles is the ground station's estimator model (config/default.toml: 1.0 kg, inertia
0.025/0.025/0.030, linear thrust, no drag, a first-order rate loop): see docs/sim_bridge.md for the
table of profiles and their true hover signals.
"""

from __future__ import annotations

from pathlib import Path

AIRFRAMES_DIR = Path(__file__).resolve().parents[1] / "config" / "airframes"
DEFAULT_AIRFRAME = "quad"
# Sections a profile may hold, and the [vehicle] keys it may not (they are the simulator's).
SECTIONS = ("vehicle", "imu", "px4")
SIMULATOR_KEYS = frozenset({"airframe", "physics_rate_hz"})


def names() -> list[str]:
    """The shipped profiles, sorted."""
    return sorted(p.stem for p in AIRFRAMES_DIR.glob("*.toml"))


def path(name_or_path: str) -> Path:
    """`config/airframes/NAME.toml` for a bare name, else the given file (which may not exist)."""
    is_bare_name = "/" not in name_or_path and not name_or_path.endswith(".toml")
    return AIRFRAMES_DIR / f"{name_or_path}.toml" if is_bare_name else Path(name_or_path)
