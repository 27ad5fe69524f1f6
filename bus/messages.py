"""Every message that crosses the wire, as msgspec Structs (design.md "Messages").

One module owns the wire contract: daemons, tools, the recorder's JSON schemas and the
tests all use these types. Fields may be added, none renamed. Units SI, angles rad.

Bounds on every number (``Finite``, ``Id``) make the decoder itself reject NaN, inf and
absurd magnitudes, so a bad value never gets past ``decode`` into a control law.
"""

from __future__ import annotations

from typing import Annotated, Literal, TypeVar

import msgspec
from msgspec import Meta, Struct

# Any physical quantity we carry is far below 1e6 in SI units; NaN and inf fail ge/le.
Finite = Annotated[float, Meta(ge=-1e6, le=1e6)]
NonNeg = Annotated[float, Meta(ge=0.0, le=1e6)]
Id = Annotated[int, Meta(ge=0, le=9999)]
Seq = Annotated[int, Meta(ge=0)]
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
    mode: str = "flying"  # waiting | landed | flying | holding
    target: Vec2 = (0.0, 0.0)  # this agent's formation target (r + delta_i if pinned)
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


class SimStatus(Struct, kw_only=True):
    """``sim/status``: simd's clock and vehicles."""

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


CONFIG_TYPES = {"topology": Topology, "formation": Formation, "reference": Reference,
                "faults": Faults}
ConfigMessage = Topology | Formation | Reference | Faults


def active_at(msgs, t: float):
    """The configuration in force at sim time t: the highest version with t_apply <= t
    (the one rule every agent, simd, tool and report applies), or None."""
    best = None
    for m in msgs:
        if m.t_apply <= t + 1e-9 and (best is None or m.version > best.version):
            best = m
    return best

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
