"""The screen is not the ground station: `groundstation tui --sim` as a real process in a terminal
(a pty), SIGKILLed in flight. Its daemon keeps the vehicle holding as well as headless; a second
controller is refused with a clear line meanwhile; a new `tui --attach` shows the vehicle and lands
it, and the daemon it found ends with it."""

from __future__ import annotations

import asyncio
import csv
import sys
import time

import numpy as np
from tui_helpers import TEST_CONFIG, alive, key, stop_pid, wait_until

from bench.terminal import Terminal
from groundstation import flightlog
from groundstation.tui.app import TuiOptions, make_app
from groundstation.tui.backend import DaemonClient, find_live
from groundstation.tui.screenshot import screen_text

HOVER_RMS_M = 0.02  # headless hover (groundstation/report.py, tests/test_flight_lockstep.py)
HOLD_WINDOW_S = 3.0


def cli_sets(tmp_path) -> list[str]:
    sets = ["--set", f"log.dir='{tmp_path}'"]
    for section, values in TEST_CONFIG.items():
        for k, v in values.items():
            sets += ["--set", f"{section}.{k}={v}"]
    return sets


def wait_for(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def live_socket(tmp_path):
    try:
        return find_live(tmp_path)
    except ConnectionError:
        return None


def hover_rms(log_dir, t0: float, t1: float) -> tuple[float, set[str]]:
    """RMS of the true position about the flight log's reference over [t0, t1], and the modes then."""
    log = flightlog.read(log_dir / "flight.csv")
    with (log_dir / "truth.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if t0 <= float(r["t_mono_s"]) <= t1]
    t = np.array(log["t_s"])
    tt = np.array([float(r["t_mono_s"]) for r in rows])
    p = np.array([[float(r[c]) for c in ("x_m", "y_m", "z_m")] for r in rows])
    ref = np.column_stack([np.interp(tt, t, log[c]) for c in ("xr_m", "yr_m", "zr_m")])
    modes = {m for m, ti in zip(log["mode"], t) if t0 <= ti <= t1}
    return float(np.sqrt(np.mean(np.sum((p - ref) ** 2, axis=1)))), modes


async def test_a_killed_tui_leaves_the_vehicle_holding_and_a_new_one_attaches_and_lands_it(tmp_path):
    term = Terminal([sys.executable, "-m", "groundstation.cli", "tui", "--sim", *cli_sets(tmp_path)])
    watcher = None
    try:
        path = await asyncio.to_thread(wait_for, lambda: live_socket(tmp_path), 30, "the TUI's daemon")
        watcher = DaemonClient(path, "view")  # a second screen, watching throughout
        watcher.connect()
        assert watcher.role == "view" and watcher.refused is None

        def mode() -> str | None:
            return watcher.latest[0].mode if watcher.latest else None

        await asyncio.to_thread(wait_for, lambda: watcher.latest and watcher.latest[0].connected, 15, "the vehicle")
        for _ in range(20):  # t into the terminal, until the TUI is up and takes it
            term.type("t")
            await asyncio.sleep(1.0)
            if mode() != "idle":
                break
        await asyncio.to_thread(wait_for, lambda: mode() == "position", 25, "position hold")

        # the TUI holds the controls: a second controller is refused, with the line saying by whom
        second = DaemonClient(path, "control")
        second.connect()
        try:
            assert second.role == "view"
            assert second.refused.startswith(f"refused: the controls are held by pid {term.pid} "), second.refused
            reply = await asyncio.wrap_future(second.hold())
            assert not reply.ok and reply.text.startswith("refused: view only"), reply
        finally:
            second.close()

        term.kill()  # no goodbye: its socket closes under it
        killed = time.monotonic()
        await asyncio.sleep(HOLD_WINDOW_S + 0.6)  # the truth log flushes every 0.5 s
        assert mode() == "position" and watcher.latest[0].armed and watcher.running
        rms, modes = hover_rms(path.parent, killed + 0.3, killed + HOLD_WINDOW_S)
        assert modes == {"position"} and rms < HOVER_RMS_M, (rms, modes)
        events = (path.parent / "flight.events.txt").read_text()
        assert f"control: pid {term.pid} (since" in events and "lost (connection closed): 1 flying, holding" in events

        # a new TUI attaches (the newest live socket), gets the controls, shows it, and lands it
        client = DaemonClient(find_live(tmp_path))
        client.connect()
        assert client.role == "control" and client.refused is None
        app = make_app(client, TuiOptions())
        try:
            async with app.run_test(size=(100, 30)) as pilot:
                await wait_until(pilot, lambda: app.latest.mode == "position", 3, "the vehicle holding")
                await pilot.pause(0.2)
                text = screen_text(app)
                assert "POSITION" in text and "ARMED" in text, text
                assert any("lost (connection closed)" in e.text for e in app.recent_events)  # the log, replayed
                assert len(app.history.samples) > 50  # and the plot's last seconds
                await key(pilot, "q")
                await pilot.pause(0.15)
                assert "QUIT?" in screen_text(app)
                await key(pilot, "l")
                await wait_until(pilot, lambda: not app.is_running, 30, "the landing, then the exit")
        finally:
            if app.hand is not None:
                app.hand.close()
            client.close()
        assert app.quit_how == "stopped"
        await asyncio.to_thread(wait_for, lambda: not watcher.running, 15, "the daemon to end")
        assert watcher.stop_reason == "shut down by the operator"
        pid = watcher.about["pid"]
        await asyncio.to_thread(wait_for, lambda: not alive(pid), 15, "the daemon's process (and its simulator) to end")
        with (path.parent / "truth.csv").open() as f:
            last = list(csv.DictReader(f))[-1]
        assert last["armed"] == "0" and abs(float(last["z_m"])) < 0.05
        assert not path.exists()  # it cleaned up its socket
    finally:
        if watcher is not None:
            watcher.close()
            await asyncio.to_thread(stop_pid, watcher.about["pid"])  # should it still fly after a failure
        term.close()


def test_attach_takes_the_ground_station_as_it_is_and_says_when_there_is_none(tmp_path, capsys):
    from groundstation import cli

    assert cli.main(["tui", "--attach", "--sim"]) == 2
    assert "--attach takes the ground station as it is: no --sim" in capsys.readouterr().err
    (tmp_path / "stale.sock").touch()  # not a ground station: skipped
    assert cli.main(["tui", "--attach", "--set", f"log.dir='{tmp_path}'"]) == 2
    assert f"no ground station answers under {tmp_path}/" in capsys.readouterr().err


def test_a_daemon_that_cannot_start_is_one_line_of_its_own(tmp_path, capsys):
    import socket

    from groundstation import cli

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        code = cli.main(["tui", "--vehicle", f"udpin:127.0.0.1:{port}", "--set", f"log.dir='{tmp_path}'"])
    err = capsys.readouterr().err
    assert code == 2 and "groundstation: error: the ground station did not start: groundstation daemon: error:" in err
    assert "Address already in use" in err
