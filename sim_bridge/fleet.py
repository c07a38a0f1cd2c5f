"""Several simulated vehicles in one process: a part (or all) of a fleet, on one shared runner.

Vehicle number k (1-based, over the whole fleet of T vehicles, which several processes may share:
e.g. 4 processes x 16 with first = 1, 17, 33, 49 and T = 64) gets, from the one configuration:

- sysid = configured sysid + (k - 1); MAVLink URL = the configured URL with its port + (k - 1);
- mocap body name = the configured one when T == 1, else its trailing digits replaced by k
  ("quad1" -> "quad1", "quad2", ...; a name without trailing digits gets k appended); all bodies go
  to the one configured mocap address (one stream, as a real system's); mocap and IMU noise seeds
  + (k - 1); every vehicle flies the one airframe;
- hand port = port + (k - 1) (0 stays 0: a free port each); truth log FILE when T == 1, else
  FILE's stem + "_k" + its suffix;
- spawn position on a square grid of ceil(sqrt(T)) columns, `[fleet] spacing_m` apart, centred on
  the world origin, vehicle k at index k - 1 row-major (x north = row, y east = column): where it
  stands depends on k and T only, not on how the fleet is split across processes;
- the scenario if k is in `scenario_on` (default: every vehicle), (k - 1) x `stagger_s` later.

`Fleet` drives its vehicles with one `Runner` (vehicle.py): one physics task, one telemetry
scheduler and one mocap clock for all, however many there are.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from sim_bridge.params import SimConfig, SimConfigError, override
from sim_bridge.scenario import Scenario

MAX_SYSID = 255
MAX_PORT = 65535


def grid_position(k: int, fleet_size: int, spacing_m: float) -> tuple[float, float, float]:
    """Spawn point (world NED, on the floor) of vehicle k of a fleet of fleet_size."""
    columns = math.isqrt(fleet_size - 1) + 1  # ceil(sqrt(T))
    rows = -(-fleet_size // columns)
    row, column = divmod(k - 1, columns)
    return ((row - (rows - 1) / 2.0) * spacing_m, (column - (columns - 1) / 2.0) * spacing_m, 0.0)


def body_name(base: str, k: int, fleet_size: int) -> str:
    """The mocap body name of vehicle k: `base` for a single vehicle, else base's digits -> k."""
    if fleet_size == 1:
        return base
    return re.sub(r"\d+$", "", base) + str(k)


def _split_port(what: str, address: str) -> tuple[str, int]:
    head, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise SimConfigError(f"{what} {address!r}: expected HOST:PORT")
    return head, int(port)


def shifted_address(what: str, address: str, offset: int) -> str:
    """`address` (…:PORT, a URL or HOST:PORT) with PORT + offset; port 0 (any free port) stays 0."""
    head, port = _split_port(what, address)
    if port == 0:
        return address
    if port + offset > MAX_PORT:
        raise SimConfigError(f"{what} {address!r}: port {port} + {offset} = {port + offset} is beyond {MAX_PORT}")
    return f"{head}:{port + offset}"


def truth_log_path(path: str | Path, k: int, fleet_size: int) -> Path:
    """FILE for a single vehicle, else FILE's stem + _k + suffix (truth.csv -> truth_3.csv)."""
    path = Path(path)
    return path if fleet_size == 1 else path.with_name(f"{path.stem}_{k}{path.suffix}")


def parse_vehicle_list(text: str) -> list[int]:
    """`--scenario-on 1,3,4` -> [1, 3, 4]; SimConfigError for anything but positive integers."""
    numbers = []
    for item in text.split(","):
        item = item.strip()
        if not item.isdigit() or int(item) < 1:
            raise SimConfigError(f"--scenario-on {text!r}: expected comma-separated vehicle numbers (1, 2, ...)")
        numbers.append(int(item))
    return numbers


def vehicle_config(config: SimConfig, k: int, fleet_size: int) -> SimConfig:
    """The configuration of vehicle k: sysid, MAVLink port, body name and noise seeds shifted by k - 1."""
    offset = k - 1
    if offset == 0 and fleet_size == 1:
        return config
    sysid = config.mavlink.sysid + offset
    if sysid > MAX_SYSID:
        raise SimConfigError(f"vehicle {k}: sysid {config.mavlink.sysid} + {offset} = {sysid} is beyond {MAX_SYSID}")
    c = override(config, "mavlink", "sysid", sysid)
    c = override(c, "mavlink", "url", shifted_address("[mavlink] url", config.mavlink.url, offset))
    c = override(c, "mocap", "body_name", body_name(config.mocap.body_name, k, fleet_size))
    c = override(c, "imu", "seed", config.imu.seed + offset)
    return override(c, "mocap", "seed", config.mocap.seed + offset)


class Fleet:
    """Vehicles first .. first + count - 1 of a fleet of fleet_size, driven by one runner."""

    def __init__(
        self,
        config: SimConfig,
        scenario: Scenario | None = None,
        *,
        count: int = 1,
        first: int = 1,
        fleet_size: int | None = None,
        scenario_on: Iterable[int] | None = None,
        stagger_s: float = 0.0,
        truth_log: str | Path | None = None,
        hand: str | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        from sim_bridge.vehicle import SimVehicle  # pymavlink's import is paid only when a fleet is made

        check_layout(config, count, first, fleet_size, scenario, scenario_on, stagger_s, hand)
        self.config = config
        self.count, self.first = count, first
        self.fleet_size = first + count - 1 if fleet_size is None else fleet_size
        self.scenario = scenario
        self.scenario_on = None if scenario_on is None else sorted(set(scenario_on))
        self.stagger_s = stagger_s
        self.numbers = list(range(first, first + count))
        self.vehicles: list[SimVehicle] = []
        for k in self.numbers:
            pushed = scenario is not None and (self.scenario_on is None or k in self.scenario_on)
            vehicle = SimVehicle(
                vehicle_config(config, k, self.fleet_size),
                scenario if pushed else None,
                truth_log_path(truth_log, k, self.fleet_size) if truth_log is not None else None,
                hand_address=shifted_address("--hand", hand, k - 1) if hand is not None else None,
                spawn_ned_m=grid_position(k, self.fleet_size, config.fleet.spacing_m),
                scenario_delay_s=(k - 1) * stagger_s,
            )
            vehicle.signing_key = signing_key
            self.vehicles.append(vehicle)
        # Pose servers (sim_bridge.mocap_servers) serving every body of this process: set before start().
        self.pose_servers: list[Any] = []
        self._runner = None

    @property
    def body_names(self) -> list[str]:
        return [v.body_name for v in self.vehicles]

    @property
    def runner(self):
        return self._runner

    async def start(self) -> None:
        """Open every vehicle's sockets and start the shared tasks; t_sim = 0 now, for all."""
        from sim_bridge.vehicle import Runner

        runner = Runner(self.vehicles, self.pose_servers, self.config.mocap.address)
        await runner.start()
        self._runner = runner

    async def stop(self) -> None:
        if self._runner is not None:
            runner, self._runner = self._runner, None
            await runner.stop()

    async def __aenter__(self) -> Fleet:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()


def check_layout(
    config: SimConfig,
    count: int,
    first: int,
    fleet_size: int | None,
    scenario: Scenario | None = None,
    scenario_on: Sequence[int] | Iterable[int] | None = None,
    stagger_s: float = 0.0,
    hand: str | None = None,
) -> None:
    """SimConfigError (one line) for a fleet layout that cannot be: numbers, ids or ports out of range."""
    if count < 1:
        raise SimConfigError(f"--count must be >= 1, got {count}")
    if first < 1:
        raise SimConfigError(f"--first must be >= 1, got {first}")
    last = first + count - 1
    size = last if fleet_size is None else fleet_size
    if size < 1:
        raise SimConfigError(f"--fleet-size must be >= 1, got {size}")
    if last > size:
        raise SimConfigError(f"--first {first} + --count {count} - 1 = {last} is beyond --fleet-size {size}")
    if config.mavlink.sysid + last - 1 > MAX_SYSID:
        raise SimConfigError(
            f"vehicle {last}: sysid {config.mavlink.sysid} + {last - 1} = {config.mavlink.sysid + last - 1} is beyond {MAX_SYSID}"
        )
    shifted_address("--mavlink", config.mavlink.url, last - 1)
    if hand is not None:
        shifted_address("--hand", hand, last - 1)
    if scenario_on is not None:
        if scenario is None:
            raise SimConfigError("--scenario-on needs --scenario")
        outside = [k for k in scenario_on if not 1 <= k <= size]
        if outside:
            raise SimConfigError(f"--scenario-on {outside[0]}: not a vehicle of the fleet 1..{size}")
    if not math.isfinite(stagger_s) or stagger_s < 0.0:
        raise SimConfigError(f"--stagger must be >= 0, got {stagger_s}")
    if stagger_s and scenario is None:
        raise SimConfigError("--stagger needs --scenario")
