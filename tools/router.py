"""``fleet router``: a Zenoh router on the meeting point, holding nothing but the rendezvous
(peers link to each other directly once they met there; docs/architecture.md)."""

from __future__ import annotations

import argparse

import zenoh

from fleetform.bus.node import Stopper, setup_logging
from fleetform.bus.session import MEETING_POINT, add_zenoh_args, make_config, role_file


def add_parser(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("router", help="hold the fleet's meeting point (a zenoh router)",
                       description="A zenoh router on the meeting point (default "
                                   f"{MEETING_POINT}); 'fleet up' starts one itself.")
    add_zenoh_args(r)
    r.set_defaults(func=run_router)


def run_router(args: argparse.Namespace) -> int:
    log = setup_logging("fleet-router", "info")
    secure = bool(args.secure)
    listen = args.listen or (None if secure else [MEETING_POINT])
    stopper = Stopper()
    conf = make_config(connect=args.connect or ([] if not secure else None), listen=listen,
                       mode="router", cfg=args.cfg, config_file=role_file(args, "router"),
                       tls=secure)
    with zenoh.open(conf):
        log.info("router listening on %s%s", ", ".join(listen or ["its profile's endpoints"]),
                 " (secured: TLS, mutual authentication, access control)" if secure else "")
        while not stopper.stopped:
            stopper.event.wait(0.5)
    return 0
