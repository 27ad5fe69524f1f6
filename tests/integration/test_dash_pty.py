"""``fleet dash`` in a real pseudo-terminal against a running lockstep fleet."""

import fcntl
import os
import pty
import re
import select
import signal
import struct
import subprocess
import termios
import time

import pytest

from tests.conftest import FLEET, free_port, replay_rate

pytestmark = pytest.mark.integration
ANSI = re.compile(rb"\x1b\[[0-9;?]*[ -/]*[@-~]|\x1b[()][0-9A-Za-z]|\x1b[=>]")


def read_for(fd, seconds, until=None):
    """What the terminal showed for ``seconds`` (or until ``until(screen text)`` holds,
    checked on what arrived so far: a loaded machine takes longer to take off)."""
    out = b""
    end = time.monotonic() + seconds
    checked = time.monotonic()
    while time.monotonic() < end:
        r, _, _ = select.select([fd], [], [], 0.1)
        if r:
            try:
                out += os.read(fd, 65536)
            except OSError:
                break
        if until is not None and time.monotonic() - checked > 0.5:
            checked = time.monotonic()
            if until(ANSI.sub(b"", out[-20000:]).decode(errors="replace")):
                break
    return ANSI.sub(b"", out).decode(errors="replace")


ROW0_LOST = re.compile(r"│\s+0\*?\s[^│\n]*LOST")


def frame_width(text):
    """Width of the last frame on screen: the header box's top border spans the terminal
    (the widest untitled border)."""
    return max((len(m) for m in re.findall(r"╭─+╮", text)), default=0)


def all_flying(text):
    return all(re.search(rf"│ {i}\s+flying", text) for i in range(3))


def test_dash_shows_fleet_and_a_lost_link(procs):
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs.module("router", "tools.cli", "router", "-l", ep)
    for i in range(3):
        procs.module(f"agent{i}", "agentd.daemon", "--id", str(i), "-e", ep)
    procs.module("simd", "simd.daemon", "-n", "3", "--seed", "7", "--clock", "lockstep",
                "-e", ep)
    r = subprocess.run([*FLEET, "scenario", "paper", "--no-wait", "--timeout", "40",
                        "-e", ep], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    dash, master = spawn_dash("-e", ep)
    try:
        first = read_for(master, 40.0, until=all_flying)
        first += read_for(master, 2.0)
        assert all_flying(first[-20000:]), first[-3000:]
        assert "no fleet/<id>/view" not in first  # it watched the 10 Hz view stream
        times = [float(x) for x in re.findall(r"t=\s*([0-9.]+) s", first)]
        assert len(set(times)) > 3 and max(times) > min(times)  # numbers change live
        assert "L1 v" in first or "L2 v" in first
        # a link fault: everything agent 0 receives is lost, and its row of the link matrix
        # says so (agent 0 is the pinned leader: its row reads "0*")
        assert not ROW0_LOST.search(first[-6000:])
        r = subprocess.run([*FLEET, "faults", "set", "--to", "0",
                            "--loss", "1", "-e", ep], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0, r.stderr
        faulty = read_for(master, 30.0, until=lambda s: ROW0_LOST.search(s[-6000:]))
        faulty += read_for(master, 1.0)
        tail = faulty[-6000:]
        assert ROW0_LOST.search(tail) and "*->0: loss 100 %" in tail, tail
        procs.kill("agent1")  # its links go quiet: the matrix must say so
        later = read_for(master, 5.0)
        tail = later[-6000:]
        assert "LOST" in tail and re.search(r"│ 1\s+lost", tail), tail
        assert "agent 1 gone" in later
    finally:
        stop_dash(dash, master)
    assert dash.returncode == 0


def test_dash_on_a_replay(lockstep_recording, procs):
    """The same dashboard on `fleet replay --prefix replay/` of a recorded lockstep flight."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs.module("router", "tools.cli", "router", "-l", ep)
    dash, master = spawn_dash("--prefix", "replay/", "-e", ep)
    try:
        # its first frame: its subscriptions are declared (and the replay waits for one)
        read_for(master, 30.0, until=lambda s: frame_width(s) > 0)
        # replayed over about 45 s of wall time, more than the checks below take even on a
        # loaded machine: at its recorded speed the replay could end, and its agents be
        # shown gone, before the resized frame was read
        procs.module("replay", "tools.cli", "replay", str(lockstep_recording), "--prefix",
                     "replay/", "--rate", replay_rate(lockstep_recording, 45.0, 1.0), "-q",
                     "-e", ep)
        seen = read_for(master, 40.0, until=all_flying)
        seen += read_for(master, 2.0)
        assert all_flying(seen[-20000:]), seen[-3000:]
        assert "[replay replay/]" in seen and "no fleet/<id>/view" not in seen
        assert "L1 v" in seen or "L2 v" in seen
        assert frame_width(seen[-8000:]) == 140
        # the terminal is resized: the next frames are laid out for the new size
        fcntl.ioctl(master, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 100, 0, 0))
        resized = read_for(master, 20.0, until=lambda s: frame_width(s[-6000:]) == 100
                           and all_flying(s[-6000:]))
        assert frame_width(resized[-6000:]) == 100 and all_flying(resized[-6000:])
    finally:
        stop_dash(dash, master)
    assert dash.returncode == 0


def test_fleet_up_with_the_dashboard(procs):
    """`fleet up --dash`: the dashboard while the paper scenario flies, then the summary."""
    up, master = spawn_dash("--clock", "lockstep", "--dash", "--meeting",
                            f"tcp/127.0.0.1:{free_port()}", command="up")
    try:
        seen = read_for(master, 240.0, until=lambda s: "at phase end" in s[-5000:])
        seen += read_for(master, 1.0)
        up.wait(30)
    finally:
        stop_dash(up, master)
    assert up.returncode == 0, seen[-3000:]
    assert all_flying(seen) and re.search(r"t=25\.\d\d formation now triangle v7", seen)
    assert "triangle / L1 + circle" in seen  # the summary after the dashboard


def spawn_dash(*args, command="dash"):
    """``fleet dash ARGS`` (or another fleet command) in a 140x40 pseudo-terminal, in its
    own process group."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 140, 0, 0))
    env = {**os.environ, "TERM": "xterm-256color"}
    for name in ("CI", "COLUMNS", "LINES"):  # CI: "not interactive"; the others fix the size
        env.pop(name, None)
    dash = subprocess.Popen([*FLEET, command, *args],
                            stdin=slave, stdout=slave, stderr=slave, env=env,
                            start_new_session=True)
    os.close(slave)
    return dash, master


def stop_dash(dash, master):
    if dash.poll() is None:
        os.killpg(dash.pid, signal.SIGTERM)
    try:
        dash.wait(10)
    except subprocess.TimeoutExpired:
        os.killpg(dash.pid, signal.SIGKILL)
        dash.wait()
    os.close(master)
