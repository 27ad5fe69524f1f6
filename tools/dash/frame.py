"""Composing the dashboard's screen: boxes of text, cut to size and joined side by side.

rich's Layout and Panel re-measure and re-split every region on every refresh: 6-7 ms a
frame for this screen on this machine, most of the dashboard's CPU at 10 frames a second.
The screen is a few fixed boxes of text, so this module turns each box's ``Text`` straight
into lines of pieces of known width, and the frame into Segments. Pure: no I/O.
"""

from __future__ import annotations

from collections.abc import Sequence

from rich.cells import cell_len
from rich.console import Console, ConsoleOptions, RenderResult
from rich.segment import Segment
from rich.style import Style
from rich.text import Text

Piece = tuple[str, "str | Style"]  # text and its style ("" = none)
Line = list[Piece]


def _width(s: str) -> int:
    return len(s) if s.isascii() else cell_len(s)


def text_lines(text: Text) -> list[Line]:
    """A Text's lines as pieces, each with its own style combined with the Text's base
    style. Overlapping spans (which the dashboard never writes) go through rich itself."""
    plain, spans, base = text.plain, sorted(text.spans, key=lambda s: s.start), text.style
    pieces: list[Piece] = []
    at = 0
    for sp in spans:
        if sp.start < at:
            return _lines_via_rich(text)
        if sp.start > at:
            pieces.append((plain[at:sp.start], base))
        if sp.end > sp.start:
            pieces.append((plain[sp.start:sp.end], _combine(base, sp.style)))
        at = sp.end
    if at < len(plain):
        pieces.append((plain[at:], base))
    lines: list[Line] = [[]]
    for s, style in pieces:
        parts = s.split("\n")
        for k, part in enumerate(parts):
            if k:
                lines.append([])
            if part:
                lines[-1].append((part, style))
    return lines


def _combine(base: str | Style, style: str | Style) -> str | Style:
    if not base:
        return style
    if not style:
        return base
    return Style.combine([_as_style(base), _as_style(style)])


def _as_style(s: str | Style) -> Style:
    return s if isinstance(s, Style) else Style.parse(s)


def _lines_via_rich(text: Text) -> list[Line]:
    console = Console(width=10_000, color_system="truecolor", file=_NULL)
    return [[(seg.text, seg.style or "") for seg in line.render(console)]
            for line in text.split("\n", allow_blank=True)]


def fit(line: Line, width: int) -> Line:
    """Crop or pad ``line`` to exactly ``width`` cells."""
    out: Line = []
    left = width
    for s, style in line:
        w = _width(s)
        if w > left:
            if s.isascii():
                s = s[:left]
            else:
                while cell_len(s) > left:
                    s = s[:-1]
            w = _width(s)
        if w:
            out.append((s, style))
            left -= w
        if left <= 0:
            break
    if left > 0:
        out.append((" " * left, ""))
    return out


def box(content: Text, title: str, width: int, height: int, border: str = "") -> list[Line]:
    """``content`` in a rounded box of exactly ``width`` x ``height`` cells, with one cell
    of padding on each side, cropped to fit."""
    if width < 4 or height < 2:
        return [[(" " * max(width, 0), "")] for _ in range(max(height, 0))]
    inner = width - 4
    if title and inner > len(title) + 2:
        rest = width - 4 - len(title)
        top: Line = [("╭" + "─" * (rest // 2), border), (f" {title} ", "bold"),
                     ("─" * (rest - rest // 2) + "╮", border)]
    else:
        top = [("╭" + "─" * (width - 2) + "╮", border)]
    body = text_lines(content)
    out = [top]
    for k in range(height - 2):
        out.append([("│ ", border), *fit(body[k] if k < len(body) else [], inner),
                    (" │", border)])
    out.append([("╰" + "─" * (width - 2) + "╯", border)])
    return out


def beside(*columns: Sequence[Line]) -> list[Line]:
    """Columns of equal height joined line by line."""
    return [[p for line in row for p in line] for row in zip(*columns, strict=True)]


class Frame:
    """A renderable made of ready lines: what rich draws is exactly these cells."""

    def __init__(self, lines: list[Line]) -> None:
        self.lines = lines

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        # one segment per run of equal style: rich's cost is per segment, not per cell
        styles: dict = {}
        for line in self.lines:
            run, run_style = [], None
            for s, style in line:
                if style != run_style and run:
                    yield Segment("".join(run), styles[run_style])
                    run = []
                if style not in styles:
                    styles[style] = console.get_style(style, default=Style.null()) \
                        if style else Style.null()
                run_style = style
                run.append(s)
            if run:
                yield Segment("".join(run), styles[run_style])
            yield Segment.line()


class _Null:
    def write(self, _s: str) -> int:
        return 0

    def flush(self) -> None:
        pass


_NULL = _Null()
