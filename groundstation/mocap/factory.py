"""Build the mocap adapter a `--mocap KIND[:ADDR]` spec (or the config) names."""

from __future__ import annotations

from groundstation.config import MOCAP_KINDS, Config, ConfigError
from groundstation.mocap.base import MocapAdapter

DEMO_MOCAP_KINDS = ("sim", "qualisys", "natnet", "vehicle")  # pose streams the simulated vehicle can serve


def open_adapter(cfg: Config, spec: str | None = None) -> MocapAdapter:
    kind, _, address = (spec or cfg.mocap.kind).partition(":")
    # the configured address belongs to the configured kind; another kind must name its own
    address = address or (cfg.mocap.address if kind == cfg.mocap.kind else "")
    m = cfg.mocap
    if kind == "vehicle":
        from groundstation.mocap.vehicle_telemetry import VehicleTelemetryMocap

        return VehicleTelemetryMocap(m.body_name, cfg.controller.rate_hz)
    if kind in MOCAP_KINDS and not address:
        raise ConfigError(f"--mocap {spec!r}: {kind} needs an address: --mocap {kind}:ADDRESS or [mocap] address")
    if kind == "sim":
        from groundstation.mocap.sim import SimMocap

        return SimMocap(address, m.body_name)
    if kind == "qualisys":
        from groundstation.mocap.qualisys import QualisysMocap

        return QualisysMocap(address, m.body_name, m.qualisys_latency_s, m.up_axis)
    if kind == "natnet":
        from groundstation.mocap.natnet import NatNetMocap

        return NatNetMocap(address, m.body_name, m.up_axis, m.natnet_local_address, m.natnet_multicast_group)
    if kind == "libmotioncapture":
        from groundstation.mocap.libmotioncapture import LibMotionCaptureMocap

        return LibMotionCaptureMocap(address, m.body_name, m.up_axis)
    raise ConfigError(f"--mocap {spec!r}: unknown kind {kind!r} (known: {', '.join(MOCAP_KINDS)})")
