"""Every message that crosses the wire, as msgspec Structs (docs/wire.md), and the shared
vocabulary around them: the agent modes, the configuration kinds, which key carries what.

One module owns the wire contract: daemons, tools, the recorder's JSON schemas and the
tests all use these types. Fields may be added, none renamed. Units SI, angles rad.

Bounds on every number (``Finite``, ``Id``) make the decoder itself reject NaN, inf and
absurd magnitudes, so a bad value never gets past ``decode`` into a control law.
"""

from __future__ import annotations

from typing import Annotated, Literal, NamedTuple, TypeVar

import msgspec
from msgspec import Meta, Struct

from fleetform.bus import keys

# Any physical quantity we carry is far below 1e6 in SI units; NaN and inf fail ge/le.
Finite = Annotated[float, Meta(ge=-1e6, le=1e6)]
NonNeg = Annotated[float, Meta(ge=0.0, le=1e6)]
Id = Annotated[int, Meta(ge=0, le=keys.MAX_ID)]
Seq = Annotated[int, Meta(ge=0)]
Signature = Annotated[str, Meta(max_length=256)]  # base64 of an ECDSA P-256 signature (DER)
Vec2 = tuple[Finite, Finite]
Vec3 = tuple[Finite, Finite, Finite]
Vec4 = tuple[Finite, Finite, Finite, Finite]


class Sensor(Struct, kw_only=True):
    """``fleet/<id>/sensor``: simd -> agent id. The vehicle's measured state at a sim tick."""

    seq: Seq
    t: Finite
    stamp: int
    id: Id
    tick: Seq
    pos: Vec3
    vel: Vec3
    acc: Vec3
    att: Vec3  # roll, pitch, yaw
    rate: Vec3
    landed: bool = False
    failsafe: bool = False
    lockstep: bool = False  # simd's clock: agents then use neighbour states of tick - 1
    # lockstep: per agent, the seq of the last command simd received from it during the
    # previous tick; its state of the same seq was published before that command
    answered: dict[Id, Seq] = {}


class Command(Struct, kw_only=True):
    """``fleet/<id>/cmd``: agent id -> simd. Inputs U1..U4 held until the next command."""

    seq: Seq
    t: Finite
    stamp: int
    id: Id
    sensor_seq: Seq
    tick: Seq
    u: Vec4


class SensorBatch(Struct, kw_only=True):
    """``fleet/<ids>/sensor``: simd -> a host of several agents (``agentd --id 0-9``): the
    sensors of its vehicles due at one tick, in one message (a lone agent gets its own
    ``fleet/<id>/sensor``). ``answered`` is said once for the batch, not per sensor."""

    seq: Seq
    t: Finite
    stamp: int
    tick: Seq
    lockstep: bool = False
    answered: dict[Id, Seq] = {}
    sensors: list[Sensor] = []


class CommandBatch(Struct, kw_only=True):
    """``fleet/<ids>/cmd``: a host of several agents -> simd: its agents' commands of one
    tick, in one message (a lone agent sends its own ``fleet/<id>/cmd``). simd takes from it
    only commands of the ids its key names."""

    seq: Seq
    t: Finite
    stamp: int
    commands: list[Command] = []


# What an agent is doing, as its state says: no formation yet (on the ground) | on the
# ground with altitude 0 | leaving the ground | flying its formation | holding its position
# (hears nobody it may use and does not see the reference) | level hover because its
# controller raised or returned a non-finite input this tick.
Mode = Literal["waiting", "landed", "takeoff", "flying", "holding", "fallback"]
MODES: tuple[str, ...] = Mode.__args__


class NeighbourUse(Struct):
    """What the controller used from one in-neighbour this tick."""

    seq: Seq
    age: NonNeg  # s of sim time between the neighbour's sample and this tick


class State(Struct, kw_only=True):
    """``fleet/<id>/state``: an agent's information state (read by its out-neighbours)."""

    seq: Seq
    t: Finite
    stamp: int
    id: Id
    tick: Seq
    pos: Vec3
    vel: Vec3
    acc: Vec3
    att: Vec3
    topology_version: Seq
    formation_version: Seq
    reference_version: Seq = 0
    neighbours: dict[Id, NeighbourUse] = {}
    mode: Mode = "flying"
    target: Vec2 = (0.0, 0.0)  # this agent's formation target (r + delta_i if pinned)
    # the horizontal acceleration its controller asked for this tick (m/s^2): what its
    # out-neighbours feed forward (S_a), not the measured one, which lags by the attitude loop
    acc_d: Vec2 = (0.0, 0.0)
    controller_errors: Seq = 0  # ticks its controller raised or returned non-finite inputs
    u: Vec4 = (0.0, 0.0, 0.0, 0.0)
    rejected: dict[str, int] = {}  # malformed or out-of-order inputs dropped, per key
    lost: dict[Id, int] = {}  # neighbour states lost on the link so far, per neighbour
    loop_hz: NonNeg = 0.0  # this agent's control loop rate, from its wall clock (EWMA)
    loop_jitter_ms: NonNeg = 0.0  # standard deviation of its loop period (EWMA)


class Topology(Struct, kw_only=True):
    """``fleet/topology``: the directed graph (edge [j, i] means i listens to j)."""

    seq: Seq
    t: Finite
    stamp: int
    version: Seq
    name: str
    n: Annotated[int, Meta(ge=1, le=9999)]
    edges: list[tuple[Id, Id]]
    pinned: dict[Id, Annotated[float, Meta(gt=0.0, le=1e3)]] = {}
    t_apply: Finite = 0.0  # sim time at which it takes effect (same tick everywhere)
    sig: Signature = ""  # the operator's, in a secured fleet (bus/signing.py)


class Formation(Struct, kw_only=True):
    """``fleet/formation``: per-agent horizontal offsets and the common altitude."""

    seq: Seq
    t: Finite
    stamp: int
    version: Seq
    name: str
    offsets: dict[Id, Vec2]
    altitude: Annotated[float, Meta(ge=0.0, le=1e3)]
    t_apply: Finite = 0.0
    sig: Signature = ""  # the operator's, in a secured fleet (bus/signing.py)


ReferenceKind = Literal["hold", "goto", "circle", "figure8"]


class Reference(Struct, kw_only=True):
    """``fleet/reference``: the leader's (pinned agents') reference trajectory r(t)."""

    seq: Seq
    t: Finite
    stamp: int
    version: Seq
    kind: ReferenceKind
    params: dict[str, Finite] = {}
    t_apply: Finite = 0.0
    sig: Signature = ""  # the operator's, in a secured fleet (bus/signing.py)


Prob = Annotated[float, Meta(ge=0.0, le=1.0)]
LinkKind = Literal["state", "sensor", "cmd"]


class FaultRule(Struct, kw_only=True, forbid_unknown_fields=True):
    """Faults on the directed links it matches (bus/faults.py applies them).

    ``link="state"``: agent src -> agent dst; ``"sensor"``: simd -> agent dst;
    ``"cmd"``: agent src -> simd. None matches any id. Times are sim time."""

    link: LinkKind = "state"
    src: Id | None = None
    dst: Id | None = None
    loss: Prob = 0.0  # independent loss probability (the Gilbert-Elliott good state's)
    burst_enter: Prob = 0.0  # Gilbert-Elliott: P(good -> bad) per message
    burst_leave: Prob = 1.0  # P(bad -> good) per message
    burst_loss: Prob = 1.0  # loss probability in the bad state
    delay_ms: Annotated[float, Meta(ge=0.0, le=60_000.0)] = 0.0
    jitter_ms: Annotated[float, Meta(ge=0.0, le=60_000.0)] = 0.0  # uniform +-jitter
    duplicate: Prob = 0.0
    outages: list[tuple[Finite, Finite]] = []  # [t0, t1) windows: everything lost


class Faults(Struct, kw_only=True):
    """``fleet/faults``: active link-fault rules, versioned (the last matching rule wins)."""

    seq: Seq
    t: Finite
    stamp: int
    version: Seq
    rules: list[FaultRule] = []
    seed: int = 0  # with the link and the message's seq, decides every random draw
    t_apply: Finite = 0.0
    sig: Signature = ""  # the operator's, in a secured fleet (bus/signing.py)


STATUS_PERIOD = 0.1  # s of wall time between two sim/status


class SimStatus(Struct, kw_only=True):
    """``sim/status``: simd's clock and vehicles, every ``STATUS_PERIOD`` s of wall time."""

    seq: Seq
    t: Finite
    stamp: int
    clock: Literal["realtime", "lockstep"]
    tick: Seq
    physics_hz: Finite
    control_hz: Finite
    rtf: NonNeg  # sim seconds per wall second over the last status period
    vehicles: list[Id]
    live_agents: list[Id] = []
    cmd_latency_p50_ms: NonNeg = 0.0  # sensor published -> its command received, recent
    cmd_latency_p99_ms: NonNeg = 0.0
    failsafe: list[Id] = []
    landed: list[Id] = []
    rejected: dict[str, int] = {}  # malformed or out-of-order commands dropped, per key
    # live agents (their token is up) that sent no command for 0.5 s of wall time while fed
    # sensors: hung (SIGSTOP), overloaded or cut off, seen long before their token expires
    silent: list[Id] = []
    resumed: list[Id] = []  # vehicles this simd continued from their agents' snapshots


class ConfigHeld(Struct, kw_only=True):
    """``fleet/<id>/config`` (a queryable): the configuration versions agent id holds, per
    kind (active, pending and a few past ones). How a command or ``fleet up`` confirms that
    every agent has a change."""

    seq: Seq
    t: Finite  # the agent's sim time
    stamp: int
    id: Id
    versions: dict[str, list[Seq]] = {}


class VehicleSnapshot(Struct, kw_only=True):
    """``fleet/<id>/vehicle`` (a queryable of agent id): its vehicle as last sensed, and the
    inputs it last sent. A restarted simd asks for these and continues every vehicle from
    where it was, instead of from the ground."""

    seq: Seq
    t: Finite
    stamp: int
    id: Id
    tick: Seq
    pos: Vec3
    vel: Vec3
    att: Vec3
    rate: Vec3
    landed: bool = False
    u: Vec4 = (0.0, 0.0, 0.0, 0.0)


class Liveliness(Struct, kw_only=True):
    """A liveliness change as the recorder writes it (token key, alive or gone)."""

    seq: Seq
    t: Finite  # sim time last seen by the recorder
    stamp: int
    key: str
    alive: bool


class Header(Struct):
    """The fields every message carries; decoding only these is cheap (recorder)."""

    seq: int = 0
    t: float = 0.0
    stamp: int = 0


# Foxglove's well-known schema foxglove.PosesInFrame (exact field layout), so Foxglove's 3D
# panel shows the fleet from a recording.
class FoxgloveTime(Struct):
    sec: int
    nsec: int


class FoxgloveVector3(Struct):
    x: float
    y: float
    z: float


class FoxgloveQuaternion(Struct):
    x: float
    y: float
    z: float
    w: float


class FoxglovePose(Struct):
    position: FoxgloveVector3
    orientation: FoxgloveQuaternion


class FoxglovePosesInFrame(Struct):
    timestamp: FoxgloveTime
    frame_id: str
    poses: list[FoxglovePose]


class LinkMetrics(Struct):
    """One edge j -> i of the topology in force, as agent i used it."""

    link: str  # "j->i"
    src: int
    dst: int
    used: bool  # i used data from j at its last state
    age_ms: float | None  # age of that data, ms of sim time (None: not used)
    loss: float | None  # recent loss rate on the link, 0..1 (None: not known yet)


class FleetMetrics(Struct):
    """Figures drawn from the fleet's messages, beside the 3D scene (fleet/foxglove/metrics,
    written by fleet record and served by fleet foxglove): what a plot and a table show."""

    t: float  # sim time, s
    formation: str  # the formation in force ("" before one)
    formation_error_cm: float | None  # RMS about the centroid of p_i - delta_i
    agent_error_cm: dict[int, float]  # each agent's part of it
    links: list[LinkMetrics]


ConfigMessage = Topology | Formation | Reference | Faults


# Configuration versions are totally ordered ints that two operators never share: a counter
# in the high bits and the operator's own tag in the low 32 (a scenario's own timeline uses
# counter 0: plain 1, 2, 3, ...). "Newest" is the highest version, across all four kinds.
OPERATOR_BITS = 32


def make_version(counter: int, operator: int) -> int:
    return counter << OPERATOR_BITS | (operator & ((1 << OPERATOR_BITS) - 1))


def version_counter(version: int) -> int:
    return version >> OPERATOR_BITS


def describe_version(version: int) -> str:
    """``7`` for a timeline's own version, ``12.3fa9c0d1`` for counter 12 of operator
    3fa9c0d1."""
    counter, op = version >> OPERATOR_BITS, version & ((1 << OPERATOR_BITS) - 1)
    return str(version) if counter == 0 else f"{counter}.{op:08x}"


class ConfigKind(NamedTuple):
    """One kind of configuration message: its name, Struct, key, and what a collection of
    them is called (``Run.topologies``, ...). ``CONFIG_KINDS`` is the one list of them."""

    name: str
    type: type
    key: str
    plural: str


CONFIG_KINDS: tuple[ConfigKind, ...] = (
    ConfigKind("topology", Topology, keys.TOPOLOGY, "topologies"),
    ConfigKind("formation", Formation, keys.FORMATION, "formations"),
    ConfigKind("reference", Reference, keys.REFERENCE, "references"),
    ConfigKind("faults", Faults, keys.FAULTS, "faults"),
)
KIND_NAMES: tuple[str, ...] = tuple(k.name for k in CONFIG_KINDS)
_BY_NAME = {k.name: k for k in CONFIG_KINDS}
_BY_TYPE = {k.type: k for k in CONFIG_KINDS}
_BY_KEY = {k.key: k for k in CONFIG_KINDS}


def config_kind(of: str | type | ConfigMessage) -> ConfigKind:
    """The kind of a configuration message, its type, or its kind name."""
    if isinstance(of, str):
        return _BY_NAME[of]
    return _BY_TYPE[of if isinstance(of, type) else type(of)]


def config_kind_of_key(key: str) -> ConfigKind | None:
    return _BY_KEY.get(key)


_PER_AGENT = {"sensor": Sensor, "cmd": Command, "state": State, "view": State,
              "config": ConfigHeld, "vehicle": VehicleSnapshot}


_PER_HOST = {"sensor": SensorBatch, "cmd": CommandBatch}


def message_type(key: str) -> type | None:
    """The Struct a key carries (per-agent and per-host keys, configuration, status,
    liveliness)."""
    parts = str(key).split("/")
    if len(parts) == 3 and parts[0] == keys.PREFIX and keys.id_part(parts[1]) is not None:
        return _PER_AGENT.get(parts[2])
    if len(parts) == 3 and parts[0] == keys.PREFIX and keys.is_ids_spec(parts[1]):
        return _PER_HOST.get(parts[2])
    if key == keys.SIM_STATUS:
        return SimStatus
    kind = _BY_KEY.get(key)
    if kind is not None:
        return kind.type
    if key.startswith(keys.ALIVE_PREFIX + "/"):
        return Liveliness
    return None


encode = msgspec.json.Encoder().encode


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type."""


_decoders: dict[type, msgspec.json.Decoder] = {}


T = TypeVar("T")


def decode(payload: bytes | memoryview, kind: type[T]) -> T:
    """Decode and validate ``payload`` as ``kind``; raise DecodeError with a one-line reason."""
    dec = _decoders.get(kind)
    if dec is None:
        dec = _decoders[kind] = msgspec.json.Decoder(kind)
    try:
        return dec.decode(payload)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise DecodeError(str(exc).splitlines()[0]) from None


def own_state(key: str, payload: bytes | memoryview, prefix: str = "") -> State | None:
    """The State ``payload`` holds if it arrived on its own agent's state or view key (under
    ``prefix``, a replay's); None for garbage or a state on another key (nobody's)."""
    try:
        st = decode(payload, State)
    except DecodeError:
        return None
    return st if keys.is_own_state_key(key, st.id, prefix) else None


def json_schema(kind: type) -> dict:
    """JSON schema of ``kind`` with ``type: object`` at the root (what Foxglove needs)."""
    raw = msgspec.json.schema(kind)
    ref = raw.get("$ref", "")
    defs = raw.get("$defs", {})
    name = ref.rsplit("/", 1)[-1]
    if name and name in defs:
        root = dict(defs[name])
        root["$defs"] = defs
        return root
    return raw
