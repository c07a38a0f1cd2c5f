"""Several vehicles from one ground station: one `Runtime` per vehicle on one event loop.

Each vehicle has its own link, estimator, controller, admittance, switching and failsafes (its own
`Config` from `Config.fleet()`); vehicles with the same [link] url share one connection (a radio, one
UDP endpoint) and each obeys only its own sysid; the mocap stream is shared and demultiplexed by body name
(`mocap.demux`). The fleet starts, takes off, lands, resumes and kills them together; a vehicle that
fails does not stop the others from landing.
"""

from __future__ import annotations

import asyncio
from typing import Callable

from groundstation.config import Config, ConfigError
from groundstation.flightlog import FlightLog
from groundstation.link.factory import open_fleet_links
from groundstation.mocap.factory import open_fleet_adapters
from groundstation.runtime import Runtime
from groundstation.types import Mode

EventSink = Callable[[float, str], None]


def build(cfg: Config, link_kind: str = "mavlink", vehicle_url: str | None = None, mocap: str | None = None,
          log_stem: str | None = None, on_event: EventSink | None = None, log: bool = True,
          part_of_fleet: bool = False, relayed_mocap: bool = False) -> "Fleet":
    """The runtimes of every vehicle the config lists (one without [[vehicles]]), not started.
    `part_of_fleet`: these are some of a larger fleet's vehicles (a worker's, workers.py): named
    as in a fleet (events v<sysid>:, logs STEM-v<sysid>) however few."""
    single_threaded_blas()
    cfgs = cfg.fleet()
    several = part_of_fleet or len(cfgs) > 1
    if vehicle_url is not None and len(cfgs) > 1:
        raise ConfigError(f"--vehicle {vehicle_url!r} names one vehicle's link; a fleet's links come from [[vehicles]] url")
    links = open_fleet_links(cfgs, link_kind, vehicle_url)  # signs with [link] signing_key_file, if set
    adapters = open_fleet_adapters(cfgs, mocap, relayed_mocap)
    stem = log_stem or FlightLog.default_stem()
    runtimes = []
    for c, link, adapter in zip(cfgs, links, adapters):
        sink = on_event
        if on_event is not None and several:
            sink = (lambda sysid: lambda t, text: on_event(t, f"v{sysid}: {text}"))(c.vehicle.sysid)
        flight_log = None
        if log:
            flight_log = FlightLog(c.log.dir, f"{stem}-v{c.vehicle.sysid}" if several else stem)
        if flight_log is not None and hasattr(link, "on_frame"):
            link.on_frame = flight_log.mavlink  # the raw MAVLink stream, both directions, into the flight's .tlog
        runtimes.append(Runtime(c, link, adapter, flight_log, sink))
    return Fleet(runtimes)


def single_threaded_blas() -> None:
    """One BLAS thread in this process. The estimators' small matrix calls, 100 times a second per
    vehicle, keep OpenBLAS's worker threads awake spin-waiting for the next call: measured 40–100 %
    of a core for nothing (small matrices gain nothing from threads), which starved the simulator
    and the loop itself on a two-core machine. `OPENBLAS_NUM_THREADS=1` would work only before numpy
    is imported; threadpoolctl limits the libraries already loaded."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


class Fleet:
    def __init__(self, runtimes: list[Runtime]):
        self.runtimes = runtimes

    def __len__(self) -> int:
        return len(self.runtimes)

    async def start(self) -> None:
        await _all(rt.start() for rt in self.runtimes)

    async def takeoff(self) -> None:
        await _all(rt.takeoff() for rt in self.runtimes)

    async def land(self, timeout_s: float = 30.0) -> bool:
        return all(await asyncio.gather(*(rt.land(timeout_s) for rt in self.runtimes)))

    async def resume(self) -> None:
        await asyncio.gather(*(rt.resume() for rt in self.runtimes))

    async def kill(self) -> None:
        await asyncio.gather(*(rt.kill() for rt in self.runtimes))

    async def close(self) -> None:
        await asyncio.gather(*(rt.close() for rt in self.runtimes))

    @property
    def all_landed(self) -> bool:
        return all(rt.loop.mode == Mode.LANDED for rt in self.runtimes)

    @property
    def log_paths(self) -> list[str]:
        return [str(rt.log.path) for rt in self.runtimes if rt.log is not None]

    def snapshots(self) -> list[dict]:
        return [rt.snapshot() for rt in self.runtimes]


async def _all(coros) -> None:
    """Run all; when one fails, the others still finish (each vehicle's own sequence), then raise."""
    results = await asyncio.gather(*coros, return_exceptions=True)
    for result in results:
        if isinstance(result, BaseException):
            raise result
