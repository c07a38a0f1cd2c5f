"""Fixtures for the TUI tests: the TUI's own daemon flying the simulated vehicle(s), started exactly
as `groundstation tui --sim` starts it (its child, in its own session), and the app attached to it."""

from __future__ import annotations

import asyncio
import contextlib

import pytest
from tui_helpers import FLEET_SIZE, Flight, attach, flight_config, stop_daemon

from groundstation.tui.app import TuiOptions, start_daemon


@contextlib.asynccontextmanager
async def flying_app(cfg, opts: TuiOptions):
    child = start_daemon(cfg, opts, sim=True)
    loop = asyncio.get_running_loop()
    try:
        app = await loop.run_in_executor(None, attach, child)
        try:
            yield app, Flight(child, app)
        finally:
            if app.hand is not None:
                app.hand.close()
            app.backend.close()
    finally:
        await loop.run_in_executor(None, stop_daemon, child)


@pytest.fixture
async def live_app(tmp_path):
    """(app, flight): the TUI on its daemon, which flies one simulated vehicle."""
    async with flying_app(flight_config(tmp_path), TuiOptions()) as pair:
        yield pair


@pytest.fixture
async def fleet_app(tmp_path):
    """(app, flight): the TUI on its daemon flying 3 simulated vehicles (one `sim-vehicle --count 3`:
    sysid k, body quad<k>, MAVLink and hand port + k − 1), as `groundstation tui --sim --vehicles 3`."""
    async with flying_app(flight_config(tmp_path), TuiOptions(vehicles=FLEET_SIZE)) as pair:
        yield pair
