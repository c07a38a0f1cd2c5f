"""Screen captures of the running app: plain text (for the snapshot tests) and PNG (for the docs).

`screen_text(app)` is the screen as characters, one line per row. `save_png(app, path)` draws the
same cells with their colours in DejaVu Sans Mono (Pillow), so the picture does not depend on an SVG
renderer's handling of spaces and fonts; `app.save_screenshot()` gives the SVG.
"""

from __future__ import annotations

from pathlib import Path

from rich.color import Color
from rich.segment import Segment

FONT_DIRS = ("/usr/share/fonts/truetype/dejavu", "/usr/share/fonts/dejavu", "/usr/share/fonts/TTF")


def screen_lines(app) -> list[list[Segment]]:
    """The screen as rows of Rich segments (the same compositor output `export_screenshot` renders)."""
    from textual._compositor import visible_screen_stack  # noqa: PLC0415 - Textual internals, for captures only

    visible_screen_stack.set(app._background_screens)
    return [list(strip) for strip in app.screen._compositor.render_strips()]


def screen_text(app) -> str:
    return "\n".join("".join(seg.text for seg in line).rstrip() for line in screen_lines(app)) + "\n"


def _rgb(color: Color | None, default: tuple[int, int, int]) -> tuple[int, int, int]:
    if color is None or color.is_default:
        return default
    t = color.get_truecolor()
    return (t.red, t.green, t.blue)


def _font(bold: bool, size: int):
    from PIL import ImageFont

    name = "DejaVuSansMono-Bold.ttf" if bold else "DejaVuSansMono.ttf"
    for d in FONT_DIRS:
        p = Path(d) / name
        if p.exists():
            return ImageFont.truetype(str(p), size)
    return ImageFont.load_default()


_DOTS = ((0, 0, 0x01), (0, 1, 0x02), (0, 2, 0x04), (1, 0, 0x08), (1, 1, 0x10), (1, 2, 0x20), (0, 3, 0x40),
         (1, 3, 0x80))


def _braille(draw, bits: int, x0: int, y0: int, w: int, h: int, fill) -> None:
    r = max(1, w // 6)
    for col, row, bit in _DOTS:
        if bits & bit:
            cx, cy = x0 + (col + 0.5) * w / 2, y0 + (row + 0.5) * h / 4
            draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=fill)


def save_png(app, path: str | Path, cell_w: int = 10, cell_h: int = 20) -> Path:
    """Draw the screen cell by cell into a PNG (needs Pillow and, for a good result, DejaVu Sans Mono)."""
    from PIL import Image, ImageDraw
    from rich.cells import cell_len

    lines = screen_lines(app)
    width, height = app.size
    fg0, bg0 = (224, 224, 224), (18, 18, 18)
    img = Image.new("RGB", (width * cell_w, height * cell_h), bg0)
    draw = ImageDraw.Draw(img)
    fonts = {b: _font(b, int(cell_h * 0.8)) for b in (False, True)}
    for row, line in enumerate(lines):
        x = 0
        for seg in line:
            style = seg.style
            fg = _rgb(style.color if style else None, fg0)
            bg = _rgb(style.bgcolor if style else None, bg0)
            if style is not None and style.reverse:
                fg, bg = bg, fg
            bold = bool(style and style.bold)
            for ch in seg.text:
                w = max(cell_len(ch), 0)
                if w == 0:  # a combining mark: draw it over the previous cell
                    draw.text(((x - 1) * cell_w, row * cell_h), ch, font=fonts[bold], fill=fg)
                    continue
                y0 = row * cell_h
                draw.rectangle([x * cell_w, y0, (x + w) * cell_w - 1, y0 + cell_h - 1], fill=bg)
                if 0x2800 <= ord(ch) <= 0x28FF:  # braille: draw the dots (few monospace fonts have them)
                    _braille(draw, ord(ch) - 0x2800, x * cell_w, y0, cell_w, cell_h, fg)
                elif ch != " ":
                    draw.text((x * cell_w, y0 + 1), ch, font=fonts[bold], fill=fg)
                x += w
    path = Path(path)
    img.save(path)
    return path
