"""``fleet foxglove``: a live bridge from the fleet to Foxglove over its WebSocket protocol
(the Foxglove SDK's server, on a loopback address).

Every fleet key is advertised as a channel of its own, topic = the key, JSON with the
jsonschema of its Struct (the schemas of the recordings): the configuration keys and
``sim/status`` from the start, and for each agent or host as it appears (its liveliness
token) its ``state``, ``view``, ``sensor`` and ``cmd`` keys (a host's batch keys). A key is
subscribed on Zenoh only while a Foxglove client subscribes to its channel, so an idle
bridge costs the fleet nothing. ``fleet/foxglove/scene`` (``foxglove.SceneUpdate``,
draw.py) is drawn at ``--scene-hz`` from the agents' 10 Hz views, the configuration and
sim status, and only while someone watches it. With ``--prefix`` it serves a
``fleet replay`` (topics without the prefix, so one layout fits live runs, replays and
recordings).
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import queue
import threading
import time
from collections.abc import Callable

import foxglove
import zenoh
from foxglove.channels import SceneUpdateChannel

from fleetform.bus import keys
from fleetform.bus.argtypes import positive
from fleetform.bus.messages import (
    CONFIG_KINDS,
    ConfigMessage,
    FleetMetrics,
    encode,
    json_schema,
    message_type,
)
from fleetform.bus.node import Stopper, setup_logging
from fleetform.bus.session import add_zenoh_args, config_from_args, meeting_point
from fleetform.bus.signing import profile_verifier
from fleetform.tools.dash.app import DashFeed
from fleetform.tools.dash.model import FleetModel
from fleetform.tools.scene.draw import fleet_metrics, scene_update
from fleetform.tools.scene.layout import layout_json

SCENE_TOPIC = keys.FOXGLOVE_SCENE  # the recordings' topic: one layout fits both
PORT = 8765  # Foxglove's default
AGENT_KEYS = ("state", "view", "sensor", "cmd")
HOST_KEYS = ("sensor", "cmd")


def fleet_schema(key: str, kind: type | None = None) -> foxglove.Schema | None:
    kind = kind or message_type(key)
    if kind is None:
        return None
    return foxglove.Schema(name=f"fleetform.{kind.__name__}", encoding="jsonschema",
                           data=json.dumps(json_schema(kind)).encode())


class Bridge(foxglove.ServerListener):
    """Channels for the fleet's keys, Zenoh subscriptions while clients watch them, and the
    scene. ``step()`` is called by the owner's loop; the SDK calls on_subscribe /
    on_unsubscribe from its own thread."""

    def __init__(self, session: zenoh.Session, prefix: str = "", endpoint: str = "",
                 verify: Callable[[ConfigMessage], str | None] | None = None) -> None:
        self.session = session
        self.prefix = prefix
        self.model = FleetModel(endpoint, "replay " + prefix if prefix else "live", verify)
        self.feed = DashFeed(session, self.model, prefix)
        self.channels: dict[str, foxglove.Channel] = {}
        self.by_id: dict[int, str] = {}
        self.watchers: dict[str, int] = {}
        self.subs: dict[str, zenoh.Subscriber] = {}
        self.lock = threading.Lock()
        self.scene = SceneUpdateChannel(SCENE_TOPIC)
        self.metrics = foxglove.Channel(keys.FOXGLOVE_METRICS, message_encoding="json",
                                        schema=fleet_schema("", FleetMetrics))
        self.scenes = 0
        self.forwarded = 0
        self._arrivals: queue.SimpleQueue[tuple[str, bool]] = queue.SimpleQueue()
        for key in [*(k.key for k in CONFIG_KINDS), keys.SIM_STATUS]:
            self.advertise(key)
        self._alive = session.liveliness().declare_subscriber(
            prefix + keys.ALIVE_PREFIX + "/**",
            lambda s: self._arrivals.put((str(s.key_expr)[len(prefix):],
                                          s.kind == zenoh.SampleKind.PUT)), history=True)

    # -- channels ------------------------------------------------------------------------
    def advertise(self, key: str) -> None:
        if key in self.channels:
            return
        ch = foxglove.Channel(key, schema=fleet_schema(key), message_encoding="json")
        with self.lock:
            self.channels[key] = ch
            self.by_id[ch.id()] = key

    def _on_alive(self, key: str) -> None:
        parts = key.split("/")
        if len(parts) == 4 and parts[2] == "agent" and keys.id_part(parts[3]) is not None:
            for k in AGENT_KEYS:
                self.advertise(f"fleet/{parts[3]}/{k}")
        elif len(parts) == 4 and parts[2] == "host" and keys.is_ids_spec(parts[3]):
            for k in HOST_KEYS:
                self.advertise(f"fleet/{parts[3]}/{k}")

    def on_subscribe(self, client: foxglove.websocket.Client,
                     channel: foxglove.websocket.ChannelView) -> None:
        key = channel.topic
        with self.lock:
            if key not in self.channels or key == SCENE_TOPIC:
                return
            self.watchers[key] = self.watchers.get(key, 0) + 1
            if key in self.subs:
                return
            ch = self.channels[key]

        def forward(sample: zenoh.Sample, ch: foxglove.Channel = ch) -> None:
            ch.log(sample.payload.to_bytes(), log_time=time.time_ns())
            self.forwarded += 1

        sub = self.session.declare_subscriber(self.prefix + key, forward)
        with self.lock:
            self.subs[key] = sub

    def on_unsubscribe(self, client: foxglove.websocket.Client,
                       channel: foxglove.websocket.ChannelView) -> None:
        key = channel.topic
        with self.lock:
            n = self.watchers.get(key, 0) - 1
            self.watchers[key] = max(n, 0)
            sub = self.subs.pop(key, None) if n <= 0 else None
        if sub is not None:
            sub.undeclare()

    # -- the loop ------------------------------------------------------------------------
    def step(self, now: float) -> None:
        """Take what arrived, advertise new agents' keys, draw the scene if watched."""
        while not self._arrivals.empty():
            key, alive = self._arrivals.get_nowait()
            if alive:
                self._on_alive(key)
        self.feed.drain(now)
        if not self.model.agents:
            return
        if self.scene.has_sinks():
            self.scene.log(scene_update(self.model, now, time.time_ns()))
            self.scenes += 1
        if self.metrics.has_sinks():
            self.metrics.log(encode(fleet_metrics(self.model)))

    def close(self) -> None:
        self._alive.undeclare()
        with self.lock:
            subs = list(self.subs.values())
            self.subs.clear()
        for s in subs:
            s.undeclare()


def loopback_host(text: str) -> str:
    try:
        ok = ipaddress.ip_address(text).is_loopback
    except ValueError:
        ok = False
    if not ok:
        raise argparse.ArgumentTypeError(f"fleet foxglove serves on a loopback address only "
                                         f"(127.0.0.1, 127.0.0.2, ...), got {text!r}")
    return text


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "foxglove", help="serve the fleet to Foxglove: every key and a 3D scene, live",
        description="A Foxglove WebSocket server on a loopback address: every fleet key as a "
                    "channel (topic = key, JSON with its schema; subscribed on Zenoh only while "
                    "a client watches it) and fleet/foxglove/scene, a foxglove.SceneUpdate of the "
                    "vehicles, their targets, the links in use coloured by age and loss, the "
                    "leader's reference path and the formation error. Open Foxglove, 'Open "
                    "connection', ws://127.0.0.1:8765, and load docs/foxglove-layout.json.")
    p.add_argument("--host", type=loopback_host, default="127.0.0.1",
                   help="loopback address to serve on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=PORT, help=f"port (default {PORT}; 0: any free)")
    p.add_argument("--prefix", default="", help="serve keys under this prefix (a replay's)")
    p.add_argument("--scene-hz", type=float, default=10.0,
                   help="scene updates per second (default 10; the views come at 10 Hz)")
    p.add_argument("--duration", type=positive, default=None, help="stop after S wall seconds")
    p.add_argument("--write-layout", metavar="FILE.json", default=None,
                   help="write the Foxglove layout (3D scene, error plot, link table) and exit")
    p.add_argument("--log-level", default="info")
    add_zenoh_args(p)
    p.set_defaults(func=run_foxglove)


def run_foxglove(args: argparse.Namespace) -> int:
    if args.write_layout:
        with open(args.write_layout, "w") as f:
            f.write(layout_json())
        print(f"wrote {args.write_layout}: import it in Foxglove (Layouts > Import from file)")
        return 0
    if not 0 < args.scene_hz <= 60:
        raise ValueError(f"--scene-hz must be in (0, 60], got {args.scene_hz}")
    if not 0 <= args.port < 65536:
        raise ValueError(f"--port must be 0..65535, got {args.port}")
    log = setup_logging("foxglove", args.log_level)
    foxglove.set_log_level("WARN")
    stopper = Stopper()
    with zenoh.open(config_from_args(args, "viewer")) as session:
        bridge = Bridge(session, args.prefix, meeting_point(args),
                        profile_verifier(args.secure))
        try:
            server = foxglove.start_server(name="fleetform", host=args.host, port=args.port,
                                           server_listener=bridge)
        except Exception as exc:  # noqa: BLE001 - the SDK reports bind errors as its own
            bridge.close()
            raise ValueError(f"cannot serve on {args.host}:{args.port}: {exc}") from None
        # the port line is what scripts and tests wait for
        print(f"fleet foxglove: serving ws://{args.host}:{server.port} "
              f"(fleet at {meeting_point(args)}{', prefix ' + args.prefix if args.prefix else ''})",
              flush=True)
        start = time.monotonic()
        period = 1.0 / args.scene_hz
        try:
            while not stopper.stopped and (args.duration is None
                                           or time.monotonic() - start < args.duration):
                t0 = time.monotonic()
                bridge.step(time.time())
                time.sleep(max(period - (time.monotonic() - t0), 0.005))
        finally:
            server.stop()
            bridge.close()
    log.info("stopped: %d scenes drawn, %d messages forwarded", bridge.scenes, bridge.forwarded)
    return 0
