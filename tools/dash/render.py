"""Rendering the dashboard: a pure function from a FleetModel (and the time) to rich
renderables. No I/O; tests render synthetic models to text."""

from __future__ import annotations

import math
from collections import Counter

from rich.console import Console, ConsoleOptions, RenderableType, RenderResult
from rich.text import Text

from fleetform.tools.dash.frame import Frame, Line, beside, box
from fleetform.tools.dash.model import STALE_AGE, FleetModel

MODE_STYLE = {"flying": "green", "holding": "yellow", "lost": "bold red", "landed": "blue",
              "silent": "bold magenta", "fallback": "bold yellow"}


def _f(v: float, fmt: str = "{:.2f}", none: str = "-") -> str:
    return none if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


FLEET_COLS = (("id", 3), ("mode", 8), ("x", 7), ("y", 7), ("z", 5), ("vx", 6), ("vy", 6),
              ("vz", 6), ("tilt", 6), ("form err", 10), ("age", 8), ("in-loss", 8),
              ("loop", 7), ("jitter", 8))


def shown_agents(modes: dict[int, str], rows: int | None) -> tuple[list[int], list[int]]:
    """(the agents a table of ``rows`` lines shows, in id order; those it leaves out), of
    the agents in ``modes`` (id -> mode). A fleet taller than the table keeps its last line
    for the rest, and the agents not flying come first: a lost or landed agent of a hundred
    must not sit below the box's edge."""
    ids = sorted(modes)
    if rows is None or len(ids) <= rows:
        return ids, []
    ranked = sorted(ids, key=lambda i: modes[i] == "flying")  # stable: by id within each
    room = max(rows - 1, 0)
    return sorted(ranked[:room]), sorted(ranked[room:])


def rest_line(m: FleetModel, modes: dict[int, str], hidden: list[int]) -> str:
    """One line for the agents a table leaves out: how many in each mode, and the largest
    formation error among them."""
    count = Counter(modes[i] for i in hidden)
    line = f"+{len(hidden)} more: " + ", ".join(f"{k} {mode}" for mode, k in
                                                  sorted(count.items()))
    errs = [(e, i) for i in hidden if not math.isnan(e := m.formation_error(i))]
    if errs:
        e, i = max(errs)
        line += f"; largest form err {e * 100:.2f} cm (agent {i})"
    return line


def fleet_table(m: FleetModel, now: float, rows: int | None = None) -> Text:
    """One fixed-width line per agent (plain Text: a rich Table costs ~10x more to render,
    and the dashboard redraws ten times a second); at most ``rows`` lines below the header,
    the last of them for the agents that do not fit (``shown_agents``)."""
    out = Text(no_wrap=True, overflow="crop")
    out.append(" ".join(f"{name:<{w}}" if k < 2 else f"{name:>{w}}"
                        for k, (name, w) in enumerate(FLEET_COLS)), "bold")
    modes = {i: a.mode(now) for i, a in m.agents.items()}
    shown, hidden = shown_agents(modes, rows)
    for i in shown:
        a = m.agents[i]
        mode = modes[i]
        out.append("\n")
        out.append(f"{i:<3} ")
        out.append(f"{mode:<8}", MODE_STYLE[mode])
        st = a.state
        if st is None:
            continue
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(st.att[0])
                                                     * math.cos(st.att[1])))))
        rate, jitter = a.loop_rate()
        loss = a.link_loss()
        err = m.formation_error(i)
        out.append(f" {st.pos[0]:>+7.2f} {st.pos[1]:>+7.2f} {st.pos[2]:>5.2f} "
                   f"{st.vel[0]:>+6.2f} {st.vel[1]:>+6.2f} {st.vel[2]:>+6.2f} "
                   f"{tilt:>5.1f}° {_f(err * 100, '{:.2f} cm'):>10} "
                   f"{(now - a.seen) * 1e3:>5.0f} ms ")
        out.append(f"{_f(loss * 100, '{:.0f} %'):>8}",
                   "red" if loss == loss and loss > 0.1 else "")
        out.append(f" {_f(rate, '{:.0f} Hz'):>7} {_f(jitter, '{:.1f} ms'):>8}")
    if hidden:
        out.append("\n" + rest_line(m, modes, hidden), "dim")
    return out


def link_matrix(m: FleetModel, width: int = 80) -> Text:
    """Receivers i down, senders j across; each edge shows the age of the data i used.
    A row's edges are those of the graph agent i last used (``FleetModel.row_topology``);
    a row still on another version than the one in force says so at its end. Cells narrow
    (ages without the unit) when the fleet is too wide for ``width``."""
    topo = m.active("topology")
    ids = sorted(m.agents)
    if 5 + 3 * len(ids) > width:  # not one column per sender: a list, the worst rows first
        return link_list(m)
    cell = max(3, min(6, (width - 5) // max(len(ids), 1)))
    unit = "ms" if cell >= 6 else ""
    lost = "LOST" if cell >= 5 else "--"
    out = Text(no_wrap=True, overflow="crop")
    out.append(f"links j->i ({topo.name} v{topo.version})" if topo else "no topology yet",
               "bold")
    out.append("\n i\\j" + "".join(f"{j:>{cell}}" for j in ids), "bold")
    for i in ids:
        row_topo, heard = m.row_in_neighbours(i)
        pin = row_topo.pinned.get(i) if row_topo else None
        out.append(f"\n{i:>3}{'*' if pin else ' '} ")
        for j in ids:
            if j not in heard:
                out.append(f"{'·':>{cell}}", "dim")
                continue
            age, loss = m.link(j, i)
            _, style = _link_cell(age, loss)
            text = lost if age is None else f"{age * 1e3:.0f}{unit}"
            out.append(f"{text:>{cell}}", style)
        if topo is not None and row_topo is not None and row_topo.version != topo.version:
            out.append(f" on v{row_topo.version}", "dim")
    if not unit:
        out.append(f"\nages in ms, {lost} = nothing to use", "dim")
    return out


def _link_cell(age: float | None, loss: float) -> tuple[int, str]:
    """(badness 0-2, style) of one link as the matrix and the list colour it."""
    if age is None:
        return 2, "bold red"
    if age > STALE_AGE or (loss == loss and loss > 0.5):
        return 2, "bold yellow"
    if loss == loss and loss > 0.05:
        return 1, "yellow"
    return 0, "green"


def link_list(m: FleetModel) -> Text:
    """The links of a fleet too wide for the matrix: a line of totals (links in use, how
    many have nothing to use or are stale, the oldest), then one line per receiver i,
    ``i <- j age ...``, those with a lost or stale link first, then by id."""
    topo = m.active("topology")
    out = Text(no_wrap=True, overflow="crop")
    out.append(f"links j->i ({topo.name} v{topo.version})" if topo else "no topology yet",
               "bold")
    rows, total, bad, oldest = [], 0, 0, None
    for i in sorted(m.agents):
        row_topo, heard = m.row_in_neighbours(i)
        cells = []
        for j in sorted(heard):
            age, loss = m.link(j, i)
            text = "LOST" if age is None else f"{age * 1e3:.0f}"
            cells.append((j, *_link_cell(age, loss), text))
            total += 1
            bad += cells[-1][1] == 2
            if age is not None and (oldest is None or age > oldest[0]):
                oldest = (age, j, i)
        pin = row_topo.pinned.get(i) if row_topo else None
        rows.append((max((c[1] for c in cells), default=0), i, pin, cells))
    out.append(f"\n{total} in use, {bad} lost or stale", "dim")
    if oldest is not None:
        out.append(f"\noldest {oldest[0] * 1e3:.0f} ms ({oldest[1]}->{oldest[2]}); ages in ms",
                   "dim")
    for _, i, pin, cells in sorted(rows, key=lambda r: (-r[0], r[1])):
        out.append(f"\n{i:>3}{'*' if pin else ' '}<-")
        for j, _, style, text in cells:
            out.append(f" {j}:")
            out.append(text, style)
    return out


def fleet_map(m: FleetModel, width: int, height: int, now: float) -> Text:
    """Top-down map: formation targets as '+', agents as their id (its last digit) or, past
    ten agents, as 'o', coloured by mode (as of ``now``) and those not flying drawn last, on
    top of any they overlap."""
    pts, targets = {}, {}
    form = m.active("formation")
    for i, a in m.agents.items():
        if a.state is None:
            continue
        pts[i] = a.state.pos[:2]
        if form is not None and i in form.offsets:
            targets[i] = a.state.target
    allp = list(pts.values()) + list(targets.values())
    if not allp:
        return Text("(no positions yet)", "dim")
    xs, ys = [p[0] for p in allp], [p[1] for p in allp]
    cx, cy = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2
    span = max(max(xs) - min(xs), (max(ys) - min(ys)) * width / height / 2, 1.0) * 1.2
    sx = (width - 1) / span
    sy = sx / 2  # terminal cells are about twice as tall as wide
    grid = [[" "] * width for _ in range(height)]
    marks: list[tuple[int, int, str]] = []

    def put(p, ch, style):
        c = int(round((p[0] - cx) * sx + (width - 1) / 2))
        r = int(round((height - 1) / 2 - (p[1] - cy) * sy))
        if 0 <= r < height and 0 <= c < width:
            grid[r][c] = ch
            marks.append((r, c, style))

    for p in targets.values():
        put(p, "+", "dim")
    modes = {i: m.agents[i].mode(now) for i in pts}
    for i in sorted(pts, key=lambda i: (modes[i] != "flying", i)):
        put(pts[i], str(i % 10) if len(pts) <= 10 else "o", MODE_STYLE[modes[i]])
    # one string, styled by span: a Text.append per cell costs more than the whole frame
    out = Text("\n".join("".join(row) for row in grid), no_wrap=True, overflow="crop")
    for r, c, style in marks:
        k = r * (width + 1) + c
        out.stylize(style, k, k + 1)
    out.append(f"\n{span:.1f} m across", "dim")
    return out


def sim_line(m: FleetModel, now: float) -> Text:
    st = m.status
    if st is None:
        where = m.endpoint or "the meeting point"
        return Text(f"waiting for fleet at {where} ...", "bold yellow")
    age = now - m.status_seen
    t = Text()
    t.append(f"{st.clock} ", "bold")
    t.append(f"t={st.t:7.2f} s  tick {st.tick}  ")
    t.append(f"rtf {st.rtf:.1f}x  physics {st.physics_hz:.0f} Hz  control {st.control_hz:.0f} Hz"
             f"  vehicles {len(st.vehicles)}  live agents {len(st.live_agents)}")
    if st.cmd_latency_p50_ms:
        t.append(f"  latency p50 {st.cmd_latency_p50_ms:.2f} ms")
    if st.failsafe:
        t.append(f"  FAILSAFE {st.failsafe}", "bold red")
    if age > 2.0:
        t.append(f"  (no status for {age:.0f} s)", "bold red")
    return t


def config_panel(m: FleetModel) -> Text:
    form, ref, faults = m.active("formation"), m.active("reference"), m.active("faults")
    t = Text()
    t.append("formation  ", "bold")
    t.append(f"{form.name} v{form.version}, altitude {form.altitude:.1f} m\n" if form
             else "none yet\n")
    t.append("reference  ", "bold")
    if ref:
        params = ", ".join(f"{k}={v:g}" for k, v in ref.params.items() if k != "t0")
        t.append(f"{ref.kind} v{ref.version} ({params})\n")
    else:
        t.append("none yet\n")
    t.append("faults     ", "bold")
    if faults and faults.rules:
        for r in faults.rules:
            src = "*" if r.src is None else r.src
            dst = "*" if r.dst is None else r.dst
            t.append(f"\n  {src}->{dst}: loss {r.loss * 100:.0f} %, delay {r.delay_ms:.0f} ms,"
                     f" jitter {r.jitter_ms:.0f} ms", "yellow")
    else:
        t.append("none")
    return t


def event_log(m: FleetModel, now: float, lines: int = 8) -> Text:
    t = Text()
    for ev in list(m.events)[-lines:]:
        t.append(f"{now - ev.wall:5.1f}s ", "dim")
        t.append(ev.text + "\n", "yellow" if ev.level == "warn" else "")
    return t if m.events else Text("(nothing yet)", "dim")


class Screenful:
    """The dashboard at whatever size the console has when it is drawn (so a resized
    terminal gets a re-laid-out screen on the next refresh)."""

    def __init__(self, m: FleetModel, now: float) -> None:
        self.m, self.now = m, now

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        height = options.height or options.size.height
        yield Frame(compose(self.m, self.now, options.max_width, height))


def render(m: FleetModel, now: float) -> RenderableType:
    """The whole screen: header, fleet table, then graph + config, map, events."""
    return Screenful(m, now)


def compose(m: FleetModel, now: float, width: int, height: int) -> list[Line]:
    """``height`` lines of ``width`` cells: the boxes of the dashboard, laid out."""
    header = Text()
    header.append("fleetform ", "bold cyan")
    header.append(f"[{m.source}] ")
    header.append_text(sim_line(m, now))
    table_h = min(max(len(m.agents), 1) + 3, 16)
    body_h = max(height - 3 - table_h, 0)
    if body_h < 3:  # too short for the lower boxes: the table takes the rest
        table_h, body_h = max(height - 3, 0), 0
    # the box's borders and the table's header take three of its lines
    lines = box(header, "", width, 3) + box(fleet_table(m, now, max(table_h - 3, 1)), "fleet",
                                            width, table_h)
    if body_h == 0:
        return lines[:height]
    cols = [width // 3, width // 3, width - 2 * (width // 3)]
    links_h = (body_h * 3 + 2) // 5
    cfg_h = body_h - links_h
    if cfg_h < 3:  # no room for two boxes on the left: the graph only
        links_h, cfg_h = body_h, 0
    left = box(link_matrix(m, cols[0] - 4), "graph", cols[0], links_h)
    if cfg_h:
        left += box(config_panel(m), "formation / reference / faults", cols[0], cfg_h)
    mid = box(fleet_map(m, max(cols[1] - 4, 8), max(body_h - 3, 3), now), "map (+ = target)",
              cols[1], body_h)
    right = box(event_log(m, now, max(body_h - 2, 1)), "events (s ago)", cols[2], body_h)
    return (lines + beside(left, mid, right))[:height]
