"""PX4 SIH's ground truth as the project's truth CSV (the columns of sim_bridge/truthlog.py).

SIH sends its true state on the display link (from UDP 19450+N to 127.0.0.1:19410+N, where this
recorder listens): HIL_STATE_QUATERNION (25 Hz by default, raised to `rate_hz` here with
MAV_CMD_SET_MESSAGE_INTERVAL on that link), HIL_ACTUATOR_CONTROLS (motor outputs, armed flag, PX4's
clock), HEARTBEAT (custom mode) and, requested here, EXTENDED_SYS_STATE (landed state). One row per
HIL_STATE_QUATERNION:

  t_mono_s            its arrival on the host's time.monotonic() (the ground station's clock; loopback
                      delivers within milliseconds, and PX4's own clock drifts from the host's)
  t_sim_s             PX4's clock (s since boot) of the last HIL_ACTUATOR_CONTROLS: PX4 leaves
                      HIL_STATE_QUATERNION.time_usec at 0
  x_m y_m z_m         NED around the first sample, from lat/lon (1e-7 deg: ~1.1 cm north, ~0.75 cm
                      east at SIH's 47.4°) and alt (mm), on PX4's sphere (R = 6371 km)
  vx_m_s vy_m_s vz_m_s  NED, from cm/s
  ax_m_s2 ay_m_s2 az_m_s2  velocity's difference quotient over ACCEL_WINDOW_S: PX4 writes the
                      acceleration in m/s² into the mG fields, truncated to whole m/s²
  qw qx qy qz         body FRD → world NED, sign chosen with w ≥ 0
  p_rad_s q_rad_s r_rad_s  body rates, FRD
  fx_n.. tx_nm..      0: SIH has no external force or torque input
  thrust_norm_cmd     mean of the four motor outputs (0..1)
  armed custom_mode landed_state  HIL_ACTUATOR_CONTROLS.mode, HEARTBEAT, EXTENDED_SYS_STATE
"""

from __future__ import annotations

import asyncio
import math
import os
import time
from collections import deque
from pathlib import Path

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from sim_bridge.truthlog import TruthLog  # noqa: E402

mavlink = mavutil.mavlink
EARTH_RADIUS_M = 6371000.0  # PX4 lib/geo CONSTANTS_RADIUS_OF_EARTH
ACCEL_WINDOW_S = 0.1  # 1 cm/s velocity steps over 0.1 s: ±0.1 m/s² of quantisation in the acceleration
MAV_CMD_SET_MESSAGE_INTERVAL = 511
HIL_STATE_QUATERNION, EXTENDED_SYS_STATE = 115, 245
LANDED_STATE_HZ = 10.0
REQUEST_RETRY_S = 0.5
GCS_SYSID, GCS_COMPID = 255, 190
# SIH's display link tells neither its drag force nor its rotor speeds: unknown in the truth log
_UNKNOWN_DRAG = (math.nan, math.nan, math.nan)
_UNKNOWN_ROTORS = (math.nan, math.nan, math.nan, math.nan)


class Px4TruthRecorder(asyncio.DatagramProtocol):
    """`await rec.start()` binds 127.0.0.1:`port` and writes rows to `path` until `close()`."""

    def __init__(self, path: str | Path, port: int, rate_hz: float = 50.0):
        self.path = Path(path)
        self.port = port
        self.rate_hz = rate_hz
        self.rows_written = 0
        self.accepted: list[int] = []  # message ids whose interval request PX4 acknowledged
        # one request at a time: an ACK names the command, not the message it was about
        self._pending = [(HIL_STATE_QUATERNION, rate_hz), (EXTENDED_SYS_STATE, LANDED_STATE_HZ)]
        self._mav = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self._mav.robust_parsing = True
        self._log: TruthLog | None = None
        self._transport: asyncio.DatagramTransport | None = None
        self._px4_addr = None
        self._retry: asyncio.TimerHandle | None = None
        self._origin: tuple[float, float, float] | None = None  # lat (rad), lon (rad), alt (m)
        self._velocities: deque[tuple[float, tuple[float, float, float]]] = deque()
        self._px4_time_s = math.nan
        self._motors = 0.0
        self._escs = (0.0, 0.0, 0.0, 0.0)  # PX4's motor outputs, its order
        self._armed = 0
        self._custom_mode = 0
        self._landed_state = 0

    async def start(self) -> None:
        self._log = TruthLog(self.path, 0.0)
        self._transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(
            lambda: self, local_addr=("127.0.0.1", self.port))

    def close(self) -> None:
        if self._retry is not None:
            self._retry.cancel()
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self._log is not None:
            self._log.close()
            self._log = None

    # ---- rates: asked of PX4 on the link it streams on, until it acknowledges -----------------
    def _request_rate(self) -> None:
        if self._retry is not None:
            self._retry.cancel()
            self._retry = None
        if self._transport is None or not self._pending:
            return
        msg_id, hz = self._pending[0]
        msg = self._mav.command_long_encode(1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
        self._transport.sendto(msg.pack(self._mav), self._px4_addr)
        self._retry = asyncio.get_running_loop().call_later(REQUEST_RETRY_S, self._request_rate)

    def _on_ack(self, msg) -> None:
        if msg.command == MAV_CMD_SET_MESSAGE_INTERVAL and msg.result == mavlink.MAV_RESULT_ACCEPTED and self._pending:
            self.accepted.append(self._pending.pop(0)[0])
            self._request_rate()

    # ---- receiving --------------------------------------------------------------------------
    def datagram_received(self, data: bytes, addr) -> None:
        arrival_s = time.monotonic()
        if self._px4_addr is None:
            self._px4_addr = addr
            self._request_rate()
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some garbage; a display link has none to speak of
            return
        for msg in msgs:
            kind = msg.get_type()
            if kind == "HIL_STATE_QUATERNION":
                self._on_state(msg, arrival_s)
            elif kind == "HIL_ACTUATOR_CONTROLS":
                self._px4_time_s = msg.time_usec * 1e-6
                self._escs = tuple(msg.controls[:4])
                self._motors = sum(self._escs) / 4.0
                self._armed = int(bool(msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED))
            elif kind == "HEARTBEAT":
                self._custom_mode = msg.custom_mode
            elif kind == "EXTENDED_SYS_STATE":
                self._landed_state = msg.landed_state
            elif kind == "COMMAND_ACK":
                self._on_ack(msg)

    def _on_state(self, msg, arrival_s: float) -> None:
        lat, lon, alt = math.radians(msg.lat * 1e-7), math.radians(msg.lon * 1e-7), msg.alt * 1e-3
        if self._origin is None:
            self._origin = (lat, lon, alt)
        lat0, lon0, alt0 = self._origin
        position = ((lat - lat0) * EARTH_RADIUS_M, (lon - lon0) * EARTH_RADIUS_M * math.cos(lat0), alt0 - alt)
        velocity = (msg.vx * 1e-2, msg.vy * 1e-2, msg.vz * 1e-2)
        self._velocities.append((arrival_s, velocity))
        while arrival_s - self._velocities[0][0] > ACCEL_WINDOW_S and len(self._velocities) > 2:
            self._velocities.popleft()
        t_old, v_old = self._velocities[0]
        dt = arrival_s - t_old
        accel = tuple((v - vo) / dt for v, vo in zip(velocity, v_old)) if dt > 0 else (0.0, 0.0, 0.0)
        q = msg.attitude_quaternion
        sign = -1.0 if q[0] < 0 else 1.0  # q and -q are the same rotation
        row = (self._px4_time_s, *position, *velocity, *accel, *(sign * c for c in q),
               msg.rollspeed, msg.pitchspeed, msg.yawspeed, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
               *_UNKNOWN_DRAG, *self._escs, *_UNKNOWN_ROTORS,
               self._motors, self._armed, self._custom_mode, self._landed_state)
        self._log.write_at(arrival_s, row)
        self.rows_written += 1
