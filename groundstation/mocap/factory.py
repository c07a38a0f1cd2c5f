"""Build the mocap adapter a `--mocap KIND[:ADDR]` spec (or the config) names."""

from __future__ import annotations

from groundstation.config import MOCAP_KINDS, Config, ConfigError
from groundstation.mocap.base import MocapAdapter

DEMO_MOCAP_KINDS = ("sim",)  # pose streams the simulated vehicle can serve


def open_adapter(cfg: Config, spec: str | None = None) -> MocapAdapter:
    kind, _, address = (spec or cfg.mocap.kind).partition(":")
    address = address or cfg.mocap.address
    if kind == "sim":
        from groundstation.mocap.sim import SimMocap

        return SimMocap(address, cfg.mocap.body_name)
    raise ConfigError(f"--mocap {spec!r}: unknown kind {kind!r} (known: {', '.join(MOCAP_KINDS)})")
