"""The 3D scene is a pure function of a FleetModel; it decodes against foxglove's own
SceneUpdate schema (from the SDK) and shows what the fleet published."""

import math

import msgspec
from foxglove import messages as fm
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from fleetform.bus.messages import Reference, State, encode
from fleetform.tools.scene.draw import (
    PATH_POINTS,
    SceneFromMessages,
    fleet_metrics,
    link_rgb,
    scene_update,
)
from tests.tools.test_dash import HLINE, L1, NOW, feed, model


def decode(update):
    s = fm.SceneUpdate.get_schema()
    dec = DecoderFactory().decoder_for("protobuf", Schema(id=1, name=s.name,
                                                          encoding=s.encoding, data=s.data))
    return dec(update.encode())


def entities(m):
    return {e.id: e for e in decode(scene_update(m, NOW, 1_700_000_000_000_000_000)).entities}


def test_every_vehicle_target_link_and_the_error_are_drawn():
    m = model()
    feed(m)
    ents = entities(m)
    assert {"vehicle/0", "vehicle/1", "vehicle/2", "target/0", "target/1", "target/2",
            "links", "reference", "info"} == set(ents)
    for i in range(3):
        cube = ents[f"vehicle/{i}"].cubes[0]
        st = m.agents[i].state
        assert (cube.pose.position.x, cube.pose.position.y, cube.pose.position.z) == st.pos
        assert ents[f"vehicle/{i}"].texts[0].text == str(i)
        assert ents[f"vehicle/{i}"].frame_id == "world"
        sphere = ents[f"target/{i}"].spheres[0]
        assert (sphere.pose.position.x, sphere.pose.position.y) == st.target
    assert len(ents["links"].lines) == len(L1.edges)
    assert "hline" in ents["info"].texts[0].text and "cm" in ents["info"].texts[0].text
    assert ents["vehicle/0"].timestamp.seconds == 1_700_000_000


def test_a_link_not_used_is_red_and_fresh_ones_green():
    m = model()
    feed(m, stale_links=[(1, 0)])
    lines = entities(m)["links"].lines
    by_end = {(round(ln.points[0].x), round(ln.points[1].x)): ln.color for ln in lines}
    red, green = by_end[(1, 0)], by_end[(2, 1)]
    assert red.r > 0.8 and red.g < 0.2
    assert green.g > green.r
    assert link_rgb(None, 0.0) == (0.9, 0.1, 0.1)
    assert link_rgb(0.5, 0.0)[0] > link_rgb(0.01, 0.0)[0]  # older: towards orange


def test_metrics_give_the_error_and_a_row_per_link():
    m = model()
    feed(m, stale_links=[(1, 0)])
    fm_ = fleet_metrics(m)
    assert fm_.formation == "hline" and fm_.t == m.sim_time()
    rows = {ln.link: ln for ln in fm_.links}
    assert set(rows) == {"1->0", "2->1", "0->2"}
    assert not rows["1->0"].used and rows["1->0"].age_ms is None
    assert rows["2->1"].used and rows["2->1"].age_ms == 10.0
    assert fm_.formation_error_cm is not None and set(fm_.agent_error_cm) == {0, 1, 2}


def test_the_reference_path_lies_on_the_circle_ahead():
    m = model()
    feed(m)
    m.on_config(Reference(seq=1, t=0, stamp=0, version=3, kind="circle",
                          params={"cx": -2.0, "cy": 0.0, "radius": 2.0, "period": 20.0},
                          t_apply=0.0), NOW)
    path = entities(m)["reference"].lines[0].points
    assert len(path) == PATH_POINTS + 1
    assert all(abs(math.hypot(p.x + 2.0, p.y) - 2.0) < 1e-9 and p.z == 1.0 for p in path)


def test_recorded_messages_give_a_scene_at_each_round_of_views():
    s = SceneFromMessages()
    s.take("fleet/topology", encode(L1), NOW)
    s.take("fleet/formation", encode(HLINE), NOW)
    scenes = []
    for k in (0, 10, 20):
        for i in range(3):
            st = State(seq=k + 1, t=k / 100, stamp=0, id=i, tick=k, pos=(float(i), 0.0, 1.0),
                       vel=(0, 0, 0), acc=(0, 0, 0), att=(0, 0, 0), topology_version=1,
                       formation_version=2, target=(float(i), 0.0))
            scenes.append(s.take(f"fleet/{i}/view", encode(st), NOW + k / 100))
        assert s.take(f"fleet/{i}/state", encode(st), NOW) is None  # states are not drawn
    drawn = [(decode(sc), metrics) for sc, metrics in (x for x in scenes if x is not None)]
    assert len(drawn) == 2  # at ticks 10 and 20: the rounds of 0 and 10, complete
    scene, metrics = drawn[0]
    assert sum(e.id.startswith("vehicle/") for e in scene.entities) == 3
    assert metrics.formation == "hline" and metrics.formation_error_cm == 0.0
    assert [ln.link for ln in metrics.links] == ["1->0", "2->1", "0->2"]
    assert s.take("fleet/2/view", b"{garbage", NOW) is None  # hostile bytes are not drawn
    # a state on a key not its agent's (agent 1's on agent 2's key) is nobody's
    far = msgspec.structs.replace(st, id=1, tick=40, pos=(9.0, 9.0, 9.0))
    assert s.take("fleet/2/view", encode(far), NOW) is None
    assert s.model.agents[1].state.pos != (9.0, 9.0, 9.0)
    assert s.take("fleet/0/view", msgspec.json.encode({"seq": 1}), NOW) is None


def test_the_shipped_layout_is_the_one_the_code_builds_and_names_our_topics():
    from pathlib import Path

    from fleetform.bus import keys
    from fleetform.tools.scene.layout import layout_json

    shipped = (Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json")
    assert shipped.read_text() == layout_json(), "regenerate: fleet foxglove --write-layout"
    text = shipped.read_text()
    assert f'"{keys.FOXGLOVE_SCENE}"' in text and '"visible": true' in text
    assert f"{keys.FOXGLOVE_METRICS}.formation_error_cm" in text
    assert f"{keys.FOXGLOVE_METRICS}.links" in text


def test_hostile_configuration_is_never_drawn_and_never_stops_the_drawing():
    """The hostile flood's configuration garbage (a reference of period 0, graphs no agent
    can fly): the model refuses what agents would refuse, and the scene goes on."""
    from tests.hostile import CONFIG_GARBAGE, CONFIG_KEYS

    s = SceneFromMessages()
    s.take("fleet/topology", encode(L1), NOW)
    s.take("fleet/formation", encode(HLINE), NOW)
    for key, data in zip(CONFIG_KEYS, CONFIG_GARBAGE, strict=True):
        s.take(key, data, NOW)
    drawn = []
    for k in range(0, 60, 10):
        for i in range(3):
            st = State(seq=k + 1, t=k / 100, stamp=0, id=i, tick=k, pos=(float(i), 0.0, 1.0),
                       vel=(0, 0, 0), acc=(0, 0, 0), att=(0, 0, 0), topology_version=1,
                       formation_version=2, target=(float(i), 0.0))
            drawn.append(s.take(f"fleet/{i}/view", encode(st), NOW))
    assert sum(d is not None for d in drawn) == 5 and s.failures == 0
    assert s.model.active("topology").version == L1.version  # not the garbage graphs
    assert s.model.active("reference") is None  # period 0 is no reference
    assert s.model.rejected.get("dash:fleet/reference", 0) >= 1
