"""Key expressions of the wire contract (docs/wire.md), built in one place.

Which message each key carries is ``bus.messages.message_type``; the configuration keys are
listed once, with their kinds, in ``bus.messages.CONFIG_KINDS``."""

from __future__ import annotations

import os
import re

PREFIX = "fleet"
TOPOLOGY = "fleet/topology"
FORMATION = "fleet/formation"
REFERENCE = "fleet/reference"
FAULTS = "fleet/faults"
SIM_STATUS = "sim/status"

ALL_STATES = "fleet/*/state"
ALL_VIEWS = "fleet/*/view"
ALL_CMDS = "fleet/*/cmd"
AGENT_ALIVE = "fleet/alive/agent/*"
SIMD_ALIVE = "fleet/alive/simd"


ALIVE_PREFIX = "fleet/alive"
RECORDER_ALIVE = "fleet/alive/recorder"  # fleet record holds RECORDER_ALIVE/<name> while recording
ALL_RECORDERS = "fleet/alive/recorder/**"  # every recorder's token (and a bare one)
FOXGLOVE_POSES = "fleet/foxglove/poses"  # written by the recorder only
FOXGLOVE_SCENE = "fleet/foxglove/scene"  # the 3D scene: recorded, and fleet foxglove's
FOXGLOVE_METRICS = "fleet/foxglove/metrics"  # FleetMetrics beside the scene
DERIVED = (FOXGLOVE_POSES, FOXGLOVE_SCENE, FOXGLOVE_METRICS)  # drawn from the fleet's
# messages by the recorder and the bridge, never published on the bus



def recorder_alive(name: str) -> str:
    """The token of the recorder called ``name`` (``fleet record --name``)."""
    return f"{RECORDER_ALIVE}/{name}"


def new_recorder_name() -> str:
    """A name no other recorder on the bus has (8 random hex digits). ``os.urandom``, as
    ``secrets`` uses: importing ``secrets`` loaded OpenSSL's libcrypto (through hmac and
    hashlib) into every agentd, 3.4 MB of its resident memory, for this one call."""
    return os.urandom(4).hex()


def sensor(agent_id: int) -> str:
    return f"fleet/{agent_id}/sensor"


def cmd(agent_id: int) -> str:
    return f"fleet/{agent_id}/cmd"


def state(agent_id: int) -> str:
    return f"fleet/{agent_id}/state"


def view(agent_id: int) -> str:
    """Every k-th state of an agent, for viewers (the dashboard): same State fields, its own
    seq. A viewer drawing 10 frames a second need not receive 100 states a second."""
    return f"fleet/{agent_id}/view"


def is_own_state_key(key: str, agent_id: int, prefix: str = "") -> bool:
    """Whether ``key`` is agent ``agent_id``'s own state or view key (under ``prefix``, a
    replay's). A state arriving on another key is nobody's: the agents refuse it (a
    neighbour's state only on its own key), and so does every viewer."""
    return key.startswith(prefix) and key[len(prefix):] in (state(agent_id), view(agent_id))


def config_held(agent_id: int) -> str:
    """Queryable of the configuration versions an agent holds (ConfigHeld)."""
    return f"fleet/{agent_id}/config"


ALL_CONFIG_HELD = "fleet/*/config"


def vehicle(agent_id: int) -> str:
    """Queryable of an agent's last view of its vehicle (VehicleSnapshot), for a restarted
    simd."""
    return f"fleet/{agent_id}/vehicle"


ALL_VEHICLES = "fleet/*/vehicle"


MAX_ID = 9999  # the highest agent id (bus.messages.Id)
_ID_DIGITS = len(str(MAX_ID))


def _ascii_digits(text: str) -> bool:
    return text.isascii() and text.isdigit()


def id_part(part: str) -> int | None:
    """The agent id a key part names (``fleet/<id>/...``), or None. Only the canonical
    form counts, ASCII digits without a leading zero: ``fleet/01/cmd`` or a key with a
    digit ``int()`` takes or refuses (``١``, ``²``) names no agent, so one agent has one key
    and a peer's odd key cannot raise where keys are read."""
    # the length before int(): int() of more than 4300 digits raises, a peer's long key too
    if _ascii_digits(part) and (part == "0" or part[0] != "0") and len(part) <= _ID_DIGITS:
        found = int(part)
        return found if found <= MAX_ID else None
    return None


def ids_spec(ids: list[int] | tuple[int, ...] | set[int]) -> str:
    """The canonical name of a set of agent ids: ranges and single ids, ``0-9,20``."""
    out: list[str] = []
    run: list[int] = []
    for i in sorted(set(ids)):
        if run and i == run[-1] + 1:
            run.append(i)
            continue
        if run:
            out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
        run = [i]
    if run:
        out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ",".join(out)


def parse_ids(spec: str, limit: int = MAX_ID) -> list[int]:
    """``0-9,20`` -> [0, ..., 9, 20]; ValueError with a one-line reason (also for an id
    named twice, ``0-9,5``)."""
    ids: set[int] = set()
    digits = len(str(limit))
    for part in str(spec).split(","):
        a, sep, b = part.strip().partition("-")
        if not _ascii_digits(a) or (sep and not _ascii_digits(b)):
            raise ValueError(f"agent ids are ranges and ids like 0-9,20; bad part {part!r}")
        shown = repr(part) if len(part) <= 20 else repr(part[:20]) + "..."
        # past the limit's digits: above it (and int() of 4300 digits or more raises)
        lo, hi = (0, limit + 1) if max(len(a), len(b)) > digits else \
            (int(a), int(b) if sep else int(a))
        if not sep and hi > limit:
            raise ValueError(f"agent id {shown} is out of range (ids 0..{limit})")
        if hi < lo or hi > limit:
            raise ValueError(f"bad id range {shown} (ids 0..{limit}, low-high)")
        twice = ids.intersection(range(lo, hi + 1))
        if twice:  # 0-9,5 is a typo more often than a wish; say so rather than merge
            raise ValueError(f"agent id {min(twice)} named twice in {str(spec)[:40]!r}")
        ids.update(range(lo, hi + 1))
    return sorted(ids)


def is_ids_spec(part: str) -> bool:
    try:
        return bool(part) and ids_spec(parse_ids(part)) == part
    except ValueError:
        return False


def host_ids(part: str) -> tuple[int, ...] | None:
    """The ids a host's key part names (``0-9,20``), or None: only the canonical form of two
    ids or more is a host's (``0-01`` would be a second key for it; one id is a lone agent,
    with its own keys)."""
    try:
        ids = parse_ids(part)  # once: is_ids_spec would parse it a second time
    except ValueError:
        return None
    return tuple(ids) if len(ids) >= 2 and ids_spec(ids) == part else None


def host_sensor(ids: list[int] | tuple[int, ...]) -> str:
    """Sensors of a host of several agents, one batch per tick (SensorBatch)."""
    return f"fleet/{ids_spec(ids)}/sensor"


def host_cmd(ids: list[int] | tuple[int, ...]) -> str:
    """Commands of a host of several agents, one batch per tick (CommandBatch)."""
    return f"fleet/{ids_spec(ids)}/cmd"


def host_alive(ids: list[int] | tuple[int, ...]) -> str:
    """Liveliness token of a host of several agents (before its agents' own tokens)."""
    return f"fleet/alive/host/{ids_spec(ids)}"


HOST_ALIVE = "fleet/alive/host/*"


def agent_alive(agent_id: int) -> str:
    """Liveliness token an agentd holds while it runs."""
    return f"fleet/alive/agent/{agent_id}"


_AGENT_TOKEN_PARTS = AGENT_ALIVE.split("/")[:3]  # fleet, alive, agent

# A role only one process may hold (simd, agent K) is also claimed by a token of its own per
# process, <role's token>/<instance>: <start, ns since the epoch, 20 digits>-<Zenoh id>. Two
# processes that started at the same moment both miss each other's role token (Zenoh tells
# nobody of a second copy of a token), never each other's claim (bus/node.py: Claims).
_CLAIM = re.compile(r"[0-9]{20}-[0-9a-f]{1,32}")


def claims(role: str) -> str:
    """Every claim on ``role`` (a role token such as ``fleet/alive/simd``): ``<role>/*``."""
    return f"{role}/*"


SIMD_CLAIMS = claims(SIMD_ALIVE)
AGENT_CLAIMS = claims(AGENT_ALIVE)  # every agent's


def claim_instance(started_ns: int, zid: str) -> str:
    """A process's claim instance: its start and its Zenoh id (a key chunk)."""
    return f"{started_ns:020d}-{zid}"


def claim_of(key: str) -> tuple[str, str] | None:
    """(the role's token, the instance) of a claim token, else None: ``fleet/alive/simd/<i>``
    or ``fleet/alive/agent/<id>/<i>``, the instance as ``claim_instance`` writes it."""
    role, _, instance = str(key).rpartition("/")
    if not _CLAIM.fullmatch(instance):
        return None
    if role == SIMD_ALIVE or ((j := id_of(role)) is not None and role == agent_alive(j)):
        return role, instance
    return None


def older_claim(other: str, mine: str) -> bool:
    """Whether claim instance ``other`` came first (it keeps the role): the earlier start,
    then the smaller Zenoh id."""
    a, _, za = other.partition("-")
    b, _, zb = mine.partition("-")
    return (a, int(za, 16)) < (b, int(zb, 16))


def id_of(key: str, prefix: str = "") -> int | None:
    """The agent id of an agent's key, ``fleet/<id>/<kind>``, or of its token,
    ``fleet/alive/agent/<id>`` (under ``prefix``, a replay's), else None. Nothing else names
    an agent: not ``fleet/alive/agent/x/1`` nor ``fleet/1/state/x`` (a peer's token
    ``fleet/alive/agent/x/.../1`` once kept agent 1 from starting: taken as its id)."""
    key = str(key)
    if not key.startswith(prefix):
        return None
    parts = key[len(prefix):].split("/")
    if len(parts) == 3 and parts[0] == PREFIX:
        return id_part(parts[1])
    if len(parts) == 4 and parts[:3] == _AGENT_TOKEN_PARTS:
        return id_part(parts[3])
    return None
