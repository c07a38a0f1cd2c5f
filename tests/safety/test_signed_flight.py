"""A whole flight signed end to end: `groundstation demo --signing-key K` (the ground station and the
simulated vehicle in separate processes, MAVLink 2 over UDP) takes off, hovers and lands, and every
frame on the wire, both directions, in the flight's .tlog is signed."""

from __future__ import annotations

import json
import subprocess
import sys

from procs import free_udp_port
from safety_helpers import mavlink, mavutil, new_key


def test_demo_flies_signed_and_logs_a_signed_tlog(tmp_path):
    key = new_key(tmp_path)
    report = tmp_path / "report.json"
    res = subprocess.run(
        [sys.executable, "-m", "groundstation.cli", "demo", "--headless", "--scenario", "hover", "--duration", "15",
         "--signing-key", str(key), "--report", str(report), "--mavlink-port", str(free_udp_port()),
         "--mocap-port", str(free_udp_port()), "--set", f"log.dir='{tmp_path}'"],
        capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "signing=on" in res.stderr  # the simulated vehicle's ready line
    r = json.loads(report.read_text())
    assert r["takeoff_ok"] and r["landed_ok"]
    out = next(tmp_path.glob("demo-*"))
    events = (out / "flight.events.txt").read_text()
    for text in ("OFFBOARD accepted", "armed", "touchdown", "disarmed"):
        assert text in events
    secret = key.read_bytes()
    for text in (res.stdout, res.stderr, events):
        assert secret.hex() not in text.lower()

    tlog = mavutil.mavlink_connection(str(out / "flight.tlog"))
    kinds: dict[tuple[int, str], int] = {}
    unsigned = 0
    while (msg := tlog.recv_msg()) is not None:
        if msg.get_type() == "BAD_DATA":
            continue
        kinds[(msg.get_srcSystem(), msg.get_type())] = kinds.get((msg.get_srcSystem(), msg.get_type()), 0) + 1
        unsigned += not msg._header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED
    tlog.close()
    assert unsigned == 0
    assert kinds[(255, "SET_ATTITUDE_TARGET")] > 500 and kinds[(255, "COMMAND_LONG")] >= 2  # sent
    assert kinds[(1, "HEARTBEAT")] >= 8 and kinds[(1, "COMMAND_ACK")] >= 2  # received
    assert secret not in (out / "flight.tlog").read_bytes()
