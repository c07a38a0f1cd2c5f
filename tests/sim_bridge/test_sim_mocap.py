"""Simulated mocap: the documented wire format, the noise model, and the live UDP stream."""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from groundstation import rxtime
from sim_bridge.mocap import MocapModel, pack_mocap_datagram
from sim_bridge.params import SimConfig
from sim_bridge.vehicle import SimVehicle

# Written from docs/sim_mocap_protocol.md, not imported from sim_bridge, so the two must agree.
DOC_FORMAT = "<4sBBHIId3d4d"


def parse(datagram: bytes) -> dict:
    assert struct.calcsize(DOC_FORMAT) == 80
    magic, version, flags, name_len, seq, reserved, t_capture, *rest = struct.unpack_from(DOC_FORMAT, datagram)
    assert len(datagram) == 80 + name_len
    return {
        "magic": magic,
        "version": version,
        "flags": flags,
        "seq": seq,
        "reserved": reserved,
        "t_capture_unix_s": t_capture,
        "position_ned_m": np.array(rest[:3]),
        "quat_wxyz": np.array(rest[3:]),
        "name": datagram[80:].decode("utf-8"),
    }


def test_datagram_layout_is_the_documented_one(config: SimConfig) -> None:
    model = MocapModel(config.mocap)
    r_frd_to_ned = Rotation.from_euler("ZYX", [0.5, 0.1, -0.2]).as_matrix()
    frame = model.capture(2.0, np.array([1.0, -2.0, -3.0]), r_frd_to_ned)
    d = parse(pack_mocap_datagram(frame, 1_700_000_000.25, "quad1"))
    assert (d["magic"], d["version"], d["flags"], d["reserved"], d["name"]) == (b"GSMC", 1, 1, 0, "quad1")
    assert d["seq"] == 0 and d["t_capture_unix_s"] == 1_700_000_000.25
    assert d["position_ned_m"] == pytest.approx([1.0, -2.0, -3.0], abs=0.005)
    w, x, y, z = d["quat_wxyz"]
    measured = Rotation.from_quat([x, y, z, w])  # scipy is scalar-last
    assert (measured.inv() * Rotation.from_matrix(r_frd_to_ned)).magnitude() < 0.01
    assert frame.send_t_s == pytest.approx(2.0 + config.mocap.latency_s)


def test_noise_model_sigma_and_rate(config: SimConfig) -> None:
    model = MocapModel(config.mocap)
    positions, rotvecs, times = [], [], []
    for step in range(1, 20001):  # 20 s at 1 kHz
        t_s = step * 0.001
        if model.due(t_s):
            frame = model.capture(t_s, np.zeros(3), np.eye(3))
            times.append(frame.capture_t_s)
            positions.append(frame.position_ned_m)
            w, x, y, z = frame.quat_wxyz
            rotvecs.append(Rotation.from_quat([x, y, z, w]).as_rotvec())
    assert len(times) == pytest.approx(2000, abs=1)
    assert np.diff(times) == pytest.approx(0.01, abs=1e-9)
    assert np.std(positions, axis=0) == pytest.approx([config.mocap.position_noise_m] * 3, rel=0.06)
    assert np.std(rotvecs, axis=0) == pytest.approx([config.mocap.attitude_noise_rad] * 3, rel=0.06)
    assert np.abs(np.mean(positions, axis=0)).max() < 4 * config.mocap.position_noise_m / math.sqrt(2000)


def test_pack_refuses_non_finite_values(config: SimConfig) -> None:
    frame = MocapModel(config.mocap).capture(0.0, np.array([math.nan, 0.0, 0.0]), np.eye(3))
    with pytest.raises(ValueError):
        pack_mocap_datagram(frame, 0.0, "quad1")


class Receiver(threading.Thread):
    """Blocking receive in a thread while the loop runs the vehicle; arrival is the kernel's receive
    time (UNIX s), not when this thread got the GIL back."""

    def __init__(self, sock: socket.socket) -> None:
        super().__init__(daemon=True)
        self.sock = sock
        self.sock.settimeout(0.1)
        self.stamped = rxtime.enable(sock)
        self.packets: list[tuple[float, bytes]] = []
        self.running = True

    def run(self) -> None:
        while self.running:
            try:
                data, ancillary, _, _ = self.sock.recvmsg(2048, rxtime.ANCILLARY_BYTES)
            except TimeoutError:
                continue
            self.packets.append((rxtime.arrival_unix_s(ancillary, time.time()), data))


async def test_live_stream_rate_latency_and_noise(vehicle: SimVehicle, mocap_socket: socket.socket) -> None:
    receiver = Receiver(mocap_socket)
    receiver.start()
    await asyncio.sleep(2.0)
    receiver.running = False
    receiver.join()
    frames = [(arrival_s, parse(data)) for arrival_s, data in receiver.packets[5:]]  # skip start-up
    duration_s = frames[-1][0] - frames[0][0]
    rate_hz = (len(frames) - 1) / duration_s
    assert rate_hz == pytest.approx(vehicle.config.mocap.rate_hz, rel=0.05)
    seqs = [f["seq"] for _, f in frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    latencies_s = np.array([arrival_s - f["t_capture_unix_s"] for arrival_s, f in frames])
    latency_s = vehicle.config.mocap.latency_s
    # never before the latency has passed; late by the sending loop's timer delay, 1-2 ms in the
    # median, 2 ms beside the suite's fleet flights (CI at 50ac875): < 2 x latency, so a doubled one fails
    assert receiver.stamped
    assert latencies_s.min() > latency_s - 0.0005
    assert np.median(latencies_s) < latency_s + 0.004
    # On the ground at the origin, level: the spread is the noise alone.
    positions = np.array([f["position_ned_m"] for _, f in frames])
    assert np.std(positions, axis=0) == pytest.approx([vehicle.config.mocap.position_noise_m] * 3, rel=0.25)
    rotvecs = np.array([Rotation.from_quat(np.roll(f["quat_wxyz"], -1)).as_rotvec() for _, f in frames])
    assert np.std(rotvecs, axis=0) == pytest.approx([vehicle.config.mocap.attitude_noise_rad] * 3, rel=0.25)
    assert {f["name"] for _, f in frames} == {"quad1"}


@pytest.mark.parametrize("slew", [0.0005, 0.005])
def test_capture_stamps_follow_a_slewed_unix_clock_and_stay_regular(monkeypatch, slew):
    """A UNIX clock slewed against the monotonic one (NTP's most, 0.5 ms/s; 5 ms/s was seen on the
    development machine): the stamp of a frame captured 10 ms ago reads 10 ms before the UNIX
    clock's now, within the offset's hold, however long the run; between the hold's renewals a
    regular grid keeps regular stamps."""
    from sim_bridge import mocap

    start_mono, start_unix = time.monotonic(), time.time()
    fake = {"mono": start_mono}
    monkeypatch.setattr(mocap, "_unix_offset_s", None)
    monkeypatch.setattr(mocap.time, "monotonic", lambda: fake["mono"])
    monkeypatch.setattr(mocap.time, "time", lambda: start_unix + (1 + slew) * (fake["mono"] - start_mono))
    stamps = []
    for k in range(30001):  # 300 s of 100 Hz frames
        fake["mono"] = start_mono + 0.01 * k
        stamps.append(mocap.unix_time_at(fake["mono"] - 0.010))
        if k in (0, 2000, 30000):
            age = mocap.time.time() - stamps[-1]
            assert 0.010 - 1e-6 <= age <= 0.010 + mocap.UNIX_OFFSET_HOLD_S + 1e-6, k
    gaps = np.diff(stamps)
    renewals = np.flatnonzero(np.abs(gaps - 0.01) > 1e-6)
    steps_per_renewal = mocap.UNIX_OFFSET_HOLD_S / (0.01 * slew)  # 10 at NTP's slew, 1 at 5 ms/s
    assert len(renewals) <= len(gaps) / max(steps_per_renewal, 1.0) * 1.05 + 1
    steady = np.delete(gaps, renewals)
    assert steady.size == 0 or np.ptp(steady) < 1e-6  # exactly the grid (to UNIX time's float resolution)
