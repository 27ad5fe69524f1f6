"""Zenoh session configuration shared by every daemon and tool.

Defaults obey the loopback rule: multicast scouting off, a listener on 127.0.0.1 with an
ephemeral port (so peers gossip loopback locators and link directly), and a connection to
the fleet's meeting point ``tcp/127.0.0.1:7447``, held by ``fleet router``
(docs/architecture.md). The usual Zenoh flags (``-e -l -m --cfg -c``) override them.
"""

from __future__ import annotations

import argparse
import json
import socket
from collections.abc import Sequence

import zenoh

MEETING_POINT = "tcp/127.0.0.1:7447"
LOOPBACK_LISTEN = "tcp/127.0.0.1:0"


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


def make_config(connect: Sequence[str] | None = None, listen: Sequence[str] | None = None,
                mode: str | None = None, cfg: Sequence[str] = (),
                config_file: str | None = None) -> zenoh.Config:
    """A Zenoh config with loopback-only defaults, then the caller's overrides applied."""
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("mode", json.dumps(mode or "peer"))
    connect = list(connect) if connect is not None else [MEETING_POINT]
    listen = list(listen) if listen is not None else [LOOPBACK_LISTEN]
    conf.insert_json5("connect/endpoints", json.dumps(connect))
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


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    return make_config(args.connect, args.listen, args.mode, args.cfg, args.zenoh_config)


def endpoint_free(endpoint: str) -> bool:
    """Whether a ``tcp/HOST:PORT`` endpoint could be listened on here (nobody holds it)."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto != "tcp" or not port.isdigit():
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
    if args.listen is None and args.mode in (None, "peer") and endpoint_free(meet):
        return make_config(args.connect, [meet, LOOPBACK_LISTEN], args.mode, args.cfg,
                           args.zenoh_config), True
    return config_from_args(args), False


def meeting_point(args: argparse.Namespace) -> str:
    return (args.connect or [MEETING_POINT])[0]
