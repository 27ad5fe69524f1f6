"""Foxglove, live and recorded, over real fleets: a Foxglove protocol client sees every
channel with its schema during a lockstep run and decodes the agents' own messages and the
scene; a split recording adds up to an unsplit one of the same run."""

import pytest
import zenoh
from mcap.reader import make_reader

from fleetform.bus import keys
from fleetform.bus.messages import State, decode
from fleetform.bus.session import make_config
from fleetform.tools.harness import Tokens, wait_until
from fleetform.tools.mcapio import check, load_run, records
from fleetform.tools.replay import select_records
from tests.conftest import Procs, free_port, replay_rate
from tests.foxglove_client import FoxgloveClient

pytestmark = pytest.mark.integration


VEHICLES = {"vehicle/0", "vehicle/1", "vehicle/2"}


def entity_ids(scene) -> set[str]:
    return {e.id for e in scene.entities}


def test_a_foxglove_client_watches_a_lockstep_run(tmp_path):
    meeting = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    out = tmp_path / "run.mcap"
    ps = Procs(tmp_path)
    client = None
    try:
        ps.module("router", "tools.cli", "router", "-l", meeting)
        ps.module("foxglove", "tools.cli", "foxglove", "--port", str(port), "-e", meeting)
        client = FoxgloveClient(f"ws://127.0.0.1:{port}")
        client.wait_for(lambda: "sim/status" in client.topics(), 20, "the fleet's channels")
        up = ps.module("fleet", "tools.cli", "up", "--clock", "lockstep", "-q", "--no-router",
                       "--meeting", meeting, "--record", str(out))
        client.wait_for(lambda: {"fleet/0/state", "fleet/2/view"} <= set(client.topics()),
                        60, "the agents' channels")
        topics = client.topics()
        state_ch = topics["fleet/0/state"]
        assert state_ch["encoding"] == "json" and state_ch["schemaEncoding"] == "jsonschema"
        assert state_ch["schemaName"] == "fleetform.State" and '"pos"' in state_ch["schema"]
        scene_ch = topics["fleet/foxglove/scene"]
        assert scene_ch["schemaName"] == "foxglove.SceneUpdate"
        assert scene_ch["encoding"] == "protobuf"
        for key in ("fleet/topology", "fleet/formation", "fleet/reference", "fleet/1/cmd"):
            assert key in topics
        client.subscribe("fleet/0/state")
        client.subscribe("fleet/foxglove/scene")
        # a scene that draws every vehicle: the first ones come before any view does (the
        # agents are alive before simd ticks), and the client takes frames only while it
        # waits here, so "five scenes" could all be of that moment
        client.wait_for(lambda: len(client.received.get("fleet/0/state", [])) >= 200
                        and any(VEHICLES <= entity_ids(sc)
                                for sc in client.received.get("fleet/foxglove/scene", [])),
                        120, "states and a scene of every vehicle")
        assert up.wait(300) == 0, ps.log("fleet")
    finally:
        if client is not None:
            client.close()
        ps.stop()
    got_states = client.received["fleet/0/state"]
    assert {s["id"] for s in got_states} == {0}
    # what Foxglove got is what agent 0 published (the recording has every message)
    recorded = {st.seq: st for st in (decode(r.data, State) for r in records(out)
                                      if r.topic == "fleet/0/state")}
    for s in got_states:
        assert tuple(s["pos"]) == recorded[s["seq"]].pos and s["tick"] == recorded[s["seq"]].tick
    # the scene puts each vehicle where its views said, and draws the links and the error
    views = {}
    for r in records(out):
        if r.topic.endswith("/view"):
            st = decode(r.data, State)
            views.setdefault(st.id, set()).add(st.pos)
    last = [sc for sc in client.received["fleet/foxglove/scene"] if VEHICLES <= entity_ids(sc)][-1]
    ents = {e.id: e for e in last.entities}
    assert {"links", "reference", "info"} <= set(ents)
    for i in range(3):
        p = ents[f"vehicle/{i}"].cubes[0].pose.position
        assert (p.x, p.y, p.z) in views[i]
    assert len(ents["links"].lines) == 3 and "error" in ents["info"].texts[0].text


def test_a_split_recording_adds_up_to_an_unsplit_one_of_the_same_run(tmp_path):
    meeting = f"tcp/127.0.0.1:{free_port()}"
    whole = tmp_path / "whole.mcap"
    parts = tmp_path / "part.mcap"
    ps = Procs(tmp_path)
    try:
        ps.module("router", "tools.cli", "router", "-l", meeting)
        # both recorders on the same run, started before it
        with zenoh.open(make_config(connect=[meeting])) as s:
            tokens = Tokens(s, keys.ALL_RECORDERS)
            for name, argv in (("whole", ["-o", str(whole)]),
                               ("split", ["-o", str(parts), "--split-size", "256K"])):
                ps.module(name, "tools.cli", "record", *argv, "--name", name, "-e", meeting)
                # its token seen here: its subscriptions, declared before it, have reached
                # the router
                assert wait_until(lambda n=name: keys.recorder_alive(n) in tokens, 30,
                                  f"recorder {name}")
            tokens.close()
        up = ps.module("fleet", "tools.cli", "up", "--clock", "lockstep", "-q", "--no-router",
                       "--meeting", meeting, "--duration", "20")
        assert up.wait(300) == 0, ps.log("fleet")
        ps.stop(["whole", "split"], timeout=30)
    finally:
        ps.stop()
    files = sorted(tmp_path.glob("part_*.mcap"), key=lambda f: int(f.stem.split("_")[1]))
    assert len(files) >= 3, [f.name for f in files]
    for f in [*files, whole]:
        assert check(f) == []  # each file complete: summary, index, CRCs
        # log times rise in the order written (liveliness changes too), so no part reaches
        # back into the one before it
        with open(f, "rb") as fh:
            times = [m.log_time for _s, _c, m in make_reader(fh).iter_messages(
                log_time_order=False)]
        assert times == sorted(times), f

    def fleet_messages(paths):
        """What the fleet published, per key in arrival order (not the recorders' own
        liveliness stamps nor the scene and poses they draw), as the files are replayed in
        order: a later part's repeated configuration is not counted twice."""
        out = {}
        for r in select_records([str(p) for p in paths], None, 0.0):
            if not r.topic.startswith(("fleet/alive/", "fleet/foxglove/")):
                out.setdefault(r.topic, []).append(r.data)
        return out

    split, unsplit = fleet_messages(files), fleet_messages([whole])
    assert split == unsplit
    assert sum(len(v) for v in unsplit.values()) > 10_000
    # and each later part alone knows every graph and formation the run was given
    run = load_run(whole)
    for f in files[1:]:
        alone = load_run(f)
        assert alone.topologies == run.topologies and alone.formations == run.formations


def test_the_bridge_serves_a_replay(lockstep_recording, tmp_path):
    """fleet replay --prefix replay/ and fleet foxglove --prefix replay/: the recorded
    states arrive on their own topics, and the scene is drawn from the replayed views."""
    meeting = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    ps = Procs(tmp_path)
    client = None
    try:
        ps.module("router", "tools.cli", "router", "-l", meeting)
        ps.module("foxglove", "tools.cli", "foxglove", "--port", str(port), "--prefix",
                  "replay/", "-e", meeting)
        client = FoxgloveClient(f"ws://127.0.0.1:{port}")
        client.wait_for(lambda: "fleet/foxglove/scene" in client.topics(), 20, "the scene")
        client.subscribe("fleet/foxglove/scene")
        ps.module("replay", "tools.cli", "replay", str(lockstep_recording), "--rate",
                  replay_rate(lockstep_recording, 10.0, 5.0), "--prefix", "replay/", "-q",
                  "-e", meeting)
        client.wait_for(lambda: "fleet/1/state" in client.topics(), 60, "replayed agents")
        client.subscribe("fleet/1/state")
        client.wait_for(lambda: len(client.received.get("fleet/1/state", [])) >= 50
                        and client.received.get("fleet/foxglove/scene"), 120,
                        "replayed states and a scene")
    finally:
        if client is not None:
            client.close()
        ps.stop()
    recorded = {st.seq: st.pos for st in (decode(r.data, State) for r in
                                          records(lockstep_recording)
                                          if r.topic == "fleet/1/state")}
    for s in client.received["fleet/1/state"]:
        assert tuple(s["pos"]) == recorded[s["seq"]]
