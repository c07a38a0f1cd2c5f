"""Typed, validated configuration.

`config/default.toml` holds every value; a user file overrides only the keys it names, and
`--set section.key=value` overrides single keys after that. The schema (types and ranges) lives here,
so a wrong key, type or range is caught before anything flies, as one line that names it.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, get_type_hints

DEFAULT_PATH = Path(__file__).resolve().parents[1] / "config" / "default.toml"


class ConfigError(ValueError):
    """A configuration problem, described in one line that names the key."""


def _range(lo: float | None = None, hi: float | None = None, *, open_lo: bool = False, one_for_all: bool = False):
    """Range metadata; `one_for_all`: a Vec3 key that also takes one number for all three axes."""
    return field(metadata={"lo": lo, "hi": hi, "open_lo": open_lo, "one_for_all": one_for_all})


Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class VehicleConfig:
    sysid: int = _range(1, 255)
    compid: int = _range(0, 255)
    mass_kg: float = _range(0.0, 100.0, open_lo=True)
    inertia_kg_m2: Vec3 = _range(0.0, 10.0, open_lo=True)
    hover_thrust: float = _range(0.05, 0.95)
    motor_time_constant_s: float = _range(0.0, 1.0, open_lo=True)
    rate_time_constant_s: Vec3 = _range(0.0, 1.0, open_lo=True, one_for_all=True)  # T2 per body FRD axis
    command_delay_s: float = _range(0.0, 0.2)  # dead time from a command sent to the vehicle's response
    drag_ns_per_m: Vec3 = _range(0.0, 100.0)  # the vehicle's own linear drag per world NED axis


@dataclass(frozen=True)
class ControllerConfig:
    position_time_constant_s: float = _range(0.05, 10.0)
    position_damping_ratio: float = _range(0.1, 3.0)
    attitude_time_constant_s: float = _range(0.01, 2.0)
    yaw_time_constant_s: float = _range(0.05, 10.0)
    max_tilt_deg: float = _range(1.0, 60.0)
    max_body_rate_rad_s: Vec3 = _range(0.1, 20.0)
    thrust_min: float = _range(0.0, 1.0)
    thrust_max: float = _range(0.0, 1.0)
    feedforward: bool = field()
    force_compensation: bool = field()
    torque_compensation_time_constant_s: float = _range(0.05, 100.0)
    torque_compensation_max_rad_s: float = _range(0.0, 2.0)
    jerk_feedforward: str = field()  # JERK_FEEDFORWARD_MODES; control/command_jerk.py
    jerk_feedforward_filter_s: float = _range(0.0, 1.0, open_lo=True)
    rate_hz: float = _range(50.0, 1000.0)


@dataclass(frozen=True)
class EstimatorConfig:
    position_noise_m: float = _range(0.0, 1.0, open_lo=True)
    attitude_noise_rad: float = _range(0.0, 1.0, open_lo=True)
    accel_noise_m_s2: float = _range(0.0, 100.0, open_lo=True)
    angular_accel_noise_rad_s2: float = _range(0.0, 1000.0, open_lo=True)
    force_noise_n_per_sqrt_s: float = _range(0.0, 1000.0, open_lo=True)
    torque_noise_nm_per_sqrt_s: float = _range(0.0, 100.0, open_lo=True)
    sigma_alpha: float = _range(1e-4, 1.0)
    sigma_beta: float = _range(0.0, 10.0)
    sigma_kappa: float = _range(-17.0, 100.0)
    imu_fusion: bool = field()
    accel_meas_noise_m_s2: Vec3 = _range(0.0, 100.0, open_lo=True, one_for_all=True)  # per body FRD axis


@dataclass(frozen=True)
class AdmittanceConfig:
    mass_kg: Vec3 = _range(0.0, 100.0, open_lo=True)
    damping_ns_per_m: Vec3 = _range(0.0, 1000.0)
    stiffness_n_per_m: Vec3 = _range(0.0, 1000.0)
    brake_time_s: float = _range(0.01, 10.0)
    cross_axis_ratio: float = _range(0.0, 0.4)


@dataclass(frozen=True)
class YawConfig:
    admittance: bool = field()
    inertia_kg_m2: float = _range(0.0, 10.0, open_lo=True)
    damping_nms_per_rad: float = _range(0.0, 10.0, open_lo=True)
    threshold_nm: float = _range(0.0, 10.0, open_lo=True)
    dwell_s: float = _range(0.0, 10.0)


TRAJECTORY_KINDS = ("none", "circle", "figure8", "waypoints")


@dataclass(frozen=True)
class TrajectoryConfig:
    kind: str = field()
    radius_m: float = _range(0.01, 10.0)
    length_m: float = _range(0.01, 20.0)
    width_m: float = _range(0.0, 20.0)
    period_s: float = _range(1.0, 600.0)
    ramp_s: float = _range(0.0, 60.0)
    waypoints: tuple = field()  # ((t_s, north_m, east_m, down_m), ...) after the start, relative to the hold point


@dataclass(frozen=True)
class SwitchingConfig:
    threshold_n: float = _range(0.0, 100.0, open_lo=True)
    dwell_s: float = _range(0.0, 10.0)


@dataclass(frozen=True)
class MissionConfig:
    takeoff_height_m: float = _range(0.2, 50.0)
    takeoff_speed_m_s: float = _range(0.05, 5.0)
    land_speed_m_s: float = _range(0.05, 3.0)
    calibration_s: float = _range(0.0, 30.0)
    min_height_m: float = _range(0.0, 50.0)
    offboard_timeout_s: float = _range(1.0, 120.0)
    identify: bool = field()
    identify_move_ned_m: Vec3 = _range(-2.0, 2.0)
    identify_yaw_rad: float = _range(-1.0, 1.0)


@dataclass(frozen=True)
class SafetyConfig:
    mocap_coast_s: float = _range(0.0, 1.0)
    mocap_loss_action: str = field()
    max_pose_age_s: float = _range(0.0, 1.0, open_lo=True)
    max_speed_m_s: float = _range(0.1, 100.0)
    link_lost_s: float = _range(0.1, 30.0)
    geofence_min_ned_m: Vec3 = _range(-1000.0, 1000.0)
    geofence_max_ned_m: Vec3 = _range(-1000.0, 1000.0)
    wall_decel_m_s2: float = _range(0.1, 20.0)
    max_ref_speed_m_s: float = _range(0.05, 20.0)
    max_ref_accel_m_s2: float = _range(0.1, 50.0)
    max_force_n: float = _range(0.1, 100.0)
    max_nis: float = _range(1.0, 1e6)
    outlier_window_s: float = _range(0.05, 10.0)
    outlier_fraction: float = _range(0.0, 1.0, open_lo=True)
    estimator_hold_s: float = _range(0.0, 10.0)
    runaway_wall_s: float = _range(0.0, 60.0)
    runaway_outlier_fraction: float = _range(0.0, 1.0, open_lo=True)
    max_interaction_s: float = _range(1.0, 3600.0)


MOCAP_LOSS_ACTIONS = ("px4_land", "offboard_land")
JERK_FEEDFORWARD_MODES = ("auto", "on", "off")


@dataclass(frozen=True)
class LinkConfig:
    url: str = field()
    gcs_sysid: int = _range(1, 255)
    gcs_compid: int = _range(0, 255)
    heartbeat_timeout_s: float = _range(0.1, 120.0)
    forward_odometry: bool = field()
    telemetry_hz: float = _range(0.0, 1000.0)
    imu_hz: float = _range(1.0, 1000.0)
    signing_key_file: str = field()  # "" = no MAVLink 2 signing

    def __post_init__(self) -> None:
        if self.signing_key_file:  # missing, not 32 bytes, group/world-accessible: one line, before anything flies
            from groundstation.link.signing import read_key

            read_key(self.signing_key_file)


@dataclass(frozen=True)
class MocapConfig:
    kind: str = field()
    address: str = field()
    body_name: str = field()
    up_axis: str = field()
    qualisys_latency_s: float = _range(0.0, 1.0)
    natnet_local_address: str = field()
    natnet_multicast_group: str = field()


@dataclass(frozen=True)
class LogConfig:
    dir: str = field()


@dataclass(frozen=True)
class HostConfig:
    cpu_latency_us: int = _range(-1, 100000)  # -1 = leave the CPUs' idle states alone; host.py
    realtime_priority: int = _range(0, 99)  # SCHED_FIFO priority of the daemon and its workers; 0 = normal; host.py


@dataclass(frozen=True)
class FleetEntry:
    """One `[[vehicles]]` entry: the keys that differ from the sections above for that vehicle."""

    sysid: int  # [vehicle] sysid
    body_name: str  # [mocap] body_name
    url: str  # [link] url; "" = the one in [link] (a link shared with the other vehicles)
    overrides: tuple[tuple[str, Any], ...] = ()  # ("section.key", value) of its `set` table


@dataclass(frozen=True)
class Config:
    vehicle: VehicleConfig
    controller: ControllerConfig
    estimator: EstimatorConfig
    admittance: AdmittanceConfig
    trajectory: TrajectoryConfig
    switching: SwitchingConfig
    yaw: YawConfig
    mission: MissionConfig
    safety: SafetyConfig
    link: LinkConfig
    mocap: MocapConfig
    log: LogConfig
    host: HostConfig
    vehicles: tuple[FleetEntry, ...] = ()  # [[vehicles]]: empty = the one vehicle of the sections above
    # "section.key" -> where its value came from (a file, --set, [[vehicles]] set), for the keys that
    # did not keep their default; the daemon says where e.g. the mass it flies with came from
    origins: dict = field(default_factory=dict, compare=False, repr=False)

    def origin(self, key: str) -> str:
        """Where the value of "section.key" came from: a user's file, --set, or the defaults."""
        return self.origins.get(key, f"the defaults ({DEFAULT_PATH.name})")

    def user_set(self, key: str) -> bool:
        """Whether "section.key" was written by the user (a file, --set, a fleet entry), not defaulted."""
        return key in self.origins

    def replace(self, section: str, **values: Any) -> "Config":
        """A copy with some keys of one section changed (validated like a file)."""
        out = _build(_merge(_data(self), {section: values}, "--set"), "--set")
        out.origins.update(self.origins)
        out.origins.update({f"{section}.{k}": "--set" for k in values})
        return out

    def fleet(self, source: str = "") -> list["Config"]:
        """One config per vehicle: the sections above with each `[[vehicles]]` entry's keys applied
        (each without [[vehicles]]); just [self] when there are none."""
        if not self.vehicles:
            return [self]
        base = _data(self)
        base.pop("vehicles")
        out = []
        for i, entry in enumerate(self.vehicles, 1):
            where = f"{source}{': ' if source else ''}[[vehicles]] #{i} (sysid {entry.sysid})"
            data = _merge(base, {"vehicle": {"sysid": entry.sysid}, "mocap": {"body_name": entry.body_name},
                                 "link": {"url": entry.url or self.link.url}}, where)
            for key, value in entry.overrides:
                section, _, name = key.partition(".")
                data = _merge(data, {section: {name: value}}, f"{where} set")
            vehicle_cfg = _build(data, where)
            vehicle_cfg.origins.update(self.origins)
            vehicle_cfg.origins.update({key: f"{where} set" for key, _ in entry.overrides})
            out.append(vehicle_cfg)
        return out

    def with_fleet(self, count: int) -> "Config":
        """`count` vehicles numbered k = 1..count as the simulated fleet numbers them: sysid k,
        mocap body "quad<k>" (the [mocap] body_name's trailing digits replaced by k), link port
        [link] url's port + k − 1; `count` = 1 leaves the config as it is."""
        if count < 1 or count > 255:
            raise ConfigError(f"--vehicles {count}: expected 1..255")
        if count == 1:
            return self
        scheme, sep, rest = self.link.url.rpartition(":")
        if not sep or not rest.isdigit():
            raise ConfigError(f"--vehicles {count}: [link] url = {self.link.url!r} has no port to count up from")
        stem = self.mocap.body_name.rstrip("0123456789") or self.mocap.body_name
        if int(rest) + count - 1 > 65535:
            raise ConfigError(f"--vehicles {count}: [link] url port {rest} + {count - 1} is beyond 65535")
        entries = tuple(FleetEntry(self.vehicle.sysid + k - 1, f"{stem}{k}", f"{scheme}:{int(rest) + k - 1}")
                        for k in range(1, count + 1))
        cfg = dataclasses.replace(self, vehicles=entries)
        _check_fleet(cfg, f"--vehicles {count}")
        return cfg


MOCAP_KINDS = ("sim", "qualisys", "natnet", "libmotioncapture", "vehicle")
MOCAP_UP_AXES = ("auto", "y", "z")


def load(path: str | Path | None = None, overrides: Iterable[str] = ()) -> Config:
    """The default config, overridden by the file at `path`, then by `section.key=value` strings."""
    data = _read(DEFAULT_PATH)
    origins = {}
    if path is not None:
        user = _read(Path(path))
        data = _merge(data, user, str(path))
        origins.update(_keys_of(user, str(path)))
    for item in overrides:
        new = _parse_override(item)
        data = _merge(data, new, "--set")
        origins.update(_keys_of(new, "--set"))
    cfg = _build(data, str(path) if path else str(DEFAULT_PATH))
    cfg.origins.update(origins)
    return cfg


def overridden(cfg: Config, path: str | Path | None = None, overrides: Iterable[str] = ()) -> Config:
    """`cfg` (a recorded one, say) with the keys of the file at `path`, then `section.key=value`
    strings, applied and validated as load() does them."""
    data, origins = _data(cfg), dict(cfg.origins)
    if path is not None:
        user = _read(Path(path))
        data = _merge(data, user, str(path))
        origins.update(_keys_of(user, str(path)))
    for item in overrides:
        new = _parse_override(item)
        data = _merge(data, new, "--set")
        origins.update(_keys_of(new, "--set"))
    out = _build(data, str(path) if path else "--set")
    out.origins.update(origins)
    return out


def override_keys(path: str | Path | None = None, overrides: Iterable[str] = ()) -> frozenset[str]:
    """The "section.key"s the file at `path` and the `section.key=value` strings name."""
    keys = set(_keys_of(_read(Path(path)), str(path))) if path is not None else set()
    for item in overrides:
        keys.update(_keys_of(_parse_override(item), "--set"))
    return frozenset(keys)


def as_data(cfg: Config) -> dict:
    """The config as the nested dict a file gives ([[vehicles]] as FleetEntry values): what
    from_data reads back."""
    return _data(cfg)


def from_data(data: dict, source: str) -> Config:
    """A config from the nested dict as_data gives, over the defaults (a key it lacks keeps its
    default: a config recorded before that key existed), validated as a file is."""
    return _build(_merge(_read(DEFAULT_PATH), data, source), source)


def _keys_of(data: dict, source: str) -> dict:
    return {f"{section}.{key}": source for section, values in data.items() if isinstance(values, dict)
            for key in values}


def _read(path: Path) -> dict:
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def _data(cfg: Config) -> dict:
    """The config as the nested dict a file gives (the inverse of _build)."""
    data = {f.name: dataclasses.asdict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)
            if f.name not in ("vehicles", "origins")}
    data["vehicles"] = list(cfg.vehicles)
    return data


def _parse_override(item: str, source: str = "--set") -> dict:
    key, sep, raw = item.partition("=")
    section, dot, name = key.strip().partition(".")
    if not sep or not dot or not section or not name:
        raise ConfigError(f"{source} {item!r}: expected section.key=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # bare words are strings, e.g. --set mocap.kind=sim
    return {section: {name: value}}


def _merge(base: dict, new: dict, source: str) -> dict:
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    for section, values in new.items():
        if section == "vehicles":
            out["vehicles"] = values
            continue
        if section not in out:
            raise ConfigError(f"{source}: unknown section [{section}] (known: {', '.join(out)})")
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: [{section}] must be a table of keys")
        for key, value in values.items():
            if key not in out[section]:
                raise ConfigError(f"{source}: unknown key [{section}] {key}")
            out[section][key] = value
    return out


def _build(data: dict, source: str) -> Config:
    sections = {}
    for sec_field in dataclasses.fields(Config):
        if sec_field.name == "vehicles":
            sections["vehicles"] = _fleet_entries(data.get("vehicles", []), source)
            continue
        if sec_field.name == "origins":
            continue
        cls = get_type_hints(Config)[sec_field.name]
        values = data.get(sec_field.name, {})
        kwargs = {}
        hints = get_type_hints(cls)
        for f in dataclasses.fields(cls):
            where = f"{source}: [{sec_field.name}] {f.name}"
            if f.name not in values:
                raise ConfigError(f"{where}: missing")
            kwargs[f.name] = _check(values[f.name], hints[f.name], f.metadata, where)
        unknown = set(values) - set(kwargs)
        if unknown:
            raise ConfigError(f"{source}: unknown key [{sec_field.name}] {sorted(unknown)[0]}")
        sections[sec_field.name] = cls(**kwargs)
    cfg = Config(**sections)
    _cross_check(cfg)
    _check_fleet(cfg, source)
    return cfg


FLEET_KEYS = {"sysid": int, "body_name": str, "url": str, "set": dict}


def _fleet_entries(items: Any, source: str) -> tuple[FleetEntry, ...]:
    if not isinstance(items, list):
        raise ConfigError(f"{source}: vehicles must be an array of tables ([[vehicles]])")
    entries = []
    for i, item in enumerate(items, 1):
        if isinstance(item, FleetEntry):  # from Config.replace: already checked
            entries.append(item)
            continue
        where = f"{source}: [[vehicles]] #{i}"
        if not isinstance(item, dict):
            raise ConfigError(f"{where}: expected a table")
        for key, value in item.items():
            if key not in FLEET_KEYS:
                raise ConfigError(f"{where}: unknown key {key!r} (known: {', '.join(FLEET_KEYS)})")
            if not isinstance(value, FLEET_KEYS[key]) or isinstance(value, bool):
                raise ConfigError(f"{where} {key} = {value!r}: expected {FLEET_KEYS[key].__name__}")
        for key in ("sysid", "body_name"):
            if key not in item:
                raise ConfigError(f"{where}: {key} missing")
        for key in item.get("set", {}):
            section, dot, name = key.partition(".")
            if not dot or section in ("vehicles",) or (section, name) in (("vehicle", "sysid"),
                                                                          ("mocap", "body_name"), ("link", "url")):
                raise ConfigError(f"{where} set: {key!r}: expected section.key, not sysid, body_name or url "
                                  "(those are keys of the entry itself)")
        entries.append(FleetEntry(item["sysid"], item["body_name"], item.get("url", ""),
                                  tuple(item.get("set", {}).items())))
    return tuple(entries)


def _check_fleet(cfg: Config, source: str = "") -> None:
    """Distinct sysids and bodies; every vehicle's own config valid (so errors come before flight)."""
    if not cfg.vehicles:
        return
    for attr in ("sysid", "body_name"):
        seen: dict = {}
        for i, entry in enumerate(cfg.vehicles, 1):
            value = getattr(entry, attr)
            if value in seen:
                raise ConfigError(f"{source}: [[vehicles]] #{i}: {attr} = {value!r} is also vehicle #{seen[value]}'s")
            seen[value] = i
    cfg.fleet(source)


def _check(value: Any, kind: Any, meta: dict, where: str) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r}: expected true or false")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {value!r}: expected a string")
        return value
    if kind is tuple:  # [trajectory] waypoints: rows of (t_s, north_m, east_m, down_m), times increasing
        if not isinstance(value, (list, tuple)) or not all(isinstance(r, (list, tuple)) and len(r) == 4 for r in value):
            raise ConfigError(f"{where} = {value!r}: expected a list of [t_s, north_m, east_m, down_m] rows")
        rows = tuple(tuple(_check_float(v, {}, where) for v in r) for r in value)
        if any(b[0] <= a[0] for a, b in zip(((0.0,),) + rows, rows)):
            raise ConfigError(f"{where}: the times must increase from 0")
        return rows
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} = {value!r}: expected an integer")
        _check_range(value, meta, where)
        return value
    if kind is float:
        return _check_float(value, meta, where)
    # Vec3
    if meta.get("one_for_all") and isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value] * 3
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ConfigError(f"{where} = {value!r}: expected a list of 3 numbers (x, y, z)")
    return tuple(_check_float(v, meta, where) for v in value)


def _check_float(value: Any, meta: dict, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} = {value!r}: expected a number")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{where} = {value!r}: must be finite")
    _check_range(value, meta, where)
    return value


def _check_range(value: float, meta: dict, where: str) -> None:
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value <= lo if meta.get("open_lo") else value < lo):
        raise ConfigError(f"{where} = {value!r}: must be {'>' if meta.get('open_lo') else '>='} {lo}")
    if hi is not None and value > hi:
        raise ConfigError(f"{where} = {value!r}: must be <= {hi}")


def _cross_check(cfg: Config) -> None:
    c = cfg.controller
    if c.thrust_min >= c.thrust_max:
        raise ConfigError(f"[controller] thrust_min = {c.thrust_min} must be below thrust_max = {c.thrust_max}")
    if not c.thrust_min < cfg.vehicle.hover_thrust < c.thrust_max:
        raise ConfigError(f"[vehicle] hover_thrust = {cfg.vehicle.hover_thrust} must lie between the controller's thrust limits")
    if c.jerk_feedforward not in JERK_FEEDFORWARD_MODES:
        raise ConfigError(f"[controller] jerk_feedforward = {c.jerk_feedforward!r}: expected one of {', '.join(JERK_FEEDFORWARD_MODES)}")
    if cfg.trajectory.kind not in TRAJECTORY_KINDS:
        raise ConfigError(f"[trajectory] kind = {cfg.trajectory.kind!r}: expected one of {', '.join(TRAJECTORY_KINDS)}")
    if cfg.trajectory.kind == "waypoints" and not cfg.trajectory.waypoints:
        raise ConfigError("[trajectory] waypoints: kind = \"waypoints\" needs at least one [t_s, north_m, east_m, down_m]")
    if cfg.mocap.kind not in MOCAP_KINDS:
        raise ConfigError(f"[mocap] kind = {cfg.mocap.kind!r}: expected one of {', '.join(MOCAP_KINDS)}")
    _check_mocap(cfg.mocap)
    sf = cfg.safety
    if sf.mocap_loss_action not in MOCAP_LOSS_ACTIONS:
        raise ConfigError(f"[safety] mocap_loss_action = {sf.mocap_loss_action!r}: expected one of {', '.join(MOCAP_LOSS_ACTIONS)}")
    if any(lo >= hi for lo, hi in zip(sf.geofence_min_ned_m, sf.geofence_max_ned_m)):
        raise ConfigError(f"[safety] geofence_min_ned_m = {list(sf.geofence_min_ned_m)} must be below geofence_max_ned_m = {list(sf.geofence_max_ned_m)} on every axis")
    if sf.max_force_n <= cfg.switching.threshold_n:
        raise ConfigError(f"[safety] max_force_n = {sf.max_force_n} must be above [switching] threshold_n = {cfg.switching.threshold_n}")
    if cfg.mission.min_height_m >= cfg.mission.takeoff_height_m:
        raise ConfigError(f"[mission] min_height_m = {cfg.mission.min_height_m} must be below takeoff_height_m")


def _check_mocap(m: MocapConfig) -> None:
    if m.up_axis not in MOCAP_UP_AXES:
        raise ConfigError(f"[mocap] up_axis = {m.up_axis!r}: expected one of {', '.join(MOCAP_UP_AXES)}")
    try:
        ipaddress.IPv4Address(m.natnet_local_address)
    except ValueError:
        raise ConfigError(f"[mocap] natnet_local_address = {m.natnet_local_address!r}: expected an IPv4 address") from None
    if m.natnet_multicast_group:
        try:
            multicast = ipaddress.IPv4Address(m.natnet_multicast_group).is_multicast
        except ValueError:
            multicast = False
        if not multicast:
            raise ConfigError(f"[mocap] natnet_multicast_group = {m.natnet_multicast_group!r}: expected an IPv4 "
                              "multicast address (224.0.0.0/4), or \"\" for unicast")
