"""fleetform: a fleet of simulated quadrotors flying in formation as distributed processes
over Zenoh (the backstepping consensus controller of the seed paper, corrected).

One installed package, one folder per concern (layers from the bottom; a module imports only
from its own layer or those below it, which ``tests/test_layers.py`` enforces):

    bus        the wire: every message (msgspec Structs), keys, the link-fault layer, the
               Zenoh session configuration and small session helpers
    topology   directed graphs, named topologies, formations (pure)
    control    control laws (pure): vehicle parameters, backstepping, consensus, references,
               the vehicle's failsafe
    scenarios  configuration as data: scenario files, their timelines, the configuration
               book (what is in force at a sim time)
    agentd     an agent: its per-tick logic, neighbour tracking, its daemon
    simd       the physics and the clock: vehicle model, fleet physics, lockstep clock, daemon
    tools      the ``fleet`` command and everything around a running fleet

In the repository each is a top-level folder (``bus/``, ``agentd/``, ...); installed they
are ``fleetform.bus``, ``fleetform.agentd``, ... (``pyproject.toml`` maps them).
"""

import os as _os

_here = _os.path.dirname(__file__)
_root = _os.path.dirname(_here)
# A source checkout (tests run from it, or ``python -m fleetform.tools.cli`` without
# installing): the sub-packages are this folder's siblings, not its children.
if not _os.path.isdir(_os.path.join(_here, "bus")) and \
        _os.path.isfile(_os.path.join(_root, "bus", "messages.py")):
    __path__.append(_root)  # noqa: F821 - a package's __path__ is defined by the import


def __getattr__(name: str) -> str:
    # ``fleetform.__version__`` on first use, not at import: importlib.metadata (email, csv,
    # zipfile, ...) would add about 2 MB to every fleetform process, each agent included
    if name != "__version__":
        raise AttributeError(f"module 'fleetform' has no attribute {name!r}")
    try:
        from importlib.metadata import version
        found = version("fleetform")
    except Exception:  # noqa: BLE001 - not installed (a bare checkout)
        found = "0+unknown"
    globals()["__version__"] = found  # looked up once
    return found
