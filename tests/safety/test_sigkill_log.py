"""No data lost: `kill -9` the daemon in flight, then read its flight log back. The CSV (our reader),
the .tlog (pymavlink's own tlog reader, until EOF) and the input log (which must still replay
identically) must all reach the last second before the kill."""

from __future__ import annotations

import signal
import time

from procs import wait_status
from safety_helpers import mavutil

import numpy as np

from groundstation import flightlog
from groundstation.replay import engine, inputlog


def test_sigkill_in_flight_leaves_a_readable_log_up_to_the_last_second(procs):
    procs.sim()
    daemon = procs.daemon()
    wait_status(daemon, lambda s: s["mode"] == "position", 40)
    time.sleep(2.5)
    t_kill_mono, t_kill_unix = time.monotonic(), time.time()
    daemon.send_signal(signal.SIGKILL)
    daemon.wait(5)
    assert daemon.returncode == -signal.SIGKILL

    (csv_path,) = procs.tmp.glob("flight-*.csv")
    log = flightlog.read(csv_path)  # every row that reached the file is whole and parses
    t = log["t_s"]
    assert t == sorted(t) and "position" in log["mode"]
    assert t_kill_mono - 1.25 <= t[-1] <= t_kill_mono
    assert "armed" in csv_path.with_suffix("").with_suffix(".events.txt").read_text()

    (tlog_path,) = procs.tmp.glob("flight-*.tlog")
    tlog = mavutil.mavlink_connection(str(tlog_path))
    stamps: dict[int, list[float]] = {1: [], 255: []}
    bad = 0
    while (msg := tlog.recv_msg()) is not None:
        if msg.get_type() == "BAD_DATA":
            bad += 1
        else:
            stamps.setdefault(msg.get_srcSystem(), []).append(msg._timestamp)
    tlog.close()
    assert bad == 0
    # the vehicle's frames (~40/s: its attitude/position streams at [link] telemetry_hz = 10, status,
    # heartbeat) and ours (~200/s: setpoints and ODOMETRY at the mocap rate)
    for sysid, per_second in ((1, 30), (255, 150)):
        last = stamps[sysid][-1]
        assert t_kill_unix - 1.25 <= last <= t_kill_unix + 0.05, (sysid, t_kill_unix - last)
        recent = [s for s in stamps[sysid] if s > last - 1.0]
        assert len(recent) > per_second  # a dense stream right up to the end, not a stale tail

    (inputs_path,) = procs.tmp.glob("flight-*.inputs")
    inputs = inputlog.read(inputs_path)  # whole records up to the last flush
    ticks = [r for r in inputs.records if type(r) is inputlog.Tick]
    assert t_kill_mono - 1.25 <= ticks[-1].now_s <= t_kill_mono
    assert np.array_equal(engine.replay(inputs, inputs.config).force_ned_n, engine.recorded(inputs).force_ned_n)
