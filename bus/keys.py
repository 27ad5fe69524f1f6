"""Key expressions of the wire contract (docs/wire.md), built in one place.

Which message each key carries is ``bus.messages.message_type``; the configuration keys are
listed once, with their kinds, in ``bus.messages.CONFIG_KINDS``."""

from __future__ import annotations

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
RECORDER_ALIVE = "fleet/alive/recorder"  # held by fleet record while it records
FOXGLOVE_POSES = "fleet/foxglove/poses"  # written by the recorder only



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


def config_held(agent_id: int) -> str:
    """Queryable of the configuration versions an agent holds (ConfigHeld)."""
    return f"fleet/{agent_id}/config"


ALL_CONFIG_HELD = "fleet/*/config"


def agent_alive(agent_id: int) -> str:
    """Liveliness token an agentd holds while it runs."""
    return f"fleet/alive/agent/{agent_id}"


def id_of(key: str) -> int | None:
    """The agent id in ``fleet/<id>/...`` or ``fleet/alive/agent/<id>``, else None."""
    parts = str(key).split("/")
    for cand in (parts[1] if len(parts) > 2 else "", parts[-1]):
        if cand.isdigit():
            return int(cand)
    return None
