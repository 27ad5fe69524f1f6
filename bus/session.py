"""Zenoh session configuration shared by every daemon and tool.

Defaults obey the loopback rule: multicast scouting off, a listener on 127.0.0.1 with an
ephemeral port (so peers gossip loopback locators and link directly), and a connection to
the fleet's meeting point ``tcp/127.0.0.1:7447``, held by ``fleet router``
(docs/architecture.md). The usual Zenoh flags (``-e -l -m --cfg -c``) override them; a
config file (``-c FILE``, or ``--secure DIR``, which picks the process's role file
``DIR/<role>.json5`` written by ``fleet secure init``) keeps its own endpoints and mode
unless a flag overrides them. Multicast scouting is always off.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import os
import socket
from collections.abc import Sequence
from pathlib import Path

import zenoh

MEETING_POINT = "tcp/127.0.0.1:7447"
LOOPBACK_LISTEN = "tcp/127.0.0.1:0"
# what a security profile's access control must allow; written by fleet secure init into
# DIR/fleet.json. 2: each recorder's token is fleet/alive/recorder/<name> (1 allowed only
# fleet/alive/recorder, so a recorder of today would go unseen and fleet up would wait).
# 3: simd and each agent also hold a claim token, <its token>/<instance> (bus/node.py:
# Claims), which 2 did not allow, so two started at the same moment would go unseen
PROFILE_FORMAT = 3
# Zenoh's runtimes (docs/architecture.md, "Threads"): by default a received message wakes
# both receive workers and the runtime its link was set up on; with one receive worker that
# also takes the accept and connect runtimes' work, it wakes one thread.
ZENOH_RUNTIME = "(rx: (worker_threads: 1), acc: (handover: rx), net: (handover: rx))"


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    """Add Zenoh's usual session flags, spelled as zenohd and zenoh-python's examples do."""
    g = parser.add_argument_group("zenoh session")
    g.add_argument("-e", "--connect", action="append", metavar="ENDPOINT",
                   help=f"endpoint to connect to (repeatable; default {MEETING_POINT})")
    g.add_argument("-l", "--listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {LOOPBACK_LISTEN})")
    g.add_argument("-m", "--mode", choices=["peer", "client", "router"], default=None,
                   help="zenoh session mode (default peer)")
    g.add_argument("--cfg", action="append", metavar="KEY:VALUE", default=[],
                   help="set a zenoh config path to a JSON5 value, e.g. "
                        "'transport/link/tx/lease:2000' (repeatable)")
    g.add_argument("-c", "--zenoh-config", metavar="FILE", help="zenoh JSON5 config file")
    g.add_argument("--secure", metavar="DIR",
                   help="run with the security profile in DIR ('fleet secure init'): this "
                        "process's own identity and config (DIR/<role>.json5): TLS links with "
                        "mutual authentication, access control by role, configuration only "
                        "as the operator signed it; tcp/ endpoints given with -e/-l become "
                        "tls/")
    p = parser.add_argument_group("process")
    p.add_argument("--cpus", type=cpu_list, default=None, metavar="LIST",
                   help="run on these CPUs only, as taskset -c spells them: 0, 0,2 or 0-3 "
                        "(fleet up places its processes this way: docs/architecture.md, "
                        "'Placement')")


def cpu_list(text: str) -> set[int]:
    """``0``, ``0,2`` or ``0-3`` (as ``taskset -c``): a set of CPU numbers."""
    cpus: set[int] = set()
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            first, last = int(lo), int(hi or lo)
            if first < 0 or last < first:
                raise ValueError
            cpus.update(range(first, last + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a CPU list looks like 0, 0,2 or 0-3; got "
                                         f"{text!r}") from None
    return cpus


def place_process(cpus: set[int] | None, nice: int = 0) -> None:
    """Run this process on ``cpus`` only (None: leave it) and ``nice`` steps nicer. Called
    before the session opens, so every thread Zenoh starts inherits both. The threads
    already running are placed too: importing numpy starts OpenBLAS's (idle) worker, which
    would otherwise keep every CPU."""
    if not 0 <= nice <= 19:
        raise ValueError(f"--nice must be 0..19, got {nice}")
    if cpus:
        try:
            for tid in _threads() or [0]:
                try:
                    os.sched_setaffinity(tid, cpus)
                except ProcessLookupError:
                    pass  # a thread that just ended
        except OSError:
            raise ValueError(f"--cpus {','.join(map(str, sorted(cpus)))}: not CPUs this "
                             f"process may run on (this machine has {os.cpu_count()})"
                             ) from None
    if nice:
        os.nice(nice)


def _threads() -> list[int]:
    """This process's threads (none where there is no /proc: then only the caller's)."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return []


def set_zenoh_runtime() -> None:
    """Give Zenoh fleetform's runtime settings unless the environment already holds some
    (``ZENOH_RUNTIME``, read once, when the first session opens; processes started from this
    one inherit it)."""
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)


def make_config(connect: Sequence[str] | None = None, listen: Sequence[str] | None = None,
                mode: str | None = None, cfg: Sequence[str] = (),
                config_file: str | None = None, tls: bool = False) -> zenoh.Config:
    """A Zenoh config with loopback-only defaults (or a file's own settings), then the
    caller's overrides applied; ``tls``: every tcp/ endpoint given becomes tls/."""
    if config_file:
        try:
            conf = zenoh.Config.from_file(config_file)
        except zenoh.ZError as exc:
            raise ValueError(f"zenoh config {config_file}: {str(exc).splitlines()[0]}") from None
    else:
        conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    if tls:
        connect = None if connect is None else [_as_tls(e) for e in connect]
        listen = None if listen is None else [_as_tls(e) for e in listen]
    if mode is not None or not config_file:
        conf.insert_json5("mode", json.dumps(mode or "peer"))
    if connect is not None or not config_file:
        connect = list(connect) if connect is not None else [MEETING_POINT]
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen is None and mode == "client":
        listen = []  # a client listens on nothing: it reaches the fleet through its router
    if listen is not None or not config_file:
        listen = [check_listen(e) for e in listen] if listen is not None else [LOOPBACK_LISTEN]
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    # A peer must keep retrying its meeting point, so daemons start in any order.
    conf.insert_json5("connect/timeout_ms", "-1")
    conf.insert_json5("connect/exit_on_failure", "false")
    conf.insert_json5("connect/retry",
                      '{"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}')
    for item in cfg:
        key, sep, value = item.partition(":")
        if not sep:
            raise ValueError(f"--cfg expects KEY:VALUE, got {item!r}")
        conf.insert_json5(key, value)
    return conf


def check_listen(endpoint: str) -> str:
    """``endpoint`` if a process may listen on it; a one-line ValueError for an unspecified
    address (0.0.0.0, [::]), which listens on every interface of the host: fleetform listens
    only on addresses it is given (loopback by default; docs/deploy.md)."""
    locator = endpoint.split("?", 1)[0].split("#", 1)[0]
    host = locator.partition("/")[2].rpartition(":")[0].strip("[]")
    try:
        unspecified = host == "" or ipaddress.ip_address(host).is_unspecified
    except ValueError:
        unspecified = False  # a host name: it resolves to the addresses it names
    if unspecified:
        raise ValueError(f"will not listen on every interface ({endpoint}): give an address "
                         "of this host, e.g. tcp/127.0.0.1:7447 (docs/deploy.md)")
    return endpoint


def _as_tls(endpoint: str) -> str:
    return "tls/" + endpoint[4:] if endpoint.startswith("tcp/") else endpoint


def role_file(args: argparse.Namespace, role: str) -> str | None:
    """The config file of this process: ``--secure DIR`` picks ``DIR/<role>.json5``."""
    secure = getattr(args, "secure", None)
    own = getattr(args, "zenoh_config", None)
    if not secure:
        return own
    if own:
        raise ValueError("give --secure DIR or -c FILE, not both")
    path = Path(secure) / f"{role}.json5"
    if not path.is_file():
        raise ValueError(f"no identity for {role!r} in {secure} (create the profile with "
                         f"'fleet secure init {secure} -n N')")
    check_profile(Path(secure))
    return str(path)


def check_profile(secure: Path) -> None:
    """Refuse, in one line, a profile made by an older fleetform whose access control no
    longer matches the keys (a profile without ``fleet.json`` was not made by ``fleet
    secure init`` and is taken as it is)."""
    try:
        manifest = json.loads((secure / "fleet.json").read_text())
    except FileNotFoundError:
        return
    except (OSError, ValueError) as exc:
        raise ValueError(f"{secure}/fleet.json cannot be read ({exc})") from None
    if not isinstance(manifest, dict):
        manifest = {}
    got = manifest.get("format", 1)
    if got < PROFILE_FORMAT:
        n = manifest.get("agents", "N")
        raise ValueError(f"the security profile {secure} is of an older fleetform (format "
                         f"{got}, this one needs {PROFILE_FORMAT}: its access control lacks "
                         f"keys in use now); make it again with 'fleet secure init {secure} "
                         f"-n {n} --force'")


def config_from_args(args: argparse.Namespace, role: str = "viewer") -> zenoh.Config:
    """This process's session config; ``role`` names its identity under ``--secure``."""
    return make_config(args.connect, args.listen, args.mode, args.cfg, role_file(args, role),
                       tls=bool(getattr(args, "secure", None)))


def endpoint_free(endpoint: str) -> bool:
    """Whether a ``tcp/HOST:PORT`` endpoint could be listened on here (nobody holds it)."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "tls") or not (port.isascii() and port.isdigit()):
        return False
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host.strip("[]"), int(port)))
        except OSError:
            return False
    return True


def config_holding_meeting_point(args: argparse.Namespace) -> tuple[zenoh.Config, bool]:
    """The config of a command that publishes to whoever is there (``fleet replay``): when
    nobody holds the meeting point and the user chose no listeners, it listens there
    itself, so a dashboard or a recorder started beside it meets it instead of waiting for
    a router forever. (config, whether it holds the meeting point)."""
    meet = meeting_point(args)
    role = "operator"
    if args.listen is None and args.mode in (None, "peer") and endpoint_free(meet):
        return make_config(args.connect, [meet, LOOPBACK_LISTEN], args.mode, args.cfg,
                           role_file(args, role), tls=bool(args.secure)), True
    return config_from_args(args, role), False


def meeting_point(args: argparse.Namespace) -> str:
    if args.connect:
        return _as_tls(args.connect[0]) if getattr(args, "secure", None) else args.connect[0]
    return _as_tls(MEETING_POINT) if getattr(args, "secure", None) else MEETING_POINT
