"""``fleet``: launch a fleet, change a running one, and the tools around it.

Each command's parser sits beside its code (``add_parser`` in its module); this module only
puts them together and turns expected errors into one line and exit status 2.
"""

from __future__ import annotations

import argparse
import sys

from fleetform.bus.node import cli_main
from fleetform.control.reference import ReferenceError
from fleetform.scenarios.scenario import ScenarioError, builtin_names
from fleetform.tools import (
    bench,
    change,
    launcher,
    mcapio,
    plot,
    recorder,
    replay,
    report,
    router,
    secure,
    sweep,
)
from fleetform.tools.dash import app as dash
from fleetform.tools.mcapio import RecordingError
from fleetform.tools.scene import bridge as foxglove_bridge
from fleetform.topology.graph import TopologyError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fleet",
        description="fleetform: fly a fleet of simulated quadrotors in formation, one process "
                    "per agent, over Zenoh.",
        epilog="Each command has its own --help. Scenarios shipped: "
               + ", ".join(builtin_names()))
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    router.add_parser(sub)
    launcher.add_parser(sub)
    change.add_parsers(sub)
    recorder.add_parser(sub)
    replay.add_parser(sub)
    plot.add_parser(sub)
    report.add_parser(sub)
    dash.add_parser(sub)
    foxglove_bridge.add_parser(sub)
    mcapio.add_parser(sub)
    secure.add_parser(sub)
    sweep.add_parser(sub)
    bench.add_parser(sub)
    return p


def _run(args: argparse.Namespace) -> int:
    try:
        return args.func(args)
    except (ScenarioError, TopologyError, ReferenceError, RecordingError) as exc:
        raise ValueError(str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    return cli_main(_run, build_parser(), argv if argv is not None else sys.argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
