"""Recorded screens: a frame, the plot's history and the log lines, as JSON, and a tool that records
them (and the docs' screenshot) from a real flight of the simulated vehicle.

    python -m groundstation.tui.record OUT_DIR [--size 100x30] [--no-json] [--no-screenshot]

flies `sim-vehicle` from the TUI (take-off by key, two hand pushes), and writes position.json and
interaction.json (what the snapshot tests render) and tui.svg / tui.png (the interaction screen).
The docs' screenshot: `... record docs --no-json`; the snapshot tests' recordings:
`... record tests/tui/snapshots --size 80x24 --no-screenshot`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
import time
from pathlib import Path

from groundstation.tui.backend import Event
from groundstation.tui.frame import Frame, Sample


def dump(app) -> dict:
    return {
        "t0": app.t0,
        "size": list(app.size),
        "frame": app.latest.as_dict(),
        "samples": [[s.t, *s.f, s.norm, s.interacting] for s in app.history.samples],
        "events": [[e.t, e.text, e.kind] for e in app.recent_events],
    }


def load(data: dict) -> tuple[float, Frame, list[Sample], list[Event]]:
    samples = [Sample(t, (fx, fy, fz), n, bool(i)) for t, fx, fy, fz, n, i in data["samples"]]
    events = [Event(t, text, kind) for t, text, kind in data["events"]]
    return data["t0"], Frame.from_dict(data["frame"]), samples, events


async def _fly(out: Path, size: tuple[int, int], write_json: bool = True, screenshot: bool = True) -> None:
    from textual import events as tevents

    from groundstation import config
    from groundstation.tui.app import TuiOptions, make_app, start_daemon
    from groundstation.tui.backend import DaemonClient
    from groundstation.tui.screenshot import save_png

    work = Path(tempfile.mkdtemp(prefix="tui-record-"))
    child = start_daemon(config.load().replace("log", dir=str(work)), TuiOptions(), sim=True)
    child.wait_ready()
    client = DaemonClient(child.path)
    client.connect()
    app = make_app(client, TuiOptions())

    async def until(pred, timeout_s: float) -> None:
        t0 = time.monotonic()
        while not pred():
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError("the flight did not get there")
            await asyncio.sleep(0.05)

    async def push(key: str, seconds: float) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            app.hand.press(key)  # the terminal's auto-repeat
            await asyncio.sleep(0.05)

    try:
        async with app.run_test(size=size) as pilot:
            await until(lambda: app.latest.connected, 10)
            app.post_message(tevents.Key("t", "t"))
            await until(lambda: app.latest.mode == "position", 30)
            await pilot.pause(3.0)
            if write_json:
                (out / "position.json").write_text(json.dumps(dump(app)) + "\n")
            await push("up", 1.2)
            await pilot.pause(2.5)
            await push("right", 0.8)
            await until(lambda: app.latest.mode == "interaction", 3)
            await push("right", 0.4)
            if write_json:
                (out / "interaction.json").write_text(json.dumps(dump(app)) + "\n")
            if screenshot:
                app.save_screenshot("tui.svg", str(out))
                save_png(app, out / "tui.png")
            for k in ("q", "l"):  # quit: land first
                app.post_message(tevents.Key(k, k))
                await asyncio.sleep(0.1)
            await until(lambda: not app.is_running, 40)
    finally:
        app.hand.close()
        client.close()
        child.wait(30)
    print(f"recorded into {out} (flight logs in {work})")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m groundstation.tui.record", description=__doc__.split("\n\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("--size", default="100x30", help="terminal size WxH (default 100x30)")
    p.add_argument("--no-json", action="store_true", help="no position.json / interaction.json")
    p.add_argument("--no-screenshot", action="store_true", help="no tui.svg / tui.png")
    args = p.parse_args(argv)
    w, h = (int(v) for v in args.size.lower().split("x"))
    args.out.mkdir(parents=True, exist_ok=True)
    asyncio.run(_fly(args.out, (w, h), not args.no_json, not args.no_screenshot))
    return 0


if __name__ == "__main__":
    sys.exit(main())
