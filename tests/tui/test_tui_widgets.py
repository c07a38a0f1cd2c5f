"""The widgets on their own: the force bar, the braille plot, frames and the layout at 80×24 and up."""

from __future__ import annotations

from groundstation.tui.frame import Frame, History, Sample
from groundstation.tui.screenshot import screen_text
from groundstation.tui.widgets.base import INTERACTION_SHADE, THRESHOLD
from groundstation.tui.widgets.forcebar import bar, bar_scale
from groundstation.tui.widgets.plot import GUTTER, draw_plot
from tui_helpers import static_app


def test_the_bar_fills_past_the_threshold_mark_only_above_the_threshold():
    below, above = bar(0.2, 1.5, 30, "green", 0.3).plain, bar(0.9, 1.5, 30, "orange", 0.3).plain
    assert below.index("┃") == above.index("┃") == 6  # 0.3 of 1.5 N across 30 cells
    assert "█" not in below[7:] and above[7:18] == "█" * 11
    assert bar(3.0, 1.5, 10, "orange").plain.endswith("▶")  # off the scale
    assert bar_scale(0.3) == 1.5 and bar_scale(1.0) == 5.0


def test_the_plot_shades_interaction_and_marks_the_threshold():
    now, span = 100.0, 15.0
    samples = [Sample(now - span + 0.05 * i, (1.0 if 5 < 0.05 * i < 8 else 0.0, 0.0, 0.0),
                      1.0 if 5 < 0.05 * i < 8 else 0.0, 5.3 < 0.05 * i < 8.3) for i in range(301)]
    text = draw_plot(samples, now, span, 0.3, 80, 8)
    lines = text.plain.split("\n")
    assert len(lines) == 8 and all(len(line) == 80 for line in lines)
    assert lines[0].startswith(" +1.5┤") and lines[-1].startswith(" -1.5┤")
    assert any(line.startswith(" 0.30┤") for line in lines)
    shaded = set()
    for span_ in text.spans:
        if INTERACTION_SHADE in str(span_.style):
            shaded.update((span_.start + i) % 81 - GUTTER for i in range(span_.end - span_.start))
    columns = 80 - GUTTER
    assert shaded and min(shaded) >= int(5.2 / span * columns) and max(shaded) <= int(8.5 / span * columns) + 1
    assert any(THRESHOLD in str(s.style) for s in text.spans)
    assert draw_plot(samples, now, span, 0.3, 80, 8) == text  # deterministic


def test_frames_round_trip_and_the_history_keeps_its_span():
    f = Frame(t=5.0, mode="interaction", f_hat=(1.0, 0.0, 0.0), f_hat_norm=1.0, hand=(1.5, 0.0, 0.0))
    assert Frame.from_dict(f.as_dict()) == f and f.flying and f.interacting
    h = History(span_s=15.0)
    for i in range(400):
        h.add(Frame(t=0.1 * i))
        h.add(Frame(t=0.1 * i))  # the same frame twice is one sample
    assert 159 <= len(h.samples) <= 161 and h.samples[0].t >= 39.9 - 16.0 - 1e-9


async def test_every_panel_fits_80x24_and_the_plot_and_log_grow_with_the_terminal():
    regions = {}
    for size in ((80, 24), (140, 44)):
        app = static_app()
        async with app.run_test(size=size) as pilot:
            app.show(Frame(t=1.0, connected=True, mode="position"))
            await pilot.pause()
            regions[size] = {w: app.query_one(f"#{w}").region for w in
                             ("mode", "vehicle", "forcebar", "plot", "state", "params", "log")}
            text = screen_text(app)
            for needle in ("POSITION", "PX4", "|f̂|", "dwell", "last 15 s", "pos", "ref", "vel", "M 0.50",
                           "threshold 0.30 N", "log", "t take off", "k KILL", "q quit"):
                assert needle in text, needle
        for name, r in regions[size].items():
            assert r.height > 0 and r.right <= size[0] and r.bottom <= size[1] - 1, (size, name, r)
    small, big = regions[(80, 24)], regions[(140, 44)]
    assert small["plot"].height >= 7 and small["log"].height >= 3
    assert big["plot"].height > small["plot"].height and big["log"].height > small["log"].height
    assert big["plot"].width == 140
