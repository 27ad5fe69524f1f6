"""The dashboard's rendering is a pure function of a FleetModel: synthetic models."""

import msgspec
from rich.console import Console

from fleetform.bus.messages import (
    FaultRule,
    Faults,
    Formation,
    NeighbourUse,
    SimStatus,
    State,
    Topology,
)
from fleetform.tools.dash.model import FleetModel
from fleetform.tools.dash.render import render
from fleetform.topology.named import TOPOLOGIES

NOW = 1000.0
L1 = Topology(seq=1, t=0, stamp=0, version=1, name="L1", n=3, edges=[(1, 0), (2, 1), (0, 2)],
              pinned={0: 1.0})
HLINE = Formation(seq=1, t=0, stamp=0, version=2, name="hline",
                  offsets={0: (0.0, 0.0), 1: (1.0, 0.0), 2: (2.0, 0.0)}, altitude=1.0)


def feed(m, ticks=30, silent=(), stale_links=(), lag=0.0):
    for k in range(ticks):
        for i in range(3):
            if i in silent and k > 5:
                continue
            nb = {}
            for j, dst in L1.edges:
                if dst == i and (j, i) not in stale_links:
                    nb[j] = NeighbourUse(seq=k, age=0.01)
            st = State(seq=k + 1, t=5 + k / 100, stamp=int((NOW - 1 + k / 100) * 1e9), id=i,
                       tick=500 + k, pos=(float(i) + 0.001 * k, 0.0, 1.0), vel=(0.0, 0.0, 0.0),
                       acc=(0.0, 0.0, 0.0), att=(0.0, 0.0, 0.0), topology_version=1,
                       formation_version=2, neighbours=nb, target=(float(i), 0.0))
            m.on_state(st, NOW - (5.0 if i in silent and k > 0 else 0.0) - lag)


def screen(m, width=130, height=36):
    c = Console(width=width, height=height, record=True, file=open("/dev/null", "w"))  # noqa: SIM115
    c.print(render(m, NOW), height=height)
    return c.export_text()


def model():
    m = FleetModel("tcp/127.0.0.1:7447")
    m.on_config(L1, NOW)
    m.on_config(HLINE, NOW)
    m.on_status(SimStatus(seq=1, t=5.3, stamp=0, clock="lockstep", tick=530, physics_hz=1000,
                          control_hz=100, rtf=7.5, vehicles=[0, 1, 2], live_agents=[0, 1, 2]),
                NOW)
    return m


def test_waiting_for_fleet():
    text = screen(FleetModel("tcp/127.0.0.1:7447"))
    assert "waiting for fleet at tcp/127.0.0.1:7447" in text


def test_healthy_fleet():
    m = model()
    feed(m)
    text = screen(m)
    assert "lockstep" in text and "L1 v1" in text and "hline v2" in text
    rows = [ln for ln in text.splitlines() if "flying" in ln]
    assert len(rows) == 3 and "lost" not in text and "LOST" not in text
    assert "100 Hz" in text  # control loop rate from the stamps


def test_lost_agent_and_stale_link():
    m = model()
    feed(m, silent=(2,))
    m.on_alive(2, False, NOW)
    text = screen(m)
    assert any("lost" in ln and ln.strip("│ ").startswith("2") for ln in text.splitlines())
    assert "agent 2 gone" in text


def test_link_not_used_is_marked_lost():
    m = model()
    feed(m, stale_links=((2, 1),))
    text = screen(m)
    assert "LOST" in text
    assert m.agents[1].link_loss(2) == 1.0 and m.agents[0].link_loss(1) == 0.0


def test_a_row_is_judged_on_the_graph_its_agent_used():
    """Just after a switch, the states showing it arrive one by one: an agent whose last
    state is still on L1 has its row drawn on L1 (not a just-added L2 edge as LOST)."""
    m = model()
    feed(m)  # every state on L1 (v1), up to t = 5.29
    l2 = Topology(seq=2, t=0, stamp=0, version=4, name="L2", n=3,
                  edges=[(2, 0), (0, 1), (1, 2)], pinned={0: 1.0}, t_apply=5.25)
    m.on_config(l2, NOW)
    assert m.active("topology").version == 4  # simd's clock (5.3 s) is past the switch
    text = screen(m)
    assert "L2 v4" in text and "LOST" not in text
    assert sum("on v1" in ln for ln in text.splitlines()) == 3
    # agent 0 reports the new graph but has nothing from its new in-neighbour 2 yet
    st = m.agents[0].state
    m.on_state(msgspec.structs.replace(st, seq=st.seq + 1, tick=st.tick + 1, t=5.3,
                                       topology_version=4, neighbours={}), NOW)
    assert m.row_topology(0) is l2 and m.row_topology(1).version == 1
    rows = [ln for ln in screen(m).splitlines() if "LOST" in ln]
    assert len(rows) == 1 and rows[0].split("│")[1].split()[0] == "0*", rows


def test_active_faults_shown():
    m = model()
    feed(m)
    m.on_config(Faults(seq=1, t=5, stamp=0, version=3, t_apply=5.0,
                       rules=[FaultRule(src=1, dst=0, loss=0.5, delay_ms=100.0)]), NOW)
    text = screen(m)
    assert "1->0: loss 50 %, delay 100 ms" in text


def test_copes_with_small_terminal():
    m = model()
    feed(m)
    assert "fleetform" in screen(m, width=60, height=20)


def test_switch_is_an_event_when_it_happens():
    """A scenario announces its switches in advance: the log says when each takes effect."""
    m = model()
    feed(m)
    l2 = Topology(seq=2, t=5, stamp=0, version=9, name="L2", n=3, t_apply=20.0,
                  edges=[(2, 0), (0, 1), (1, 2)], pinned={0: 1.0})
    m.on_config(l2, NOW)
    assert not any("now L2 v9" in e.text for e in m.events)
    assert "L1 v1" in screen(m)
    m.on_status(SimStatus(seq=2, t=20.01, stamp=0, clock="lockstep", tick=2001,
                          physics_hz=1000, control_hz=100, rtf=7.5, vehicles=[0, 1, 2],
                          live_agents=[0, 1, 2]), NOW + 1)
    assert [e.text for e in m.events if " now " in e.text][-1] == "t=20.00 topology now L2 v9"
    assert "L2 v9" in screen(m)


def test_fleet_table_shows_velocity():
    m = model()
    feed(m)
    st = m.agents[1].state
    m.on_state(msgspec.structs.replace(st, seq=st.seq + 1, tick=st.tick + 1,
                                       vel=(0.5, -0.25, 1.5)), NOW)
    row = next(ln for ln in screen(m).splitlines() if ln.strip("│ ").startswith("1 "))
    assert "+0.50  -0.25  +1.50" in row


def test_every_frame_fills_the_terminal_exactly():
    """Any size (a resized terminal): as many lines as rows, each exactly as wide, boxes
    closed on both sides."""
    from rich.cells import cell_len

    from fleetform.tools.dash.render import compose
    m = model()
    feed(m, silent=(2,))
    for width, height in [(150, 45), (131, 38), (80, 24), (60, 20), (40, 12), (200, 60),
                          (150, 10), (30, 8), (150, 13)]:
        lines = compose(m, NOW, width, height)
        assert len(lines) == height, (width, height)
        for line in lines:
            text = "".join(s for s, _ in line)
            assert cell_len(text) == width, (width, height, text)
            assert text[0] in "╭│╰" and text[-1] in "╮│╯", (width, height, text)


def test_an_agent_simd_reports_silent_is_shown_not_answering_then_back():
    m = FleetModel("tcp/127.0.0.1:7447")
    m.on_config(L1, NOW)
    m.on_config(HLINE, NOW)
    feed(m)
    status = SimStatus(seq=1, t=5.3, stamp=0, clock="realtime", tick=530, physics_hz=1000.0,
                       control_hz=100.0, rtf=1.0, vehicles=[0, 1, 2], live_agents=[0, 1, 2])
    m.on_status(status, NOW)
    assert m.agents[1].mode(NOW) == "flying"
    m.on_status(msgspec.structs.replace(status, seq=2, silent=[1]), NOW + 0.1)
    assert m.agents[1].mode(NOW + 0.1) == "silent"  # its token is still up: not "lost"
    assert any("agent 1 not answering" in e.text for e in m.events)
    text = render_text(m, NOW + 0.1)
    assert "silent" in text
    m.on_status(msgspec.structs.replace(status, seq=3, silent=[]), NOW + 0.2)
    assert m.agents[1].mode(NOW + 0.2) == "flying"
    assert any("agent 1 answers again" in e.text for e in m.events)


def render_text(m, now):
    con = Console(width=140, height=40, record=True, file=open("/dev/null", "w"))  # noqa: SIM115
    con.print(render(m, now))
    return con.export_text()


def test_an_agent_whose_controller_fails_is_shown_on_fallback():
    m = model()
    feed(m)
    st = m.agents[1].state
    m.on_state(msgspec.structs.replace(st, seq=st.seq + 1, tick=st.tick + 1, mode="fallback",
                                       controller_errors=3), NOW)
    text = screen(m)
    assert any(ln.strip("│ ").startswith("1   fallback") for ln in text.splitlines())
    assert "agent 1: flying -> fallback" in text  # and the change is an event


def test_a_link_counts_from_its_senders_first_state():
    """A lossless fleet just started: on the first tick nobody's state can have arrived, so
    that tick is no loss (it showed 1-3 %); a link silent once its sender flies is."""
    def fly(stale=()):
        m = model()
        for k in range(20):
            for i in range(3):
                nb = {j: NeighbourUse(seq=k, age=0.01) for j, dst in L1.edges
                      if dst == i and k > 0 and (j, i) not in stale}  # tick 0: nothing yet
                m.on_state(State(seq=k + 1, t=5 + k / 100, stamp=int((NOW - 1 + k / 100) * 1e9),
                                 id=i, tick=500 + k, pos=(float(i), 0.0, 1.0),
                                 vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), att=(0.0, 0.0, 0.0),
                                 topology_version=1, formation_version=2, neighbours=nb,
                                 target=(float(i), 0.0)), NOW)
        return m

    m = fly()
    assert all(m.agents[i].link_loss() == 0.0 for i in range(3))  # was 1/20 each
    assert fly(stale=((2, 1),)).agents[1].link_loss(2) == 1.0


def test_link_loss_counts_follow_the_window_exactly():
    """The running per-link counts equal a recount of the window as it slides."""
    import random

    from fleetform.tools.dash.model import WINDOW, AgentView

    rng = random.Random(4)
    a = AgentView(0)
    for _ in range(3 * WINDOW + 7):
        expected = {j for j in (1, 2, 3) if rng.random() < 0.8}
        a.note_use(expected, {j for j in expected if rng.random() < 0.6})
        for j in (1, 2, 3, None):
            exp = sum(1 for e, _ in a.used for k in e if j is None or k == j)
            got = sum(1 for e, g in a.used for k in e if (j is None or k == j) and k in g)
            want = 1.0 - got / exp if exp else float("nan")
            have = a.link_loss(j)
            assert (have != have and want != want) or abs(have - want) < 1e-12, (j, have, want)


def test_a_secured_dashboard_shows_only_what_the_operator_signed(tmp_path):
    """With the profile's verifier (fleet dash --secure), a formation a compromised agent
    answers with (signed with its own key, newer) is counted as rejected and never shown
    in force; the operator's of the same version still is."""
    from fleetform.bus.signing import ConfigSigner, ConfigVerifier
    from fleetform.tools.secure import init
    init(tmp_path / "p", 3, [[0, 1, 2]], ["127.0.0.1"], "tls/127.0.0.1:7447")
    operator = ConfigSigner.from_profile(tmp_path / "p")
    m = FleetModel("tls/127.0.0.1:7447",
                   verify=ConfigVerifier.from_profile(tmp_path / "p").problem)
    top, line = msgspec.structs.replace(L1), msgspec.structs.replace(HLINE)
    operator.sign(top)
    operator.sign(line)
    forged = msgspec.structs.replace(HLINE, version=9, name="forged")
    ConfigSigner((tmp_path / "p" / "agent-2.key").read_bytes()).sign(forged)
    m.on_config(top, NOW)
    m.on_config(forged, NOW)  # first, as a fast answer would be
    m.on_config(msgspec.structs.replace(forged, sig="", name="unsigned"), NOW)
    m.on_config(line, NOW)
    assert m.active("formation", 1.0).name == "hline"
    assert m.rejected == {"dash:fleet/formation": 2}


def test_a_fleet_taller_than_its_box_shows_who_is_not_flying_and_sums_up_the_rest():
    """40 agents in a 36-line terminal: the table has room for 12 and a line for the
    rest; agents 30 and 35, lost, are among the 12 (in id order), the line counts the
    other 28 by mode and names the largest error among them."""
    n = 40
    ring = Topology(seq=1, t=0, stamp=0, version=1, name="biring", n=n,
                    edges=TOPOLOGIES["biring"](n),
                    pinned={0: 1.0})
    line = Formation(seq=1, t=0, stamp=0, version=2, name="line",
                     offsets={i: (float(i), 0.0) for i in range(n)}, altitude=1.0)
    m = FleetModel("tcp/127.0.0.1:7447")
    m.on_config(ring, NOW)
    m.on_config(line, NOW)
    for i in range(n):
        off = 0.5 if i == 17 else 0.0  # agent 17 half a metre off its place
        m.on_state(State(seq=1, t=5.0, stamp=int(NOW * 1e9), id=i, tick=500,
                         pos=(i + off, 0.0, 1.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0),
                         att=(0.0, 0.0, 0.0), topology_version=1, formation_version=2,
                         target=(float(i), 0.0)), NOW)
    for i in (30, 35):
        m.on_alive(i, False, NOW)
    rows = [ln.strip("│ ") for ln in screen(m).splitlines()]
    ids = [int(r.split()[0]) for r in rows if r[:1].isdigit() and "°" in r]  # the table's
    assert ids == [*range(10), 30, 35]
    rest = [r for r in rows if r.startswith("+28 more")]
    assert rest and rest[0].startswith("+28 more: 28 flying; largest form err 48.75 cm "
                                       "(agent 17)"), rows


def test_a_fleet_too_wide_for_the_link_matrix_lists_its_links_worst_first():
    """40 agents on a bidirectional ring: no room for 40 columns, so the graph box lists
    each receiver's links; agent 12 heard nothing from 13 (LOST) and comes first, and the
    totals count 80 links, one of them lost."""
    n = 40
    ring = Topology(seq=1, t=0, stamp=0, version=1, name="biring", n=n,
                    edges=TOPOLOGIES["biring"](n),
                    pinned={0: 1.0})
    m = FleetModel("tcp/127.0.0.1:7447")
    m.on_config(ring, NOW)
    for i in range(n):
        nb = {j: NeighbourUse(seq=1, age=0.012 if (j, i) == (5, 4) else 0.01)
              for j in ((i + 1) % n, (i - 1) % n) if (j, i) != (13, 12)}
        m.on_state(State(seq=1, t=5.0, stamp=int(NOW * 1e9), id=i, tick=500,
                         pos=(float(i), 0.0, 1.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0),
                         att=(0.0, 0.0, 0.0), topology_version=1, formation_version=0,
                         neighbours=nb), NOW)
    text = screen(m, width=130, height=45)
    assert "80 in use, 1 lost or stale" in text and "oldest 12 ms (5->4); ages in ms" in text
    rows = [ln.split("│")[1].strip() for ln in text.splitlines() if "<-" in ln]
    assert rows[0].startswith("12 <- 11:10 13:LOST"), rows
    assert rows[1].startswith("0*<- 1:10 39:10"), rows


def test_what_happens_to_many_agents_at_once_is_one_event():
    """A hundred agents coming up, joining and taking off within a second: three lines,
    not three hundred (the log holds 200); one gone two seconds later has its own."""
    m = FleetModel("tcp/127.0.0.1:7447")

    def state(i, mode, k):
        return State(seq=k, t=5.0, stamp=int(NOW * 1e9), id=i, tick=500 + k,
                     pos=(float(i), 0.0, 1.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0),
                     att=(0.0, 0.0, 0.0), topology_version=1, formation_version=2, mode=mode)
    for i in range(100):
        m.on_alive(i, True, NOW + i / 200)
        m.on_state(state(i, "takeoff", 1), NOW + i / 200)
    for i in range(100):
        m.on_state(state(i, "flying", 2), NOW + 0.5 + i / 1000)
    m.on_alive(7, False, NOW + 2.5)
    assert [e.text for e in m.events] == ["agents 0-99 up", "agents 0-99 joined",
                                          "agents 0-99: takeoff -> flying", "agent 7 gone"]
    m.on_alive(9, False, NOW + 4.0)  # 1.5 s after 7's: a line of its own
    assert [e.text for e in m.events][-2:] == ["agent 7 gone", "agent 9 gone"]


def test_the_map_colours_each_agent_by_its_mode_and_marks_a_large_fleet_with_dots():
    from fleetform.tools.dash.render import MODE_STYLE, fleet_map
    m = model()
    feed(m, silent=(2,))
    m.on_alive(2, False, NOW)
    out = fleet_map(m, 38, 12, NOW)
    styled = {out.plain[s.start:s.end]: str(s.style) for s in out.spans}
    assert styled["2"] == MODE_STYLE["lost"] and styled["0"] == MODE_STYLE["flying"]
    big = FleetModel("tcp/127.0.0.1:7447")
    for i in range(40):
        big.on_state(State(seq=1, t=5.0, stamp=int(NOW * 1e9), id=i, tick=500,
                           pos=(float(i % 8), float(i // 8), 1.0), vel=(0.0, 0.0, 0.0),
                           acc=(0.0, 0.0, 0.0), att=(0.0, 0.0, 0.0), topology_version=1,
                           formation_version=2), NOW)
    grid = fleet_map(big, 38, 12, NOW).plain.rsplit("\n", 1)[0]
    assert grid.count("o") == 40 and not any(ch.isdigit() for ch in grid)


def test_the_dashboard_keeps_as_many_versions_as_the_agents_do():
    """A dashboard left on a fleet that is changed all day keeps the newest KEEP_PER_KIND
    formations, as each agent's book does, not every version ever sent (each frame looks
    through them); one older than all it keeps is passed over without an event."""
    from fleetform.scenarios.book import KEEP_PER_KIND

    m = model()
    n = KEEP_PER_KIND + 8
    for v in range(100, 100 + n):
        m.on_config(msgspec.structs.replace(HLINE, version=v, t_apply=(v - 100) / 100), NOW)
    assert sorted(m.formations) == list(range(100 + n - KEEP_PER_KIND, 100 + n))
    assert m.active("formation").version == 100 + n - 1
    events = len(m.events)
    m.on_config(msgspec.structs.replace(HLINE, version=100), NOW)
    assert 100 not in m.formations and len(m.events) == events
