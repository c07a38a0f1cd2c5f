"""The TUI on its own daemon (a separate process, as `groundstation tui --sim` starts it), which flies
the simulated vehicle over UDP, driven by the Pilot: keys fly it, a hand push shows as interaction,
kill needs its confirmation key and disarms, and quitting asks, then lands first."""

from __future__ import annotations

import asyncio
import csv

from textual.widgets import Input, Static
from tui_helpers import key, wait_until

from groundstation.tui.screenshot import screen_text
from groundstation.tui.widgets import ParamEditor


def truth_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


async def auto_repeat(app, key: str, period_s: float = 0.05) -> None:
    while True:
        await asyncio.sleep(period_s)
        app.hand.press(key)


def force_bar_line(app) -> str:
    return next(line for line in screen_text(app).splitlines() if line.lstrip().startswith("|f̂|"))


async def test_keys_take_off_a_push_shows_interaction_and_quit_lands_first(live_app):
    app, flight = live_app
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: app.latest.connected, 10, "the vehicle's heartbeat")
        assert "IDLE" in screen_text(app) and "disarmed" in screen_text(app)

        # run-time edit: out of range is one line of ConfigError and changes nothing
        await key(pilot, "e")
        editor, line = app.query_one(ParamEditor), app.query_one("#edit-input", Input)
        assert editor.is_open and line.value.startswith("M=0.5,0.5,0.5 D=0.5,0.5,0.5")
        line.value = "M=0"
        await key(pilot, "enter")  # the daemon validates it, and answers
        await wait_until(pilot, lambda: str(app.query_one("#edit-msg", Static).render()) != "", 2, "the answer")
        message = str(app.query_one("#edit-msg", Static).render())
        assert message == "[admittance] mass_kg = 0.0: must be > 0.0", message
        await pilot.pause(0.3)
        assert editor.is_open and app.latest.mass == (0.5, 0.5, 0.5)
        # valid but unstable (no damping, no stiffness: a double integrator): refused with its reason
        line.value = "D=0"
        await key(pilot, "enter")
        await wait_until(pilot, lambda: "admittance block" in str(app.query_one("#edit-msg", Static).render()), 2,
                         "the near-hover verdict")
        message = str(app.query_one("#edit-msg", Static).render())
        assert message.startswith("refused: axis x, admittance block: unstable, eigenvalue"), message
        assert app.latest.damping == (0.5, 0.5, 0.5)
        line.value = "M=0.8 D=1.0 dwell=0.25"  # a valid change takes effect at once, and is logged
        await key(pilot, "enter")
        await wait_until(pilot, lambda: app.latest.mass == (0.8, 0.8, 0.8) and app.latest.damping == (1.0, 1.0, 1.0)
                         and app.latest.dwell == 0.25, 2.0, "the new M, D and dwell in force")
        assert not editor.is_open
        assert "M 0.80 0.80 0.80 kg  D 1.00 1.00 1.00" in screen_text(app)

        # take-off by key reaches position mode
        await key(pilot, "t")
        await wait_until(pilot, lambda: app.latest.mode == "position", 25, "position mode")
        assert app.latest.armed and app.latest.flight_mode == "OFFBOARD"
        assert "POSITION" in screen_text(app) and "ARMED" in screen_text(app)
        await key(pilot, "a")
        await wait_until(pilot, lambda: not app.latest.admittance_enabled, 2, "admittance off")
        await key(pilot, "a")
        await wait_until(pilot, lambda: app.latest.admittance_enabled, 2, "admittance on")

        # a hand push (↑ held: north) turns the mode to interaction and the bar over the threshold
        await key(pilot, "up")
        repeat = asyncio.create_task(auto_repeat(app, "up"))  # the terminal's auto-repeat while held
        try:
            await wait_until(pilot, lambda: app.latest.mode == "interaction", 5, "interaction under a 1.5 N push")
            await pilot.pause(0.15)  # the screen refreshes at 10 Hz
        finally:
            repeat.cancel()
        frame, text = app.latest, screen_text(app)
        assert "INTERACTION" in text
        assert frame.f_hat_norm > frame.threshold and frame.f_hat[0] > 0.5
        bar = force_bar_line(app)
        assert "█" in bar[bar.index("┃") + 1:], bar  # filled beyond the threshold mark
        assert frame.hand == (1.5, 0.0, 0.0)
        app.hand.release()
        await key(pilot, "h")  # hold: leave interaction, freeze the reference
        await wait_until(pilot, lambda: app.latest.mode == "position", 2, "position after hold")
        assert app.latest.position[0] > 0.05  # it gave way northwards

        # quit asks (it flies); l lands first, and it exits only once the vehicle is down and disarmed
        await key(pilot, "q")
        await pilot.pause(0.15)
        assert "QUIT? l land f fly Esc" in screen_text(app) and app.latest.mode == "position"
        await key(pilot, "escape")  # stays
        await pilot.pause(0.15)
        assert "QUIT?" not in screen_text(app) and app.is_running
        await key(pilot, "q", "l")
        await pilot.pause(0.3)
        assert app.is_running and app.latest.mode == "landing"
        await wait_until(pilot, lambda: not app.is_running, 30, "the app to exit after landing")
    assert app.quit_how == "stopped" and flight.child.wait(15) == 0  # its daemon ends with it
    rows = truth_rows(flight.truth_log)
    assert rows[-1]["armed"] == "0" and abs(float(rows[-1]["z_m"])) < 0.05
    events = (flight.dir / "flight.events.txt").read_text()
    for text in ("operator: arm + take-off", "tuning [admittance]", "applied", "tuning [switching]", "interaction: |f|",
                 "hold (operator)", "operator: land", "touchdown", "disarmed"):
        assert text in events, text
    # each command the screen sent was acknowledged by the ground station, in the screen's log
    shown = [e.text for e in app.recent_events]
    for cmd in ("edit", "takeoff", "admittance", "hold", "land"):
        assert f"ack {cmd}: accepted by the ground station" in shown, cmd
    assert "edit: [admittance] mass_kg = 0.0: must be > 0.0" in shown  # and the refused one, refused


async def test_kill_needs_y_within_two_seconds_then_disarms(live_app):
    app, flight = live_app
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: app.latest.connected, 10, "the vehicle's heartbeat")
        await key(pilot, "t")
        await wait_until(pilot, lambda: app.latest.position[2] < -0.3, 20, "the vehicle in the air")
        await key(pilot, "k")
        await pilot.pause(0.2)
        assert "KILL? press y" in screen_text(app), screen_text(app)
        await pilot.pause(2.2)  # no y: nothing happens
        assert app.latest.armed and "KILL?" not in screen_text(app)
        await key(pilot, "k", "y")
        sent = app.backend.kill_sent_t
        await wait_until(pilot, lambda: not app.latest.armed, 3, "the vehicle's heartbeat to report disarmed")
        await pilot.pause(0.3)
        assert app.latest.mode == "landed"
        await key(pilot, "q")  # not flying: exits at once
        await wait_until(pilot, lambda: not app.is_running, 3, "the app to exit")
    assert flight.child.wait(15) == 0
    rows = truth_rows(flight.truth_log)
    assert rows[-1]["armed"] == "0"
    assert any(r["armed"] == "1" and float(r["z_m"]) < -0.3 for r in rows)  # it was killed in the air
    # from the kill leaving the screen to the vehicle disarmed, on the one monotonic clock of this
    # machine (the truth log's t_mono_s: a row every 10 ms, so this overstates it by up to 10 ms)
    disarmed = next(float(r["t_mono_s"]) for r in rows if float(r["t_mono_s"]) > sent and r["armed"] == "0")
    assert disarmed - sent < 0.05, disarmed - sent
    events = (flight.dir / "flight.events.txt").read_text()
    assert "kill not confirmed: cancelled" not in events  # a UI message, not a flight event...
    assert "KILL: forced disarm" in events and "kill acknowledged" in events
    shown = [e.text for e in app.recent_events]
    assert any(t.startswith("ack kill: accepted by the ground station") for t in shown), shown
