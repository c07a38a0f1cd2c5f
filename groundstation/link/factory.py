"""Build the vehicle link a `--link KIND` names."""

from __future__ import annotations

from groundstation.config import Config, ConfigError
from groundstation.link.base import VehicleLink

LINK_KINDS = ("mavlink", "mavsdk")


def open_link(cfg: Config, kind: str = "mavlink", url: str | None = None) -> VehicleLink:
    if kind == "mavlink":
        from groundstation.link.mavlink import MavlinkLink

        return MavlinkLink(cfg, url)
    if kind == "mavsdk":
        from groundstation.link.mavsdk_link import MavsdkLink

        return MavsdkLink(cfg, url)
    raise ConfigError(f"--link {kind!r}: unknown link (known: {', '.join(LINK_KINDS)})")
