"""`sim-vehicle --hand HOST:PORT`: a datagram `<3d` sets a manual force (world NED, N), held 0.2 s
unless renewed; malformed datagrams are counted and dropped."""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import subprocess
import sys

import numpy as np
import pytest

from groundstation.tui.simproc import free_udp_port
from sim_bridge.params import load_config, override
from sim_bridge.vehicle import HAND_HOLD_S, SimVehicle


@pytest.fixture
async def vehicle():
    cfg = override(load_config(), "mavlink", "url", f"udpout:127.0.0.1:{free_udp_port()}")
    cfg = override(cfg, "mocap", "address", f"127.0.0.1:{free_udp_port()}")
    async with SimVehicle(cfg, hand_address="127.0.0.1:0") as v:
        yield v


@pytest.fixture
def sender():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield s
    s.close()


async def test_a_hand_datagram_pushes_while_renewed_and_lets_go_after_the_hold(vehicle, sender):
    for _ in range(6):  # renewed every 0.1 s for 0.6 s: held throughout
        sender.sendto(struct.pack("<3d", 1.5, 0.0, -0.5), vehicle.hand_address)
        await asyncio.sleep(0.1)
        assert np.allclose(vehicle.sim.force_ext_ned_n, (1.5, 0.0, -0.5))
    released_t = vehicle.sim.t_s
    await asyncio.sleep(HAND_HOLD_S + 0.1)
    vehicle._sync()
    assert np.allclose(vehicle.sim.force_ext_ned_n, 0.0) and vehicle.sim.t_s - released_t > HAND_HOLD_S
    assert vehicle.stats["hand_datagrams"] == 6 and vehicle.stats["hand_bad_packets"] == 0


async def test_malformed_hand_datagrams_are_counted_and_dropped(vehicle, sender):
    bad = (b"", b"xyz", struct.pack("<3d", 1.0, 2.0, 3.0) + b"!", struct.pack("<3d", math.nan, 0, 0),
           struct.pack("<3d", math.inf, 0, 0), struct.pack("<3d", 0.0, 0.0, 1e6), struct.pack("<3f", 1, 0, 0))
    for datagram in bad:
        sender.sendto(datagram, vehicle.hand_address)
    await asyncio.sleep(0.1)
    assert vehicle.stats["hand_bad_packets"] == len(bad) and vehicle.stats["hand_datagrams"] == 0
    assert np.allclose(vehicle.sim.manual_force_ned_n, 0.0)
    sender.sendto(struct.pack("<3d", 0.0, 1.0, 0.0), vehicle.hand_address)  # still listening
    await asyncio.sleep(0.05)
    assert vehicle.stats["hand_datagrams"] == 1 and np.allclose(vehicle.sim.manual_force_ned_n, (0.0, 1.0, 0.0))


def test_the_cli_announces_the_hand_port_and_rejects_a_bad_address():
    port = free_udp_port()
    base = [sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:127.0.0.1:{free_udp_port()}",
            "--mocap", f"127.0.0.1:{free_udp_port()}"]
    proc = subprocess.run([*base, "--hand", f"127.0.0.1:{port}", "--duration", "0.3"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("sim-vehicle ready:") and f"hand=udp://127.0.0.1:{port}" in proc.stdout
    proc = subprocess.run([*base, "--hand", "nowhere"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and proc.stderr.startswith("sim-vehicle: error: --hand 'nowhere'"), proc.stderr
