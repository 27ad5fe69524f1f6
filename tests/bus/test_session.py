"""bus/session.py: the process flags every daemon shares (--cpus), the listen check."""

import argparse
import os
import subprocess
import sys

import pytest

from fleetform.bus.node import cli_main
from fleetform.bus.session import (
    ZENOH_RUNTIME,
    add_zenoh_args,
    check_listen,
    cpu_list,
    make_config,
    place_process,
)


@pytest.mark.parametrize("text, cpus", [("0", {0}), ("0,2", {0, 2}), ("1-3", {1, 2, 3}),
                                        (" 0 , 4-5", {0, 4, 5})])
def test_cpu_list(text, cpus):
    assert cpu_list(text) == cpus


@pytest.mark.parametrize("text", ["", "x", "3-1", "-1", "0,,1"])
def test_cpu_list_refuses_in_one_line(text):
    with pytest.raises(argparse.ArgumentTypeError, match="a CPU list looks like"):
        cpu_list(text)


def test_place_process_refuses_a_cpu_that_is_not_there():
    with pytest.raises(ValueError, match="not CPUs this process may run on"):
        place_process({(os.cpu_count() or 1) + 7})


def test_cli_main_places_the_process_before_it_runs():
    parser = argparse.ArgumentParser(prog="probe")
    add_zenoh_args(parser)
    mine = os.sched_getaffinity(0)
    first = min(mine)
    try:
        assert cli_main(lambda _args: len(os.sched_getaffinity(0)), parser,
                        ["--cpus", str(first)]) == 1
        assert os.sched_getaffinity(0) == {first}
    finally:
        for tid in os.listdir("/proc/self/task"):  # it placed every thread of this process
            try:
                os.sched_setaffinity(int(tid), mine)
            except OSError:
                pass


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_place_process_places_the_threads_already_running():
    """Importing numpy starts OpenBLAS's worker before a daemon is placed: it follows."""
    first = min(os.sched_getaffinity(0))
    code = ("import os, threading\n"
            "from fleetform.bus.session import place_process\n"
            "ev = threading.Event()\n"
            "t = threading.Thread(target=ev.wait)\n"
            "t.start()\n"
            f"place_process({{{first}}})\n"
            "print(sorted(os.sched_getaffinity(t.native_id)))\n"
            "ev.set()\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, process_group=0)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"[{first}]"


def test_cli_main_gives_zenoh_the_fleet_runtimes_unless_the_user_chose(monkeypatch):
    """Set before the daemon runs (so before its first session) and inherited by what it
    starts; a ZENOH_RUNTIME already in the environment is the user's and stays."""
    parser = argparse.ArgumentParser(prog="probe")
    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    seen = []
    cli_main(lambda _args: seen.append(os.environ.get("ZENOH_RUNTIME")) or 0, parser, [])
    assert seen == [ZENOH_RUNTIME]
    monkeypatch.setenv("ZENOH_RUNTIME", "(rx: (worker_threads: 2))")
    cli_main(lambda _args: seen.append(os.environ.get("ZENOH_RUNTIME")) or 0, parser, [])
    assert seen[-1] == "(rx: (worker_threads: 2))"


def test_a_profile_of_an_older_fleetform_is_refused_in_one_line(tmp_path):
    """A profile whose access control predates the keys in use (format 1: one shared
    recorder token) would leave a recorder unseen: refused, saying how to remake it."""
    import argparse
    import json

    from fleetform.bus.session import PROFILE_FORMAT, role_file

    (tmp_path / "viewer.json5").write_text("{}")
    args = argparse.Namespace(secure=str(tmp_path), zenoh_config=None)
    assert role_file(args, "viewer") == str(tmp_path / "viewer.json5")  # no manifest: as is
    (tmp_path / "fleet.json").write_text(json.dumps({"agents": 3, "roles": ["viewer"]}))
    with pytest.raises(ValueError, match=rf"format 1, this one needs {PROFILE_FORMAT}.*"
                       rf"fleet secure init {tmp_path} -n 3 --force"):
        role_file(args, "viewer")
    (tmp_path / "fleet.json").write_text(json.dumps({"format": PROFILE_FORMAT, "agents": 3}))
    assert role_file(args, "viewer") == str(tmp_path / "viewer.json5")


@pytest.mark.parametrize("endpoint", ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "tls/0.0.0.0:0",
                                      "tcp/:7447", "tcp/0.0.0.0:7447#iface=lo"])
def test_listening_on_every_interface_is_refused(endpoint):
    with pytest.raises(ValueError, match="will not listen on every interface"):
        check_listen(endpoint)
    with pytest.raises(ValueError, match="will not listen on every interface"):
        make_config(listen=["tcp/127.0.0.1:0", endpoint])


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:7447", "tcp/127.0.0.3:0", "tcp/[::1]:7447",
                                      "tls/10.0.0.2:7447", "tcp/localhost:7447"])
def test_an_address_of_the_host_may_be_listened_on(endpoint):
    assert check_listen(endpoint) == endpoint
