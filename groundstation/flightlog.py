"""The flight log: per run, in open formats, written as the flight goes (each flushed at least once a
second, so a crash or a `kill -9` loses at most the last second):

  STEM.csv         the estimator/controller, one row per control tick (columns below)
  STEM.events.txt  one line per event (mode switch, command and ack, failsafe, ...):
                   `t_s text`, t_s on the monotonic clock like the CSV; line-buffered
  STEM.inputs      every call into the control loop, in order and bit-exact, with what each tick
                   answered: what `groundstation replay` re-runs (groundstation/replay/inputlog.py;
                   written by the runtime's recording loop, flushed as often as the CSV)
  STEM.tlog        the raw MAVLink 2 stream, both directions, in the standard telemetry-log format
                   that pymavlink (`mavutil.mavlink_connection("STEM.tlog")`, mavlogdump.py) and
                   QGroundControl read: each frame as on the wire (signature included when signed),
                   prefixed with its UNIX time in µs as a big-endian uint64 (pymavlink's convention:
                   the two lowest bits are 0). Frames we send and frames the link accepted; not
                   malformed, unknown or signature-rejected ones (the link only counts those).

CSV columns (units in the names; frames: world NED, body FRD):
  t_s                 monotonic clock (time.monotonic(); the simulator's truth log uses the same clock)
  mode                ground-station mode (idle, takeoff, calibrating, position, interaction, landing, ...)
  x_m y_m z_m         estimated position, NED
  vx_m_s vy_m_s vz_m_s  estimated velocity, NED
  xr_m yr_m zr_m      reference position Λr, NED
  vxr_m_s vyr_m_s vzr_m_s  reference velocity, NED
  xd_m yd_m zd_m      desired trajectory Λd (the hold point, or [trajectory]), NED; = the reference outside hold/interaction
  vxd_m_s vyd_m_s vzd_m_s  its velocity, NED
  fx_n fy_n fz_n      estimated external force f̂ (calibrated offset removed), NED
  f_norm_n            |f̂|
  thrust_norm         commanded collective thrust, 0..1
  p_rad_s q_rad_s r_rad_s  commanded body rates, FRD
  hover_thrust        the hover thrust in use (after calibration)
  nis                 normalized innovation squared of the last pose
  pose_age_s          age of the last fused pose
  armed               vehicle armed (0/1, from its heartbeat)
  flight_mode         PX4 flight mode
  tick_latency_ms     mocap datagram on the socket (kernel receive time) to its setpoint sent; empty
                      (NaN) for a tick the watchdog made without a new pose
Rows are kept as numbers on the control path and formatted when flushed, every FLUSH_S (0.25 s).
"""

from __future__ import annotations

import math
import struct
import time
from pathlib import Path

from groundstation.types import VehicleStatus

COLUMNS = ("t_s,mode,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,xr_m,yr_m,zr_m,vxr_m_s,vyr_m_s,vzr_m_s,"
           "xd_m,yd_m,zd_m,vxd_m_s,vyd_m_s,vzd_m_s,"
           "fx_n,fy_n,fz_n,f_norm_n,thrust_norm,p_rad_s,q_rad_s,r_rad_s,hover_thrust,nis,pose_age_s,"
           "armed,flight_mode,tick_latency_ms").split(",")
TEXT_COLUMNS = ("mode", "flight_mode")
# where the loop's log_values hold the reference and f̂ (world NED): what the replay records
REFERENCE_VALUES = slice(COLUMNS.index("xr_m"), COLUMNS.index("xr_m") + 3)
FORCE_VALUES = slice(COLUMNS.index("fx_n"), COLUMNS.index("fx_n") + 3)
# one %-format per row: 2.6x faster than formatting value by value (a flush of 100 rows 1.9 → 0.7 ms)
ROW_FORMAT = ",".join("%.4f" if c == "t_s" else "%s" if c in TEXT_COLUMNS else "%.6g" for c in COLUMNS)
# a flush stops the loop while it formats, and with a fleet every vehicle flushes: four small
# flushes a second instead of one large one keep that out of the tail of the tick latency
FLUSH_S = 0.25


class FlightLog:
    def __init__(self, directory: str | Path, stem: str | None = None):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        stem = stem or self.default_stem()
        self.path = self.dir / f"{stem}.csv"
        self.events_path = self.dir / f"{stem}.events.txt"
        self.tlog_path = self.dir / f"{stem}.tlog"
        self.inputs_path = self.dir / f"{stem}.inputs"
        self._csv = self.path.open("w", buffering=1 << 16)
        self._events = self.events_path.open("w", buffering=1)
        self._tlog = None  # opened by the first frame (a link that has none writes no .tlog)
        self._tlog_flushed = time.monotonic()
        self._closed = False
        self._csv.write(",".join(COLUMNS) + "\n")
        self._rows: list[tuple] = []
        self._last_flush = time.monotonic()

    @staticmethod
    def default_stem() -> str:
        return time.strftime("flight-%Y%m%d-%H%M%S")

    def record_values(self, values: tuple, vehicle: VehicleStatus, tick_latency_s: float = math.nan) -> None:
        """One row from the loop's numbers in column order up to pose_age_s (ControlLoop.log_values):
        what the runtime records every tick, without a LoopStatus."""
        self._rows.append((*values, int(vehicle.armed), vehicle.flight_mode, 1e3 * tick_latency_s))
        if values[0] - self._last_flush >= FLUSH_S:
            self.flush()

    def event(self, t_s: float, text: str) -> None:
        self._events.write(f"{t_s:.3f} {text}\n")

    def mavlink(self, frame: bytes) -> None:
        """Append one raw MAVLink frame (sent or received) to the .tlog."""
        if self._tlog is None:
            if self._closed:
                return
            self._tlog = self.tlog_path.open("wb", buffering=1 << 16)
        self._tlog.write(struct.pack(">Q", int(time.time() * 1e6) & ~3) + frame)
        now = time.monotonic()
        if now - self._tlog_flushed >= FLUSH_S:
            self._tlog.flush()
            self._tlog_flushed = now

    def flush(self) -> None:
        lines = [ROW_FORMAT % row for row in self._rows]
        if lines:
            self._csv.write("\n".join(lines) + "\n")
        self._csv.flush()
        self._rows.clear()
        self._last_flush = time.monotonic()
        if self._tlog is not None:
            self._tlog.flush()
            self._tlog_flushed = self._last_flush

    def close(self) -> None:
        self.flush()
        self._csv.close()
        self._events.close()
        self._closed = True
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None


def read(path: str | Path) -> dict[str, list]:
    """Columns of a flight log (numbers as floats, mode and flight_mode as strings)."""
    import csv

    with Path(path).open() as fh:
        rows = list(csv.DictReader(fh))
    out: dict[str, list] = {c: [] for c in COLUMNS}
    for row in rows:
        for c in COLUMNS:
            value = row.get(c)  # a log written before a column existed lacks it
            out[c].append(value if c in TEXT_COLUMNS else float(value if value else "nan"))
    return out
