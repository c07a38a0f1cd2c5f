"""Simulator configuration: `config/sim_vehicle.toml` loaded into frozen dataclasses.

The repository file holds every default but the airframe's; an airframe profile
(`config/airframes/NAME.toml`, sim_bridge.airframes) sets the vehicle's physics, sensors and
firmware parameters; a user file (`--config FILE`) overrides any key after both. Anything wrong
(unknown key, wrong type, value out of range, missing file) raises `SimConfigError` with one line
naming `[section] key` (and the airframe file, for a profile's) and the problem. Frames: world NED,
body FRD.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sim_bridge import airframes

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parents[1] / "config" / "sim_vehicle.toml"


class SimConfigError(ValueError):
    """A configuration problem, as one line naming `[section] key`."""


def _host_port_problem(value: str) -> str | None:
    host, sep, port = value.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        return f"expected HOST:PORT with a port in 1..65535, got {value!r}"
    return None


def _mavlink_url_problem(value: str) -> str | None:
    # Only UDP: the vehicle registers the pymavlink socket with the asyncio loop.
    kind, sep, rest = value.partition(":")
    if not sep or kind not in ("udpin", "udpout"):
        return f"expected udpin:HOST:PORT or udpout:HOST:PORT, got {value!r}"
    return _host_port_problem(rest)


def _spec(
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    choices: tuple[Any, ...] | None = None,
    check: Callable[[Any], str | None] | None = None,
) -> Any:
    """A dataclass field carrying its validation rule (the defaults live in the toml)."""
    return field(metadata={"lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices, "check": check})


def _airframe_problem(value: str) -> str | None:
    if not airframes.path(value).is_file():
        return f"no such airframe {value!r} (one of {', '.join(airframes.names())}, or a .toml file)"
    return None


Quad = tuple[float, float, float, float]  # one value per rotor, in PX4's motor order


@dataclass(frozen=True)
class VehicleParams:
    """The airframe's rigid body and rotors (sim_bridge.dynamics); positions body FRD, PX4 motor order."""

    airframe: str = _spec(check=_airframe_problem)
    mass_kg: float = _spec(0.0, lo_open=True)
    inertia_kg_m2: tuple[float, float, float] = _spec(0.0, lo_open=True)
    rotor_x_frd_m: Quad = _spec(-10.0, 10.0)
    rotor_y_frd_m: Quad = _spec(-10.0, 10.0)
    rotor_direction: Quad = _spec(choices=(-1.0, 1.0))  # +1: CCW seen from above (PX4's KM > 0)
    rotor_max_thrust_n: float = _spec(0.0, lo_open=True)
    rotor_max_speed_rad_s: float = _spec(0.0, lo_open=True)
    rotor_idle_speed_rad_s: float = _spec(0.0)
    motor_time_constant_up_s: float = _spec(0.0, lo_open=True)
    motor_time_constant_down_s: float = _spec(0.0, lo_open=True)
    rotor_moment_ratio_m: float = _spec(0.0, 1.0)
    rotor_drag_n_per_rad_s_m_s: float = _spec(0.0, 0.1)
    body_drag_n_per_m2_s2: tuple[float, float, float] = _spec(0.0, 10.0)
    thrust_efficiency: float = _spec(0.0, 2.0, lo_open=True)
    physics_rate_hz: float = _spec(500.0, 100_000.0)


@dataclass(frozen=True)
class ImuParams:
    """The IMU (sim_bridge.sensors): body FRD, per axis; vibration amplitudes at full rotor speed."""

    gyro_bias_rad_s: tuple[float, float, float] = _spec(-1.0, 1.0)
    accel_bias_m_s2: tuple[float, float, float] = _spec(-5.0, 5.0)
    gyro_noise_rad_s_per_sqrt_hz: float = _spec(0.0, 0.1)
    accel_noise_m_s2_per_sqrt_hz: float = _spec(0.0, 1.0)
    gyro_vibration_rad_s: tuple[float, float, float] = _spec(0.0, 1.0)
    accel_vibration_m_s2: tuple[float, float, float] = _spec(0.0, 50.0)
    seed: int = _spec(0)


@dataclass(frozen=True)
class MagParams:
    """The magnetometer for PX4's HIL_SENSOR (sim_bridge.sensors.Magnetometer): gauss, per axis."""

    field_ned_gauss: tuple[float, float, float] = _spec(-2.0, 2.0)  # the earth's field, world NED
    bias_gauss: tuple[float, float, float] = _spec(-1.0, 1.0)  # hard-iron offset, body FRD
    noise_gauss_per_sqrt_hz: float = _spec(0.0, 0.1)


@dataclass(frozen=True)
class BaroParams:
    """The barometer for PX4's HIL_SENSOR (sim_bridge.sensors.Barometer): hPa."""

    ground_altitude_amsl_m: float = _spec(-400.0, 8000.0)  # the floor (z = 0) above mean sea level
    noise_hpa_per_sqrt_hz: float = _spec(0.0, 1.0)
    drift_hpa_per_sqrt_s: float = _spec(0.0, 1.0)  # random walk of the pressure offset


@dataclass(frozen=True)
class HilParams:
    """PX4 SITL flying this physics over its simulator_mavlink protocol (sim_bridge.hil)."""

    imu_rate_hz: float = _spec(50.0, 1000.0)  # HIL_SENSOR rate = PX4's lockstep step; whole physics steps
    mag_rate_hz: float = _spec(0.0, 1000.0, lo_open=True)
    baro_rate_hz: float = _spec(0.0, 1000.0, lo_open=True)
    gps_rate_hz: float = _spec(0.0, 100.0)  # HIL_GPS; 0 = off (a mocap lab has none)
    lockstep_timeout_s: float = _spec(0.0, 10.0, lo_open=True)


@dataclass(frozen=True)
class MocapParams:
    """The simulated motion-capture stream (docs/sim_mocap_protocol.md)."""

    rate_hz: float = _spec(0.0, 1000.0, lo_open=True)
    position_noise_m: float = _spec(0.0, 1.0)
    attitude_noise_rad: float = _spec(0.0, 1.0)
    latency_s: float = _spec(0.0, 1.0)
    address: str = _spec(check=_host_port_problem)
    body_name: str = _spec()
    seed: int = _spec(0)


@dataclass(frozen=True)
class MavlinkParams:
    """The vehicle's MAVLink endpoint."""

    url: str = _spec(check=_mavlink_url_problem)
    sysid: int = _spec(1, 255)
    compid: int = _spec(1, 255)


@dataclass(frozen=True)
class TelemetryParams:
    """Stream rates in Hz (0 = off)."""

    attitude_hz: float = _spec(0.0, 1000.0)
    attitude_quaternion_hz: float = _spec(0.0, 1000.0)
    local_position_ned_hz: float = _spec(0.0, 1000.0)
    extended_sys_state_hz: float = _spec(0.0, 1000.0)
    sys_status_hz: float = _spec(0.0, 1000.0)
    heartbeat_hz: float = _spec(0.0, 1000.0)
    highres_imu_hz: float = _spec(0.0, 1000.0)


@dataclass(frozen=True)
class Px4Params:
    """PX4 parameters served over the MAVLink parameter protocol: PX4's names, units and ranges.

    The commander's (COM_*) and the firmware's of the airframe: the hover thrust it believes, the
    thrust model, the control allocator's rotor geometry (CA_*), the rate controller (MC_*) and
    the gyro filtering that feeds it (IMU_*), as in PX4's parameter definitions.
    """

    MPC_THR_HOVER: float = _spec(0.1, 0.8)
    COM_OF_LOSS_T: float = _spec(0.0, 60.0)
    COM_OBL_RC_ACT: int = _spec(choices=(4, 5))
    COM_DISARM_LAND: float = _spec(-1.0, 20.0)
    COM_DISARM_PRFLT: float = _spec(-1.0, 20.0)
    THR_MDL_FAC: float = _spec(0.0, 1.0)
    CA_ROTOR_COUNT: int = _spec(choices=(4,))
    CA_ROTOR0_PX: float = _spec(-100.0, 100.0)
    CA_ROTOR0_PY: float = _spec(-100.0, 100.0)
    CA_ROTOR0_KM: float = _spec(-1.0, 1.0)
    CA_ROTOR1_PX: float = _spec(-100.0, 100.0)
    CA_ROTOR1_PY: float = _spec(-100.0, 100.0)
    CA_ROTOR1_KM: float = _spec(-1.0, 1.0)
    CA_ROTOR2_PX: float = _spec(-100.0, 100.0)
    CA_ROTOR2_PY: float = _spec(-100.0, 100.0)
    CA_ROTOR2_KM: float = _spec(-1.0, 1.0)
    CA_ROTOR3_PX: float = _spec(-100.0, 100.0)
    CA_ROTOR3_PY: float = _spec(-100.0, 100.0)
    CA_ROTOR3_KM: float = _spec(-1.0, 1.0)
    MC_ROLLRATE_P: float = _spec(0.01, 0.5)
    MC_ROLLRATE_I: float = _spec(0.0)
    MC_ROLLRATE_D: float = _spec(0.0, 0.01)
    MC_ROLLRATE_FF: float = _spec(0.0)
    MC_ROLLRATE_K: float = _spec(0.01, 5.0)
    MC_RR_INT_LIM: float = _spec(0.0)
    MC_PITCHRATE_P: float = _spec(0.01, 0.6)
    MC_PITCHRATE_I: float = _spec(0.0)
    MC_PITCHRATE_D: float = _spec(0.0)
    MC_PITCHRATE_FF: float = _spec(0.0)
    MC_PITCHRATE_K: float = _spec(0.01, 5.0)
    MC_PR_INT_LIM: float = _spec(0.0)
    MC_YAWRATE_P: float = _spec(0.0, 0.6)
    MC_YAWRATE_I: float = _spec(0.0)
    MC_YAWRATE_D: float = _spec(0.0)
    MC_YAWRATE_FF: float = _spec(0.0)
    MC_YAWRATE_K: float = _spec(0.01, 5.0)
    MC_YR_INT_LIM: float = _spec(0.0)
    MC_YAW_TQ_CUTOFF: float = _spec(0.0, 10.0)
    IMU_GYRO_CUTOFF: float = _spec(0.0, 1000.0)
    IMU_DGYRO_CUTOFF: float = _spec(0.0, 1000.0)
    IMU_GYRO_RATEMAX: int = _spec(choices=(100, 250, 400, 800, 1000, 2000))


@dataclass(frozen=True)
class AutopilotParams:
    """The onboard controller flying AUTO.LAND / AUTO.LOITER, and the land detector."""

    land_speed_m_s: float = _spec(0.0, 5.0, lo_open=True)
    idle_thrust_norm: float = _spec(0.0, 0.5)
    landed_thrust_norm: float = _spec(0.0, 0.5)


@dataclass(frozen=True)
class FleetParams:
    """Several vehicles (`sim-vehicle --count`): their spawn grid on the floor, world NED."""

    spacing_m: float = _spec(0.0, 100.0, lo_open=True)


@dataclass(frozen=True)
class SimConfig:
    """The whole configuration, one dataclass per toml section."""

    vehicle: VehicleParams
    imu: ImuParams
    mag: MagParams
    baro: BaroParams
    hil: HilParams
    mocap: MocapParams
    mavlink: MavlinkParams
    telemetry: TelemetryParams
    px4: Px4Params
    autopilot: AutopilotParams
    fleet: FleetParams


_SECTIONS: dict[str, type] = typing.get_type_hints(SimConfig)


def _number(where: str, value: Any, want_int: bool) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (want_int and not isinstance(value, int)):
        kind = "an integer" if want_int else "a number"
        raise SimConfigError(f"{where}: expected {kind}, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise SimConfigError(f"{where}: expected a finite number, got {value!r}")
    return value if want_int else float(value)


def _in_range(where: str, value: Any, meta: dict[str, Any]) -> None:
    lo, hi, choices = meta["lo"], meta["hi"], meta["choices"]
    if choices is not None and value not in choices:
        raise SimConfigError(f"{where}: must be one of {list(choices)}, got {value!r}")
    if lo is not None and (value <= lo if meta["lo_open"] else value < lo):
        raise SimConfigError(f"{where}: must be {'>' if meta['lo_open'] else '>='} {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise SimConfigError(f"{where}: must be <= {hi}, got {value!r}")


def validate_value(section: str, key: str, value: Any) -> Any:
    """Check one value against its field's type and range; return it converted (float, int, tuple)."""
    where = f"[{section}] {key}"
    if section not in _SECTIONS:
        raise SimConfigError(f"[{section}]: unknown section")
    cls = _SECTIONS[section]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if key not in fields:
        raise SimConfigError(f"{where}: unknown key")
    hint = typing.get_type_hints(cls)[key]
    meta = fields[key].metadata
    if hint is str:
        if not isinstance(value, str) or not value:
            raise SimConfigError(f"{where}: expected a non-empty string, got {value!r}")
        problem = meta["check"](value) if meta["check"] else None
        if problem:
            raise SimConfigError(f"{where}: {problem}")
        return value
    if typing.get_origin(hint) is tuple:
        n = len(typing.get_args(hint))
        if not isinstance(value, (list, tuple)) or len(value) != n:
            raise SimConfigError(f"{where}: expected a list of {n} numbers, got {value!r}")
        items = tuple(_number(where, v, want_int=False) for v in value)
        for item in items:
            _in_range(where, item, meta)
        return items
    number = _number(where, value, want_int=hint is int)
    _in_range(where, number, meta)
    return number


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise SimConfigError(f"config file not found: {path}") from None
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise SimConfigError(f"{path}: cannot read config: {e}") from None


def _check_layout(data: dict[str, Any], where: str = "", sections: tuple[str, ...] | None = None) -> None:
    for section, table in data.items():
        if section not in _SECTIONS or (sections is not None and section not in sections):
            raise SimConfigError(f"{where}[{section}]: unknown section")
        if not isinstance(table, dict):
            raise SimConfigError(f"{where}[{section}]: expected a table, got {table!r}")
        for key, value in table.items():
            try:
                validate_value(section, key, value)
            except SimConfigError as e:
                raise SimConfigError(f"{where}{e}") from None


def _read_airframe(name_or_path: str) -> dict[str, Any]:
    """The sections of an airframe profile (sim_bridge.airframes), checked; errors name the file."""
    problem = _airframe_problem(name_or_path)
    if problem:
        raise SimConfigError(f"[vehicle] airframe: {problem}")
    path = airframes.path(name_or_path)
    data = _read_toml(path)
    where = f"{path.name}: "
    _check_layout(data, where, airframes.SECTIONS)
    for key in data.get("vehicle", {}):
        if key in airframes.SIMULATOR_KEYS:
            raise SimConfigError(f"{where}[vehicle] {key}: a simulator key, not an airframe's")
    return data


def _check_vehicle(v: VehicleParams) -> None:
    """Rules across keys of [vehicle]."""
    if v.rotor_idle_speed_rad_s >= v.rotor_max_speed_rad_s:
        raise SimConfigError(
            f"[vehicle] rotor_idle_speed_rad_s: must be below rotor_max_speed_rad_s = {v.rotor_max_speed_rad_s}, "
            f"got {v.rotor_idle_speed_rad_s}"
        )


def _check_hil(config: SimConfig) -> None:
    """A lockstep step is whole physics steps (PX4's clock follows them exactly)."""
    steps = config.vehicle.physics_rate_hz / config.hil.imu_rate_hz
    if abs(steps - round(steps)) > 1e-9:
        raise SimConfigError(
            f"[hil] imu_rate_hz: must divide [vehicle] physics_rate_hz = {config.vehicle.physics_rate_hz:g}, "
            f"got {config.hil.imu_rate_hz:g}"
        )


def load_config(
    user_path: str | Path | None = None, defaults_path: Path = DEFAULT_CONFIG_PATH, airframe: str | None = None
) -> SimConfig:
    """The repository defaults, then the airframe's profile, then the keys named in `user_path`.

    The airframe is `airframe` (a name in config/airframes/ or a .toml path; `--airframe`) if
    given, else `[vehicle] airframe` of the user file, else of the defaults.
    """
    merged = _read_toml(defaults_path)
    _check_layout(merged)
    user: dict[str, Any] = {}
    if user_path is not None:
        user = _read_toml(Path(user_path))
        _check_layout(user)
    name = airframe or user.get("vehicle", {}).get("airframe") or merged.get("vehicle", {}).get("airframe")
    if name is None:
        raise SimConfigError(f"[vehicle] airframe: missing in {defaults_path}")
    for layer in (_read_airframe(name), user):
        for section, table in layer.items():
            merged.setdefault(section, {}).update(table)
    merged["vehicle"]["airframe"] = name
    sections = {}
    for section, cls in _SECTIONS.items():
        table = merged.get(section, {})
        values = {}
        for f in dataclasses.fields(cls):
            if f.name not in table:
                raise SimConfigError(f"[{section}] {f.name}: missing in {defaults_path} and airframe {name}")
            values[f.name] = validate_value(section, f.name, table[f.name])
        sections[section] = cls(**values)
    _check_vehicle(sections["vehicle"])
    config = SimConfig(**sections)
    _check_hil(config)
    return config


def override(config: SimConfig, section: str, key: str, value: Any) -> SimConfig:
    """Return `config` with one validated value replaced (command-line options use this).

    Not `[vehicle] airframe`: a profile sets many keys, so it is chosen when loading (load_config).
    """
    if (section, key) == ("vehicle", "airframe"):
        raise SimConfigError("[vehicle] airframe: choose it with load_config(airframe=...) (--airframe), not override")
    checked = validate_value(section, key, value)
    config = dataclasses.replace(config, **{section: dataclasses.replace(getattr(config, section), **{key: checked})})
    _check_vehicle(config.vehicle)
    _check_hil(config)
    return config
