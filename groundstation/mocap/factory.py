"""Build the mocap adapter a `--mocap KIND[:ADDR]` spec (or the config) names."""

from __future__ import annotations

from groundstation.config import MOCAP_KINDS, Config, ConfigError
from groundstation.mocap.base import MocapAdapter

DEMO_MOCAP_KINDS = ("sim", "qualisys", "natnet", "vehicle")  # pose streams the simulated vehicle can serve


def open_fleet_adapters(cfgs: list[Config], spec: str | None = None, relayed: bool = False) -> list[MocapAdapter]:
    """One pose source per vehicle of a fleet: views of one shared stream demultiplexed by body
    name, or (`vehicle` kind) each vehicle's own telemetry. `relayed`: a worker's sim stream, from
    its parent (workers.py)."""
    if len(cfgs) == 1:
        return [open_adapter(cfgs[0], spec, relayed=relayed)]
    if _kind(cfgs[0], spec)[0] == "vehicle":
        return [open_adapter(c, spec) for c in cfgs]
    from groundstation.mocap.demux import MocapDemux

    demux = MocapDemux(open_adapter(cfgs[0], spec, tuple(c.mocap.body_name for c in cfgs), relayed))
    return [demux.view(c.mocap.body_name) for c in cfgs]


def _kind(cfg: Config, spec: str | None) -> tuple[str, str]:
    kind, _, address = (spec or cfg.mocap.kind).partition(":")
    # the configured address belongs to the configured kind; another kind must name its own
    return kind, address or (cfg.mocap.address if kind == cfg.mocap.kind else "")


def open_adapter(cfg: Config, spec: str | None = None, bodies: tuple[str, ...] | None = None,
                 relayed: bool = False) -> MocapAdapter:
    """The adapter `spec` (or [mocap] kind) names, following `bodies` (default: [mocap] body_name)."""
    kind, address = _kind(cfg, spec)
    m = cfg.mocap
    bodies = bodies or (m.body_name,)
    if kind == "vehicle":
        from groundstation.mocap.vehicle_telemetry import VehicleTelemetryMocap

        return VehicleTelemetryMocap(m.body_name, cfg.controller.rate_hz)
    if kind in MOCAP_KINDS and not address:
        raise ConfigError(f"--mocap {spec!r}: {kind} needs an address: --mocap {kind}:ADDRESS or [mocap] address")
    if kind == "sim":
        from groundstation.mocap.sim import SimMocap

        return SimMocap(address, bodies, relayed)
    if kind == "qualisys":
        from groundstation.mocap.qualisys import QualisysMocap

        return QualisysMocap(address, bodies, m.qualisys_latency_s, m.up_axis)
    if kind == "natnet":
        from groundstation.mocap.natnet import NatNetMocap

        return NatNetMocap(address, bodies, m.up_axis, m.natnet_local_address, m.natnet_multicast_group)
    if kind == "libmotioncapture":
        from groundstation.mocap.libmotioncapture import LibMotionCaptureMocap

        return LibMotionCaptureMocap(address, bodies, m.up_axis)
    raise ConfigError(f"--mocap {spec!r}: unknown kind {kind!r} (known: {', '.join(MOCAP_KINDS)})")
