"""Build the vehicle link a `--link KIND` names."""

from __future__ import annotations

from groundstation.config import Config, ConfigError
from groundstation.link.base import VehicleLink

LINK_KINDS = ("mavlink", "mavsdk")


def open_link(cfg: Config, kind: str = "mavlink", url: str | None = None, port=None) -> VehicleLink:
    """The link to one vehicle; `port` (mavlink only): a connection it shares with other vehicles."""
    if kind == "mavlink":
        from groundstation.link.mavlink import MavlinkLink

        return MavlinkLink(cfg, url, port)
    if kind == "mavsdk":
        from groundstation.link.mavsdk_link import MavsdkLink

        return MavsdkLink(cfg, url)
    raise ConfigError(f"--link {kind!r}: unknown link (known: {', '.join(LINK_KINDS)})")


def open_fleet_links(cfgs: list[Config], kind: str = "mavlink", url: str | None = None) -> list[VehicleLink]:
    """One link per vehicle; vehicles whose [link] url is the same share one connection."""
    urls = [url or c.link.url for c in cfgs]
    shared = {u for u in urls if urls.count(u) > 1}
    if shared and kind != "mavlink":
        raise ConfigError(f"[[vehicles]] url {sorted(shared)[0]!r} is shared by several vehicles: only --link mavlink "
                          "can share a connection")
    ports = {}
    for u in sorted(shared):
        first = cfgs[urls.index(u)]
        sharing = [c for c, cu in zip(cfgs, urls) if cu == u]
        forwarding = [c.vehicle.sysid for c in sharing if c.link.forward_odometry]
        if forwarding:
            raise ConfigError(
                f"[link] forward_odometry = true for sysid {', '.join(map(str, forwarding))} on {u!r}, a link shared by "
                f"sysids {', '.join(str(c.vehicle.sysid) for c in sharing)}: ODOMETRY names no target system, so every "
                "vehicle on the link would fuse every other one's pose; set forward_odometry = false or give each "
                "vehicle its own url")
        for c in sharing:
            if (c.link.gcs_sysid, c.link.gcs_compid, c.link.signing_key_file) != (
                    first.link.gcs_sysid, first.link.gcs_compid, first.link.signing_key_file):
                raise ConfigError(f"[[vehicles]] sysid {c.vehicle.sysid}: shares {u!r} with sysid "
                                  f"{first.vehicle.sysid} but not its [link] gcs ids or signing key")
        from groundstation.link.mavlink import MavlinkPort

        ports[u] = MavlinkPort(first, u)
    return [open_link(c, kind, u, ports.get(u)) for c, u in zip(cfgs, urls)]
