"""Helpers of the TUI tests (imported by conftest.py and the test modules)."""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

from groundstation import config
from groundstation.config import ConfigError
from groundstation.tui.app import GroundStationApp, TuiOptions, make_app
from groundstation.tui.backend import DaemonClient
from groundstation.tui.daemonproc import DaemonChild
from groundstation.tui.hand import Hand, parse_address

# Shorter flights than the defaults (the tests are about the screen and the keys, not the mission),
# and a mocap watchdog that tolerates a shared, busy 2-core test machine.
TEST_CONFIG = {
    "mission": {"takeoff_height_m": 0.6, "takeoff_speed_m_s": 0.6, "calibration_s": 1.0},
    "safety": {"mocap_coast_s": 0.5, "max_pose_age_s": 0.5},
}


FLEET_SIZE = 3  # the fleet fixture's


def flight_config(log_dir: Path) -> config.Config:
    cfg = config.load().replace("log", dir=str(log_dir))
    for section, values in TEST_CONFIG.items():
        for key, value in values.items():
            try:
                cfg = cfg.replace(section, **{key: value})
            except ConfigError:
                pass  # a key this version of the config does not have
    return cfg


async def wait_until(pilot, predicate, timeout_s: float, what: str) -> float:
    """Let the app run until predicate() holds; the seconds it took (AssertionError after timeout_s)."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await pilot.pause(0.05)
    return time.monotonic() - t0


async def key(pilot, *keys: str) -> None:
    """Press keys as the terminal driver delivers them (a Key event to the app), then let it run briefly.

    `Pilot.press` waits for the process to go idle (`textual._wait.wait_for_idle` compares process
    CPU time with wall time), which never happens while the control loop runs on its thread in the
    same process, so every press would take its 1 s timeout twice."""
    from textual import events

    for k in keys:
        char = k if len(k) == 1 else None
        pilot.app.post_message(events.Key(k, char))
        await pilot.pause(0.05)


def static_app(**kw) -> GroundStationApp:
    return GroundStationApp(t0=0.0, **kw)


@dataclass
class Flight:
    """What a test needs of the daemon the TUI started: its process, log directory, truth log."""

    child: DaemonChild
    app: GroundStationApp

    @property
    def dir(self) -> Path:
        return self.child.path.parent

    @property
    def truth_log(self) -> Path:
        return self.dir / "truth.csv"

    @property
    def hand(self) -> str:
        return self.app.backend.about["hand"]


def attach(child: DaemonChild, role: str = "control") -> GroundStationApp:
    """The app as `groundstation tui` makes it on its daemon, not yet running. The Pilot presses
    keys more slowly than a terminal repeats them: a push key is held 0.5 s per press."""
    child.wait_ready()
    client = DaemonClient(child.path, role)
    client.connect()
    app = make_app(client, TuiOptions())
    if app.hand is not None:
        app.hand.close()
        app.hand = Hand(parse_address(client.about["hand"]), app.opts.hand_force_n, first_hold_s=0.6,
                        repeat_hold_s=0.5)
    return app


def stop_daemon(child: DaemonChild, timeout_s: float = 30.0) -> None:
    """End a daemon a test started (SIGINT: it lands first), and its simulator with it: they are
    one process group of their own (the daemon's session)."""
    if child.proc.poll() is None:
        child.proc.send_signal(signal.SIGINT)
        if child.wait(timeout_s) is None:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait(5)


def alive(pid: int) -> bool:
    """A process some other process started (not our child: no wait()) is still there (a zombie
    nobody has reaped yet is not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def stop_pid(pid: int, timeout_s: float = 30.0) -> None:
    """End a daemon some other process started (a TUI under test): SIGINT (it lands first), then its
    whole process group (its session: the simulator with it)."""
    if not alive(pid):
        return
    os.kill(pid, signal.SIGINT)
    deadline = time.monotonic() + timeout_s
    while alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    if alive(pid):
        os.killpg(pid, signal.SIGKILL)
