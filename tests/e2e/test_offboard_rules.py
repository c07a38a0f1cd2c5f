"""PX4's OFFBOARD rules and failsafes, seen from the ground station's own MAVLink link."""

import asyncio
import json
import signal
import time

import numpy as np

from procs import read_truth, wait_status
from groundstation import config
from groundstation.link import px4
from groundstation.link.mavlink import MavlinkLink
from groundstation.types import Command


async def test_offboard_refused_without_a_setpoint_stream_then_accepted(procs):
    procs.sim()
    cfg = config.load()
    link = MavlinkLink(cfg, f"udpin:127.0.0.1:{procs.mav_port}")
    try:
        await link.connect()
        assert link.status.flight_mode == "AUTO.LOITER"
        assert not await link.set_offboard()  # no stream yet: PX4 says TEMPORARILY_REJECTED
        assert await link.read_param("MPC_THR_HOVER") == 0.5
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.2:
            link.send(Command.idle(time.monotonic()))
            await asyncio.sleep(0.02)
        assert await link.set_offboard()
        await asyncio.sleep(1.2)  # the next heartbeat reports it
        assert link.status.custom_mode == px4.OFFBOARD
        assert not link.send(Command(0.0, float("nan"), np.zeros(3)))  # never a non-finite setpoint
        assert link.status.counters["rejected_setpoints"] == 1
    finally:
        link.close()


def test_vehicle_failsafe_lands_when_the_ground_station_dies(procs):
    procs.sim()
    gs = procs.daemon()
    wait_status(gs, lambda s: s["mode"] == "position", timeout_s=40)
    gs.kill()  # SIGKILL: no landing from our side; the setpoint stream just stops
    gs.wait(5)
    time.sleep(8.0)  # COM_OF_LOSS_T = 1 s, then AUTO.LAND from 1 m at 0.5 m/s, then auto-disarm
    t = read_truth(procs.truth)
    modes = t["custom_mode"].astype(int)
    assert px4.AUTO_LAND in set(modes)
    lost = np.flatnonzero(modes == px4.AUTO_LAND)[0]
    last_offboard = np.flatnonzero(modes[:lost] == px4.OFFBOARD)[-1]
    assert t["t_mono_s"][lost] - t["t_mono_s"][last_offboard] < 2.0
    assert -t["z_m"][-1] < 0.02 and t["armed"][-1] == 0


def test_daemon_sigint_lands_then_exits_zero(procs):
    procs.sim()
    gs = procs.daemon()
    wait_status(gs, lambda s: s["mode"] == "position", timeout_s=40)
    gs.send_signal(signal.SIGINT)
    assert gs.wait(30) == 0
    time.sleep(1.5)  # the truth log is flushed once a second
    t = read_truth(procs.truth)
    assert -t["z_m"][-1] < 0.02 and t["armed"][-1] == 0
    err = gs.stderr.read()
    assert "landing" in err and "disarmed" in err
    last = json.loads(gs.stdout.read().strip().splitlines()[-1])  # the state it ended in, after the disarm
    assert last["mode"] == "landed" and last["armed"] is False
