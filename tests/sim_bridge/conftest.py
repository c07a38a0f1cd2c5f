"""Fixtures for the sim_bridge tests: the default config, a MAVLink client and an in-process vehicle."""

from __future__ import annotations

import socket
from collections.abc import AsyncIterator

import pytest
from sim_mav_client import MavClient

from sim_bridge.params import SimConfig, load_config, override
from sim_bridge.vehicle import SimVehicle


@pytest.fixture
def config() -> SimConfig:
    return load_config()


@pytest.fixture
def mocap_socket() -> socket.socket:
    """A UDP socket on a free port of 127.0.0.1 that receives the vehicle's mocap datagrams."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    yield sock
    sock.close()


@pytest.fixture
async def client() -> AsyncIterator[MavClient]:
    c = MavClient()
    yield c
    await c.close()


@pytest.fixture
async def vehicle(config: SimConfig, client: MavClient, mocap_socket: socket.socket) -> AsyncIterator[SimVehicle]:
    """A vehicle running in this test's event loop, talking to `client`, mocap to `mocap_socket`."""
    cfg = override(config, "mavlink", "url", client.vehicle_url)
    cfg = override(cfg, "mocap", "address", f"127.0.0.1:{mocap_socket.getsockname()[1]}")
    async with SimVehicle(cfg) as v:
        await client.recv("HEARTBEAT", 2.0)  # the client now knows where the vehicle is
        yield v
