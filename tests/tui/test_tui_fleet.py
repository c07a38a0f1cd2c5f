"""The fleet view: three simulated vehicles (one `sim-vehicle --count 3` over UDP, flown by the TUI's
daemon) in one TUI.

The table has a row per vehicle; its cursor selects the vehicle of the detailed view, the edit line
and the push keys; take-off and kill act on all of them; a push moves the selected vehicle only."""

from __future__ import annotations

import asyncio
import csv

from textual.widgets import Input
from tui_helpers import FLEET_SIZE, key, static_app, wait_until

from groundstation.tui.frame import Frame
from groundstation.tui.screenshot import screen_text
from groundstation.tui.widgets import ParamEditor
from groundstation.tui.widgets.fleet import FAILSAFE_ROW, INTERACTION_ROW, FleetTable

BODIES = [f"quad{k}" for k in range(1, FLEET_SIZE + 1)]


def table_rows(app) -> list[list[str]]:
    table = app.query_one(FleetTable)
    return [[str(getattr(c, "plain", c)) for c in table.get_row_at(i)] for i in range(table.row_count)]


def banner_line(app) -> str:
    return screen_text(app).splitlines()[FLEET_SIZE + 1]  # the table (header + rows), then the banner


async def auto_repeat(app, key_name: str, period_s: float = 0.05) -> None:
    while True:
        await asyncio.sleep(period_s)
        app.hand.press(key_name)


def truth_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


async def test_the_table_lists_every_vehicle_and_its_cursor_selects_the_detailed_view(fleet_app):
    app, flight = fleet_app
    async with app.run_test(size=(100, 30)) as pilot:
        await wait_until(pilot, lambda: len(app.frames) == FLEET_SIZE and all(f.connected for f in app.frames),
                         15, "every vehicle's heartbeat")
        # mocap and setpoints flow to and from each vehicle (Hz; the setpoint rate is over the last second)
        await wait_until(pilot, lambda: all(float(r[6]) > 50 and float(r[7]) > 50 for r in table_rows(app)), 3,
                         "mocap and setpoint rates in the table")
        rows = table_rows(app)
        assert [r[0] for r in rows] == ["1", "2", "3"] and [r[1] for r in rows] == BODIES
        assert all(r[2].strip() == "IDLE" and r[3] == "-" for r in rows), rows
        text = screen_text(app)
        for k, body in enumerate(BODIES, 1):
            assert any(line.split()[:2] == [str(k), body] for line in text.splitlines()), (k, text)
        footer = ("t take off all l land all h hold a admit. e edit k KILL ALL 1-9 vehicle q quit "
                  "↑↓←→⇞⇟ push")
        await wait_until(pilot, lambda: screen_text(app).splitlines()[-1] == footer, 2, "the fleet's footer")
        assert app.selected == 0 and app.latest.sysid == 1 and "v1 quad1" in banner_line(app)

        # number keys and [ ] move the cursor; the detailed view follows (banner, frame, plot history)
        positions = {}
        for keys, index in ((("3",), 2), (("left_square_bracket",), 1), (("right_square_bracket",), 2),
                            (("right_square_bracket",), 0), (("2",), 1)):
            await key(pilot, *keys)
            await pilot.pause(0.15)
            assert app.query_one(FleetTable).cursor_row == index and app.selected == index
            assert app.latest.sysid == index + 1 and app.latest.body == BODIES[index]
            assert f"v{index + 1} {BODIES[index]}" in banner_line(app)
            assert app.query_one("#plot").history is app.histories[index]
            positions[index] = app.latest.position
        spacing = [abs(positions[i][0] - positions[j][0]) + abs(positions[i][1] - positions[j][1])
                   for i, j in ((0, 1), (0, 2), (1, 2))]
        assert min(spacing) > 0.8, positions  # each its own vehicle: spawned on a 1 m grid
        assert app.hand.address[1] == int(flight.hand.rpartition(":")[2]) + 1  # vehicle 2's hand port

        # the edit line changes the selected vehicle only (vehicle 2)
        await key(pilot, "e")
        line = app.query_one("#edit-input", Input)
        assert app.query_one(ParamEditor).is_open and line.value.startswith("M=0.5,0.5,0.5")
        line.value = "threshold=0.45 M=0.8"
        await key(pilot, "enter")
        await wait_until(pilot, lambda: app.frames[1].threshold == 0.45, 2, "vehicle 2's new threshold")
        assert [f.threshold for f in app.frames] == [0.3, 0.45, 0.3]
        assert [f.mass for f in app.frames] == [(0.5,) * 3, (0.8,) * 3, (0.5,) * 3]
        await pilot.pause(0.15)
        assert [r[5].partition("/")[2] for r in table_rows(app)] == ["0.30", "0.45", "0.30"]
        await key(pilot, "q")  # nothing flies: exits at once
        await wait_until(pilot, lambda: not app.is_running, 3, "the app to exit")


async def test_take_off_flies_all_three_and_a_push_moves_only_the_selected_one(fleet_app):
    app, flight = fleet_app
    async with app.run_test(size=(100, 30)) as pilot:
        await wait_until(pilot, lambda: len(app.frames) == FLEET_SIZE and all(f.connected for f in app.frames),
                         15, "every vehicle's heartbeat")
        await key(pilot, "t")
        await wait_until(pilot, lambda: all(f.mode != "idle" for f in app.frames), 5, "all three to leave idle")
        await wait_until(pilot, lambda: all(f.mode == "position" for f in app.frames), 25, "all three holding")
        assert all(f.armed and f.flight_mode == "OFFBOARD" for f in app.frames)
        assert [r[2].strip() for r in table_rows(app)] == ["POSITION"] * FLEET_SIZE

        # push vehicle 2 north (↑ held): it, and only it, enters interaction
        await key(pilot, "2")
        await pilot.pause(0.15)
        before = [f.position for f in app.frames]
        seen: list[set[str]] = [set() for _ in range(FLEET_SIZE)]

        def watch() -> bool:
            for modes, f in zip(seen, app.frames):
                modes.add(f.mode)
            return app.frames[1].mode == "interaction"

        await key(pilot, "up")
        repeat = asyncio.create_task(auto_repeat(app, "up"))
        try:
            await wait_until(pilot, watch, 5, "vehicle 2 in interaction under a 1.5 N push")
            for _ in range(10):  # keep pushing 0.5 s: it gives way, the others do not move
                await pilot.pause(0.05)
                watch()
            await pilot.pause(0.1)  # the table: at the publish rate
            row_styles = [app.query_one(FleetTable).get_row_at(i)[1].style for i in range(FLEET_SIZE)]
        finally:
            repeat.cancel()
        app.hand.release()
        frames = app.frames
        assert seen[0] == {"position"} and seen[2] == {"position"}, seen
        assert frames[1].f_hat_norm > frames[1].threshold and frames[1].f_hat[0] > 0.5 and frames[1].hand is None
        assert app.latest.hand == (1.5, 0.0, 0.0)
        assert frames[0].f_hat_norm < frames[0].threshold and frames[2].f_hat_norm < frames[2].threshold
        assert frames[1].position[0] - before[1][0] > 0.05  # it gave way northwards
        assert abs(frames[0].position[0] - before[0][0]) < 0.05 and abs(frames[2].position[0] - before[2][0]) < 0.05
        assert row_styles == ["", INTERACTION_ROW, ""], row_styles  # the table highlights it

        # kill stops all of them (k, then y)
        await key(pilot, "k")
        await pilot.pause(0.15)
        assert "KILL ALL? press y" in screen_text(app)
        await key(pilot, "y")
        await wait_until(pilot, lambda: not any(f.armed for f in app.frames), 3, "all three disarmed")
        await pilot.pause(0.3)
        assert [f.mode for f in app.frames] == ["landed"] * FLEET_SIZE
        await key(pilot, "q")
        await wait_until(pilot, lambda: not app.is_running, 3, "the app to exit")
    assert flight.child.wait(15) == 0  # nothing flies: its daemon ended with it (the truth logs closed)
    for k in range(1, FLEET_SIZE + 1):
        rows = truth_rows(flight.truth_log.with_name(f"truth_{k}.csv"))
        assert rows[-1]["armed"] == "0" and any(r["armed"] == "1" and float(r["z_m"]) < -0.3 for r in rows), k
        events = (flight.dir / f"flight-v{k}.events.txt").read_text()
        for text in ("operator: arm + take-off", "operator: KILL confirmed", "KILL: forced disarm"):
            assert text in events, (k, text)
        assert ("interaction: |f|" in events) == (k == 2), k


async def test_the_table_highlights_interaction_and_failsafe_rows():
    app = static_app(vehicles=3)
    frames = (Frame(t=1.0, sysid=1, body="quad1", connected=True, mode="position", armed=True,
                    flight_mode="OFFBOARD", f_hat_norm=0.1, mocap_rate_hz=100, setpoint_rate_hz=100),
              Frame(t=1.0, sysid=2, body="quad2", connected=True, mode="interaction", armed=True,
                    flight_mode="OFFBOARD", f_hat_norm=1.2, mocap_rate_hz=100, setpoint_rate_hz=100),
              Frame(t=1.0, sysid=3, body="quad3", connected=True, mode="failsafe", armed=True,
                    flight_mode="AUTO.LAND", failsafe_reason="mocap lost for 0.52 s", mocap_rate_hz=0))
    async with app.run_test(size=(100, 30)) as pilot:
        app.show_fleet(frames)
        await pilot.pause()
        table = app.query_one(FleetTable)
        assert [str(table.get_row_at(i)[1]) for i in range(3)] == ["quad1", "quad2", "quad3"]
        assert [table.get_row_at(i)[1].style for i in range(3)] == ["", INTERACTION_ROW, FAILSAFE_ROW]
        text = screen_text(app)
        assert "1.20/0.30" in text and "mocap lost for 0.52 s" in text and "AUTO.LAND" in text
        assert "v1 quad1" in text and "POSITION" in text  # the detailed view: the first vehicle


def test_the_cli_checks_the_fleet_before_anything_starts(capsys):
    from groundstation import cli

    assert cli.main(["tui", "--sim", "--vehicles", "0"]) == 2
    assert "--vehicles 0: expected 1..255" in capsys.readouterr().err
    assert cli.main(["tui", "--vehicles", "3", "--vehicle", "udpin:127.0.0.1:14540"]) == 2
    assert "names one vehicle's link" in capsys.readouterr().err
