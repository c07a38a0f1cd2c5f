"""SVG snapshots of the main screen in position and interaction modes.

Deterministic: the screen is drawn from a recorded status (tests/tui/snapshots/*.json: a frame, the
plot's history and the log lines, recorded from a real flight of the simulated vehicle by
`python -m groundstation.tui.record`), not from a live flight. Compared: the SVG of
`App.export_screenshot()` with its content-hash ids normalised (plus a .txt of the screen, for
readable diffs). Regenerate after an intended change of the screen:

    UPDATE_SNAPSHOTS=1 .venv/bin/python -m pytest tests/tui/test_tui_snapshots.py
"""

from __future__ import annotations

import difflib
import json
import os
import re
from pathlib import Path

import pytest

from groundstation.tui import record
from groundstation.tui.app import GroundStationApp
from groundstation.tui.hand import Hand
from groundstation.tui.screenshot import screen_text

SNAPSHOTS = Path(__file__).parent / "snapshots"
UPDATE = os.environ.get("UPDATE_SNAPSHOTS") == "1"


def normalise(svg: str) -> str:
    return re.sub(r"terminal-\d+", "terminal", svg)


@pytest.mark.parametrize(("recording", "size"), [("position", (80, 24)), ("interaction", (80, 24)),
                                                  ("interaction", (120, 36))])
async def test_main_screen_snapshot(recording, size, tmp_path):
    t0, frame, samples, events = record.load(json.loads((SNAPSHOTS / f"{recording}.json").read_text()))
    hand = Hand(("127.0.0.1", 9))  # shows the push keys in the footer; sends nothing unless pressed
    app = GroundStationApp(t0=t0, hand=hand)
    try:
        async with app.run_test(size=size) as pilot:
            app.show(frame, samples, events)
            await pilot.pause()
            svg, text = normalise(app.export_screenshot(title="groundstation")), screen_text(app)
    finally:
        hand.close()
    name = f"{recording}_{size[0]}x{size[1]}"
    if UPDATE:
        (SNAPSHOTS / f"{name}.svg").write_text(svg)
        (SNAPSHOTS / f"{name}.txt").write_text(text)
    expected_text = (SNAPSHOTS / f"{name}.txt").read_text()
    (tmp_path / f"{name}.svg").write_text(svg)
    diff = "\n".join(difflib.unified_diff(expected_text.splitlines(), text.splitlines(), "expected", "actual",
                                          lineterm=""))
    assert text == expected_text, f"screen differs (actual SVG: {tmp_path / (name + '.svg')}):\n{diff}"
    assert svg == (SNAPSHOTS / f"{name}.svg").read_text(), (
        f"same characters, different styles: compare {tmp_path / (name + '.svg')} with {SNAPSHOTS / (name + '.svg')}")
