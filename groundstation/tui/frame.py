"""What one screen refresh shows: a `Frame` per vehicle (plain, immutable numbers) and the plot's
`History`.

A frame is built on the runtimes' own thread from `Runtime.snapshot()` plus the few `LoopStatus`
fields the snapshot leaves out (σ of f̂, the dwell time, the reference velocity, M/D/K in force),
and handed to the UI thread whole; several vehicles publish a set of frames (one per vehicle, in
fleet order) at a time. The widgets only ever read frames, so a test can feed them a constructed
one (`Frame(...)` or `Frame.from_dict(...)`) and get a deterministic screen.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Iterable

Vec3 = tuple[float, float, float]
ZERO: Vec3 = (0.0, 0.0, 0.0)
FLYING_MODES = ("takeoff", "calibrating", "position", "interaction", "landing", "failsafe")


@dataclass(frozen=True)
class Frame:
    t: float = 0.0  # time.monotonic() when the frame was taken
    sysid: int = 1  # the vehicle's MAVLink system id
    body: str = ""  # its mocap body name
    connected: bool = False  # the vehicle's heartbeat has been heard
    mode: str = "idle"  # ground-station mode (groundstation.types.Mode values)
    admittance_enabled: bool = True
    armed: bool = False
    flight_mode: str = "unknown"  # PX4's, from the heartbeat
    landed_state: str = "undefined"
    position: Vec3 = ZERO  # estimated, world NED, m
    velocity: Vec3 = ZERO  # m/s
    reference: Vec3 = ZERO  # admittance reference Λr, m
    reference_velocity: Vec3 = ZERO
    f_hat: Vec3 = ZERO  # estimated external force (offset removed), world NED, N
    f_hat_norm: float = 0.0
    f_sigma: Vec3 = ZERO  # 1σ of the f̂ states, N
    threshold: float = 0.3
    dwell: float = 0.3
    dwell_elapsed: float = 0.0
    hover_thrust: float = 0.0
    thrust: float = 0.0
    estimator_healthy: bool = False
    nis: float = 0.0
    mocap_rate_hz: float = 0.0
    pose_age_s: float = math.inf
    mocap_dropped: int = 0
    mocap_bad: int = 0
    heartbeat_age_s: float | None = None
    setpoint_rate_hz: float = 0.0
    bad_packets: int = 0
    packet_loss_percent: float | None = None  # None: the link does not count sequence loss
    mass: Vec3 = (0.5, 0.5, 0.5)  # admittance M per axis, kg
    damping: Vec3 = (0.5, 0.5, 0.5)  # D, N·s/m
    stiffness: Vec3 = ZERO  # K, N/m
    failsafe_reason: str = ""  # why the loop is in failsafe ("" when it is not)
    hand: Vec3 | None = None  # the force the keys apply to the simulated vehicle (None: no hand port)

    @property
    def flying(self) -> bool:
        return self.mode in FLYING_MODES

    @property
    def interacting(self) -> bool:
        return self.mode == "interaction"

    def replace(self, **kw: Any) -> "Frame":
        return dataclasses.replace(self, **kw)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(data: dict) -> "Frame":
        """A frame from `as_dict()` output (e.g. a recorded JSON status); unknown keys are ignored."""
        names = {f.name: f for f in dataclasses.fields(Frame)}
        kw = {}
        for key, value in data.items():
            if key in names:
                kw[key] = tuple(value) if isinstance(value, list) else value
        return Frame(**kw)


def frame_from_runtime(rt: Any, now: float, setpoint_rate_hz: float, hand: Vec3 | None = None) -> Frame:
    """Build a frame from a running `Runtime` (call on the runtime's thread)."""
    snap = rt.snapshot()
    s = rt.loop.status(now)
    adm = rt.loop.admittance.cfg
    link = snap.get("link", {})
    mocap = snap.get("mocap", {})
    loss = getattr(rt.link, "packet_loss_percent", None)

    def v3(a: Iterable[float]) -> Vec3:
        x, y, z = (float(c) for c in a)
        return (x, y, z)

    return Frame(
        t=now, sysid=int(snap["sysid"]), body=str(snap["body"]), connected=bool(rt.link.status.connected),
        mode=snap["mode"],
        admittance_enabled=bool(s.admittance_enabled), armed=bool(snap["armed"]),
        flight_mode=snap["flight_mode"], landed_state=snap["landed_state"],
        position=v3(snap["position"]), velocity=v3(snap["velocity"]), reference=v3(snap["reference"]),
        reference_velocity=v3(s.reference_velocity_ned_m_s), f_hat=v3(snap["f_hat_n"]),
        f_hat_norm=float(snap["f_hat_norm_n"]), f_sigma=v3(s.force_sigma_n),
        threshold=float(snap["threshold_n"]), dwell=float(s.dwell_s), dwell_elapsed=float(snap["dwell_elapsed_s"]),
        hover_thrust=float(snap["hover_thrust"]), thrust=float(snap["thrust"]),
        estimator_healthy=bool(snap["estimator_healthy"]), nis=float(snap["nis"]),
        mocap_rate_hz=float(snap["mocap_rate_hz"]), pose_age_s=float(snap["pose_age_s"]),
        mocap_dropped=int(mocap.get("dropped", 0)), mocap_bad=int(mocap.get("bad_packets", 0)),
        heartbeat_age_s=snap["heartbeat_age_s"], setpoint_rate_hz=setpoint_rate_hz,
        bad_packets=int(link.get("bad_data", 0)),
        packet_loss_percent=None if loss is None else float(loss),
        failsafe_reason=str(snap.get("failsafe_reason") or ""),
        mass=v3(adm.mass_kg), damping=v3(adm.damping_ns_per_m), stiffness=v3(adm.stiffness_n_per_m),
        hand=hand,
    )


@dataclass(frozen=True)
class Sample:
    t: float
    f: Vec3
    norm: float
    interacting: bool


@dataclass
class History:
    """The last `span_s` seconds of f̂ for the plot (newest last)."""

    span_s: float = 15.0
    samples: deque = field(default_factory=deque)

    def add(self, frame: Frame) -> None:
        if self.samples and frame.t <= self.samples[-1].t:
            return
        self.samples.append(Sample(frame.t, frame.f_hat, frame.f_hat_norm, frame.interacting))
        horizon = frame.t - self.span_s - 1.0
        while self.samples and self.samples[0].t < horizon:
            self.samples.popleft()

    def extend(self, samples: Iterable[Sample]) -> None:
        for s in samples:
            self.samples.append(s)
