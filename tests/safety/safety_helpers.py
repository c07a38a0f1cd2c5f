"""Helpers for the security and robustness tests: keys, an in-process signed ground station +
simulated vehicle pair on free loopback UDP ports, forged frames, and per-socket kernel drops."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"  # before pymavlink's mavutil is imported
from pymavlink import mavutil  # noqa: E402

from groundstation import config as gs_config  # noqa: E402
from groundstation.link.mavlink import MavlinkLink  # noqa: E402
from groundstation.link.signing import write_new_key  # noqa: E402
from procs import free_udp_port  # noqa: E402
from sim_bridge.params import load_config, override  # noqa: E402
from sim_bridge.vehicle import SimVehicle  # noqa: E402

mavlink = mavutil.mavlink
SIGNING_EPOCH_UNIX_S = 1420070400  # MAVLink signing timestamps: 10 µs units since 2015-01-01
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def new_key(directory: Path, name: str = "signing.key") -> Path:
    path = directory / name
    write_new_key(str(path))
    return path


def signing_now() -> int:
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


def packer(src_system: int, src_component: int, key: bytes | None = None, link_id: int = 0,
           timestamp: int | None = None) -> mavlink.MAVLink:
    """A bare pymavlink encoder (no socket); signs with `key` when given."""
    mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_now() if timestamp is None else timestamp
    return mav


def arm_command(target_system: int = 1, arm: bool = True) -> mavlink.MAVLink_command_long_message:
    return mavlink.MAVLink_command_long_message(target_system, 1, ARM, 0, 1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0)


def forged_high_timestamp_frames(msg, src_system: int, src_component: int, ahead_s: float = 3e7) -> list[bytes]:
    """`msg` claiming to come from (src_system, src_component) on every link id, with a timestamp
    `ahead_s` (about a year) in the future and a signature made with a random key: what an attacker
    without the key can send to poison pymavlink's stream timestamps."""
    high = signing_now() + int(ahead_s * 100_000)
    return [msg.pack(packer(src_system, src_component, os.urandom(32), link_id, high)) for link_id in range(256)]


class Pair:
    """The real ground-station link (MavlinkLink) and a SimVehicle in this event loop, over UDP."""

    def __init__(self, tmp: Path, gs_key: Path | None, sim_key: Path | None, sysid: int = 1):
        self.gs_port = free_udp_port()
        cfg = gs_config.load(overrides=["link.heartbeat_timeout_s=3.0"])
        if gs_key is not None:
            cfg = cfg.replace("link", signing_key_file=str(gs_key))
        self.gs_cfg = cfg
        sim_cfg = override(load_config(), "mavlink", "url", f"udpout:127.0.0.1:{self.gs_port}")
        sim_cfg = override(sim_cfg, "mocap", "address", f"127.0.0.1:{free_udp_port()}")
        self.sim_cfg = override(sim_cfg, "mavlink", "sysid", sysid)
        self.sim_key = sim_key.read_bytes() if sim_key is not None else None
        self.link: MavlinkLink | None = None
        self.vehicle: SimVehicle | None = None
        self.extra: list[SimVehicle] = []

    async def __aenter__(self) -> "Pair":
        self.link = MavlinkLink(self.gs_cfg, f"udpin:127.0.0.1:{self.gs_port}")
        self.vehicle = SimVehicle(self.sim_cfg)
        self.vehicle.signing_key = self.sim_key
        await self.vehicle.start()
        return self

    async def __aexit__(self, *exc) -> None:
        for v in (self.vehicle, *self.extra):
            await v.stop()
        self.link.close()

    @property
    def vehicle_address(self) -> tuple[str, int]:
        return ("127.0.0.1", self.vehicle.local_address[1])

    @property
    def gs_address(self) -> tuple[str, int]:
        return ("127.0.0.1", self.gs_port)


def send_raw(address: tuple[str, int], *frames: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for f in frames:
            s.sendto(f, address)


def udp_drops(port: int) -> int:
    """The kernel's count of datagrams dropped (receive buffer full) at the UDP socket on `port`."""
    total = 0
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if int(fields[1].rsplit(":", 1)[1], 16) == port:
                total += int(fields[-1])
    return total


def parse_frames(frames: list[bytes]) -> list:
    """Decode frames without a key (signatures not checked), one parser per frame."""
    out = []
    for f in frames:
        mav = mavlink.MAVLink(None)
        mav.robust_parsing = True
        out += [m for m in (mav.parse_buffer(f) or []) if m.get_type() != "BAD_DATA"]
    return out
