"""Fixtures for the TUI tests: the simulated vehicle as its own process on free UDP ports (with its
hand port), and the app wired to it exactly as `groundstation tui --sim` wires it."""

from __future__ import annotations

import asyncio
import sys

import pytest
from tui_helpers import flight_config

from groundstation.tui import simproc
from groundstation.tui.app import TuiOptions, make_app
from groundstation.tui.hand import Hand, parse_address


@pytest.fixture
def sim(tmp_path):
    proc = simproc.start(tmp_path)
    yield proc
    proc.stop()


@pytest.fixture
async def live_app(sim, tmp_path):
    """(app, sim): the TUI on a running RuntimeThread connected to the simulated vehicle."""
    cfg = flight_config(tmp_path)
    opts = TuiOptions(vehicle_url=sim.vehicle_url, mocap=sim.mocap, hand_address=sim.hand, log_stem="flight")
    app = make_app(cfg, opts)
    # the Pilot presses keys more slowly than a terminal repeats them: hold a key for 0.5 s per press
    app.hand.close()
    app.hand = Hand(parse_address(sim.hand), opts.hand_force_n, first_hold_s=0.6, repeat_hold_s=0.5)
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # as `groundstation tui` does
    app.backend.start()
    try:
        yield app, sim
    finally:
        sys.setswitchinterval(switch)
        app.hand.close()
        await asyncio.get_running_loop().run_in_executor(None, app.backend.stop)


FLEET_SIZE = 3


@pytest.fixture
def fleet_sim(tmp_path):
    """One `sim-vehicle --count 3` (sysid k, body quad<k>, MAVLink and hand port + k − 1)."""
    proc = simproc.start(tmp_path, count=FLEET_SIZE)
    yield proc
    proc.stop()


@pytest.fixture
async def fleet_app(fleet_sim, tmp_path):
    """(app, sim): the TUI on the runtimes of 3 simulated vehicles, wired as `groundstation tui --sim
    --vehicles 3` wires them (Config.with_fleet on the simulator's first MAVLink port)."""
    cfg = flight_config(tmp_path).replace("link", url=fleet_sim.vehicle_url).with_fleet(FLEET_SIZE)
    opts = TuiOptions(mocap=fleet_sim.mocap, hand_address=fleet_sim.hand, log_stem="flight")
    app = make_app(cfg, opts)
    app.hand.close()  # held 0.5 s per press, as in live_app
    app.hand = Hand(parse_address(fleet_sim.hand), opts.hand_force_n, first_hold_s=0.6, repeat_hold_s=0.5)
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    app.backend.start()
    try:
        yield app, fleet_sim
    finally:
        sys.setswitchinterval(switch)
        app.hand.close()
        await asyncio.get_running_loop().run_in_executor(None, app.backend.stop)
