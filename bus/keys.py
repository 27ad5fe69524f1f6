"""Key expressions of the wire contract (design.md "Key expressions"), built in one place."""

from __future__ import annotations

PREFIX = "fleet"
TOPOLOGY = "fleet/topology"
FORMATION = "fleet/formation"
REFERENCE = "fleet/reference"
FAULTS = "fleet/faults"
SIM_STATUS = "sim/status"
CONFIG_KEYS = {"topology": TOPOLOGY, "formation": FORMATION, "reference": REFERENCE,
               "faults": FAULTS}

ALL_STATES = "fleet/*/state"
ALL_VIEWS = "fleet/*/view"
ALL_CMDS = "fleet/*/cmd"
AGENT_ALIVE = "fleet/alive/agent/*"
SIMD_ALIVE = "fleet/alive/simd"


ALIVE_PREFIX = "fleet/alive"
FOXGLOVE_POSES = "fleet/foxglove/poses"  # written by the recorder only


def message_type_name(key: str) -> str | None:
    """Which message (by Struct name in bus.messages) a key carries, None if unknown."""
    parts = str(key).split("/")
    if len(parts) == 3 and parts[0] == "fleet" and parts[1].isdigit():
        return {"sensor": "Sensor", "cmd": "Command", "state": "State",
                "view": "State"}.get(parts[2])
    if key == SIM_STATUS:
        return "SimStatus"
    for kind, k in CONFIG_KEYS.items():
        if key == k:
            return kind.capitalize()
    if key.startswith(ALIVE_PREFIX + "/"):
        return "Liveliness"
    return None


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
