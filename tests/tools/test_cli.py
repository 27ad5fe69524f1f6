"""Command-line behaviour: help, one-line errors with a non-zero exit, no tracebacks."""

import contextlib
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import free_port

# a meeting point nobody holds: were a bad value taken, the fleet it starts meets nobody's
MEETING = f"tcp/127.0.0.1:{free_port()}"


def run(module, *args, timeout=30):
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True,
                          text=True, timeout=timeout, start_new_session=True)


@pytest.mark.parametrize("module,args,why", [
    ("fleetform.agentd.daemon", ["--id", "-1"], "agent ids are ranges and ids like 0-9,20"),
    ("fleetform.agentd.daemon", ["--id", "5-2"], "bad id range '5-2'"),
    ("fleetform.tools.cli", ["up", "--agents-per-process", "0"], "must be >= 1"),
    ("fleetform.agentd.daemon", ["--id", "1", "--gain", "att_a1=-3"], "att_a1 must be a positive"),
    ("fleetform.agentd.daemon", ["--id", "1", "--gain", "nonsense=3"], "unknown field"),
    ("fleetform.simd.daemon", ["-n", "0"], "-n must be >= 1"),
    ("fleetform.simd.daemon", ["--scenario", "nope"], "no scenario 'nope'"),
    ("fleetform.tools.cli", ["up", "--scenario", "nope"], "no scenario 'nope'"),
    ("fleetform.tools.cli", ["up", "-n", "4"], "is for 3 agents"),
    ("fleetform.tools.cli", ["up", "--scenario", "ring"], "give -n"),
    ("fleetform.tools.cli", ["formation", "blob"], "unknown formation 'blob'"),
    ("fleetform.tools.cli", ["topology", "hypercube"], "unknown topology 'hypercube'"),
    ("fleetform.tools.cli", ["reference", "circle", "speed=3"], "no parameter 'speed'"),
    ("fleetform.tools.cli", ["up", "--meeting", "udp/x"], "meeting point must look like"),
    ("fleetform.agentd.daemon", ["--id", "1", "--cpus", "4095"], "not CPUs this process may"),
    ("fleetform.tools.cli", ["record", "-o", "x.mcap", "--nice", "30"], "--nice must be 0..19"),
    ("fleetform.simd.daemon", ["--duration", "-1"], "--duration must be > 0"),
    # a physics rate below the control rate (the rates themselves are argparse types)
    ("fleetform.simd.daemon", ["--control-hz", "200", "--physics-hz", "100", "-e",
                               "tcp/127.0.0.1:1"], "need 0 < --control-hz <= --physics-hz"),
    ("fleetform.tools.cli", ["up", "--record", "/nonexistent/dir/run.mcap", "--meeting",
                             MEETING], "no directory /nonexistent/dir to write it in"),
    ("fleetform.tools.cli", ["record", "-o", "/nonexistent/dir/run.mcap", "-e", MEETING],
     "no directory /nonexistent/dir to write it in"),
])
def test_bad_input_is_one_line_and_nonzero(module, args, why):
    r = run(module, *args)
    assert r.returncode == 2
    assert why in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args,why", [
    (["up", "--duration", "-1"], "argument --duration: must be > 0, got -1.0"),
    (["up", "--duration", "0"], "argument --duration: must be > 0, got 0.0"),
    (["sweep", "--duration", "nan"], "argument --duration: must be > 0, got nan"),
    (["record", "-o", "x.mcap", "--duration", "-5"], "argument --duration: must be > 0"),
    (["up", "--loss", "2"], "argument --loss: a probability is between 0 and 1"),
    # each of these was taken before (--hosts 0 as no --hosts; the others failed later or
    # not at all); the meeting point is one nobody holds, in case one is taken again
    (["up", "--hosts", "0", "--meeting", MEETING], "argument --hosts: must be >= 1"),
    (["up", "--seed", "-1", "--meeting", MEETING], "a seed is a whole number >= 0"),
    (["up", "--foxglove", "99999", "--meeting", MEETING], "a port is 1 .. 65535"),
    (["up", "--start-timeout", "0", "--meeting", MEETING],
     "argument --start-timeout: must be > 0"),
    (["sweep", "--jitter", "-1"], "argument --jitter: must be >= 0"),
    (["dash", "--plain", "--plain-every", "0", "-e", "tcp/127.0.0.1:1"],
     "argument --plain-every: must be > 0"),
    (["formation", "hline", "--spacing", "0", "-e", "tcp/127.0.0.1:1"],
     "argument --spacing: must be > 0"),
    (["formation", "hline", "--altitude", "-1", "-e", "tcp/127.0.0.1:1"],
     "argument --altitude: must be >= 0"),
    # --rate nan replayed nothing, forever; the others were taken and quietly ignored (or,
    # --refresh nan, failed after the first frame)
    (["replay", "x.mcap", "--rate", "nan"], "argument --rate: must be > 0, got nan"),
    (["replay", "x.mcap", "--start-offset", "-3"], "argument --start-offset: must be >= 0"),
    (["replay", "x.mcap", "--wait-listener", "nan"], "argument --wait-listener: must be >= 0"),
    (["dash", "--plain", "--refresh", "nan", "-e", "tcp/127.0.0.1:1"],
     "argument --refresh: must be > 0, got nan"),
    (["formation", "hline", "--at", "nan", "-e", "tcp/127.0.0.1:1"],
     "argument --at: must be a finite number, got nan"),
    (["faults", "clear", "--at", "inf", "-e", "tcp/127.0.0.1:1"],
     "argument --at: must be a finite number, got inf"),
])
def test_bad_option_values_are_argparse_errors(args, why):
    """The usage, then the one line that says what is wrong (argparse's own form)."""
    r = run("fleetform.tools.cli", *args)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert why in r.stderr.strip().splitlines()[-1], r.stderr


@pytest.mark.parametrize("module,args,why", [
    # 0 was once read as "not given" (the scenario's 100 Hz)
    ("fleetform.simd.daemon", ["--control-hz", "0"], "argument --control-hz: must be > 0"),
    # each taken before: nan flew as nan, or failed later in numpy's words or a traceback
    ("fleetform.simd.daemon", ["--area", "nan"], "argument --area: must be > 0, got nan"),
    ("fleetform.simd.daemon", ["--physics-hz", "nan"], "argument --physics-hz: must be > 0"),
    ("fleetform.simd.daemon", ["--lockstep-timeout", "nan"],
     "argument --lockstep-timeout: must be > 0"),
    ("fleetform.simd.daemon", ["--seed", "-1"], "a seed is a whole number >= 0"),
    ("fleetform.agentd.daemon", ["--id", "1", "--control-hz", "inf"],
     "argument --control-hz: must be > 0, got inf"),
])
def test_bad_daemon_option_values_are_argparse_errors(module, args, why):
    r = run(module, *args, "-e", MEETING)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert why in r.stderr.strip().splitlines()[-1], r.stderr


def test_a_profile_listening_on_every_interface_is_refused(tmp_path):
    r = run("fleetform.tools.cli", "secure", "init", str(tmp_path / "p"), "-n", "2",
            "--meeting", "tls/0.0.0.0:7447")
    assert r.returncode == 2 and "will not listen on every interface" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "p").exists()


def test_a_scenario_fault_rule_that_matches_no_link(tmp_path):
    f = tmp_path / "lossy.toml"
    f.write_text('name = "lossy"\nduration = 5\n[[events]]\nt = 0\ntopology = "L1"\n'
                 'formation = "hline"\naltitude = 1\n'
                 'faults = [{link = "sensor", src = 1, loss = 0.5}]\n')
    r = run("fleetform.tools.cli", "up", "-n", "3", "--scenario", str(f), "--meeting", MEETING)
    assert r.returncode == 2 and "fault rule matches no link: a sensor link" in r.stderr, \
        r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_a_router_on_a_port_in_use_says_so_in_one_line():
    import socket
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        r = run("fleetform.tools.cli", "router", "-l", f"tcp/127.0.0.1:{port}")
    assert r.returncode == 2 and "Address already in use" in r.stderr, r.stderr
    assert "pick another port" in r.stderr and ".rs:" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_fleet_up_with_a_foxglove_port_in_use_says_so_before_it_starts():
    """It started the fleet and printed 'Foxglove: open ws://127.0.0.1:PORT', a port held
    by someone else, while its bridge had failed to bind."""
    import socket
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        r = run("fleetform.tools.cli", "up", "--meeting", MEETING, "--foxglove", str(port),
                "--clock", "lockstep", "--duration", "1", "-q")
    assert r.returncode == 2, r.stdout + r.stderr
    assert f"--foxglove port tcp/127.0.0.1:{port} is in use" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_bad_scenario_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('name = "bad"\nduration = 5\n[[events]]\nt = 0\ntopology = "chain"\n'
                 'pinned = "none"\nformation = "line"\naltitude = 1\n')
    r = run("fleetform.tools.cli", "up", "-n", "3", "--scenario", str(f))
    assert r.returncode == 2 and "strongly connected" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("module", ["fleetform.agentd.daemon", "fleetform.simd.daemon",
                                    "fleetform.tools.cli"])
def test_help_explains(module):
    r = run(module, "--help")
    assert r.returncode == 0, r.stderr
    assert ("COMMAND" if module.endswith("cli") else "--connect") in r.stdout


@pytest.mark.parametrize("module,prog", [("fleetform.agentd.daemon", "agentd"),
                                         ("fleetform.simd.daemon", "simd"),
                                         ("fleetform.tools.cli", "fleet")])
def test_version_names_fleetform_and_zenoh(module, prog):
    from importlib.metadata import version

    r = run(module, "--version")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"{prog} (fleetform) {version('fleetform')}, "
                               f"eclipse-zenoh {version('eclipse-zenoh')}, Python 3."), r.stdout


def test_fleet_up_help_lists_options():
    r = run("fleetform.tools.cli", "up", "--help")
    for opt in ("-n", "--scenario", "--clock", "--meeting"):
        assert opt in r.stdout


@pytest.mark.parametrize("router", [False, True])
def test_agentd_alone_says_what_it_waits_for(tmp_path, router):
    """Nobody at the meeting point: it says so (it said "waiting for simd", as if it had
    reached a fleet). A router and no simd: it names simd and the missing configuration."""
    import zenoh

    from fleetform.bus.session import make_config

    ep = f"tcp/127.0.0.1:{free_port()}"
    with contextlib.ExitStack() as stack:
        if router:
            stack.enter_context(zenoh.open(make_config(connect=[], listen=[ep], mode="router")))
        log = stack.enter_context(open(tmp_path / "agentd.log", "wb"))
        p = subprocess.Popen([sys.executable, "-m", "fleetform.agentd.daemon", "--id", "2",
                              "-e", ep], stdout=log, stderr=subprocess.STDOUT,
                             start_new_session=True)
        try:
            deadline = time.monotonic() + 15
            text = ""
            while time.monotonic() < deadline and "waiting for" not in text:
                time.sleep(0.2)
                text = (tmp_path / "agentd.log").read_text()
            if router:
                assert "waiting for simd" in text and ep in text
                assert "a formation on fleet/formation" in text
                assert "not reached yet" not in text
            else:
                assert f"(meeting point {ep}: not reached yet)" in text
                assert f"waiting for the meeting point {ep} (nobody there" in text
            os.killpg(p.pid, signal.SIGTERM)  # stops cleanly on SIGTERM
            assert p.wait(10) == 0
        finally:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def test_dash_without_a_terminal_refuses_in_one_line():
    r = run("fleetform.tools.cli", "dash", "-e", f"tcp/127.0.0.1:{free_port()}")
    assert r.returncode == 2 and "needs a terminal" in r.stderr and "--plain" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_dash_plain_mode_says_it_waits_for_the_fleet():
    ep = f"tcp/127.0.0.1:{free_port()}"
    r = run("fleetform.tools.cli", "dash", "--plain", "--plain-every", "0.5", "--duration", "1.5",
            "-e", ep)
    assert r.returncode == 0 and f"waiting for fleet at {ep}" in r.stdout


def test_the_fleet_command_starts_without_the_physics_kernels():
    """numba costs 0.3 s to import: only simd and the commands that integrate physics pay it,
    not every `fleet` command at start-up."""
    probe = ("import sys, fleetform.tools.cli; print(sorted(m for m in sys.modules "
             "if m == 'numba' or m.startswith('fleetform.simd')))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=60, start_new_session=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize("argv", [["up", "--record", "{f}", "--meeting", MEETING],
                                  ["record", "-o", "{f}", "-e", MEETING],
                                  ["record", "-o", "{f}", "--split-size", "1M", "-e", MEETING]])
def test_an_existing_recording_is_not_replaced_without_overwrite(tmp_path, argv):
    """fleet up --record and fleet record refuse a file that exists (with a split, its
    first part) before anything starts, and leave it as it was."""
    f = tmp_path / "run.mcap"
    split = "--split-size" in argv
    existing = tmp_path / "run_0.mcap" if split else f
    existing.write_bytes(b"an earlier recording")
    r = run("fleetform.tools.cli", *[a.format(f=f) for a in argv])
    assert r.returncode == 2, r.stdout + r.stderr
    assert f"{existing} exists: pick another name, or pass --overwrite" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert existing.read_bytes() == b"an earlier recording"


def test_overwrite_lets_a_recording_replace_an_existing_file(tmp_path):
    from fleetform.tools.recorder import check_output

    f = tmp_path / "run.mcap"
    f.write_bytes(b"old")
    check_output(str(f), overwrite=True)
    check_output(str(tmp_path / "new.mcap"))
    with pytest.raises(ValueError, match="exists"):
        check_output(str(f))
