"""fleet up places a fleet whose agents are in one agentd: simd and that host on the first
CPU (every thread of them), the router and the recorder on the others; and a fleet of one
process per agent: simd on the first CPU, the agents round robin from the next."""

import os
import signal
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from fleetform.bus.node import thread_names
from tests.conftest import free_port

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2,
                                 reason="placement needs two CPUs")]

ROLES = {"simd.daemon": "simd", "agentd.daemon": "agentd", "cli router": "router",
         "cli record": "recorder"}


def command_lines(pid: int) -> dict[int, list[str]]:
    """The command line of each child of ``pid``."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            argv = (d / "cmdline").read_bytes().decode().split("\0")
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid:
            out[int(d.name)] = argv
    return out


def children(pid: int) -> dict[str, int]:
    """fleet up's children by role (their parent is it)."""
    out = {}
    for child, argv in command_lines(pid).items():
        cmd = " ".join(argv)
        for pattern, role in ROLES.items():
            if f"fleetform.{pattern}" in cmd or f"tools.{pattern}" in cmd:
                out[role] = child
    return out


def thread_cpus(pid: int) -> set[frozenset[int]]:
    """The CPU sets of every thread of ``pid``."""
    out: set[frozenset[int]] = set()
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except FileNotFoundError:
        return out  # it ended (a transient child): none
    for t in tasks:
        try:
            out.add(frozenset(os.sched_getaffinity(int(t.name))))
        except OSError:
            pass  # a thread that just ended
    return out


def simd_and_agents(pid: int) -> dict[str, int]:
    """fleet up's simd and agentd children: "simd", "agent <id>"."""
    out = {}
    for child, argv in command_lines(pid).items():
        if any(a.endswith("simd.daemon") for a in argv):
            out["simd"] = child
        elif any(a.endswith("agentd.daemon") for a in argv):
            out[f"agent {argv[argv.index('--id') + 1]}"] = child
    return out


def wait_placed(p, procs, roles: Callable[[int], dict[str, int]],
                want: dict[str, set[frozenset[int]]], seen: dict[str, int]) -> None:
    """Until (at most 120 s) the threads of each of fleet up's children ``roles(p.pid)``
    run on the CPUs ``want`` says; ``seen`` collects their pids for the teardown."""
    deadline = time.monotonic() + 120
    got: dict[str, set] = {}
    while time.monotonic() < deadline and p.poll() is None:
        seen.update(roles(p.pid))
        got = {role: thread_cpus(pid) for role, pid in seen.items()}
        if got == want:
            return
        time.sleep(0.2)
    assert got == want, (got, procs.log("fleet"))


def stop_all(procs, seen: dict[str, int]) -> None:
    procs.stop(["fleet"], timeout=30)
    for pid in seen.values():  # never left behind, whatever happened in the test
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_fleet_up_places_a_one_host_fleet(procs, tmp_path, monkeypatch):
    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)  # a user's own would be kept
    mine = os.sched_getaffinity(0)
    first, rest = min(mine), frozenset(mine - {min(mine)})
    want = {"simd": {frozenset({first})}, "agentd": {frozenset({first})}, "router": {rest},
            "recorder": {rest}}
    p = procs.module("fleet", "tools.cli", "up", "--clock", "lockstep", "--duration", "900",
                     "--meeting", f"tcp/127.0.0.1:{free_port()}", "--record",
                     str(tmp_path / "run.mcap"))
    seen: dict[str, int] = {}
    try:
        wait_placed(p, procs, children, want, seen)
        assert f"placement: simd and the agents on CPU {first}" in procs.log("fleet")
        # every process on the fleet's Zenoh runtimes (bus/session.py ZENOH_RUNTIME), read
        # before its first session: the receive runtime took the link runtimes' work (on
        # Zenoh's defaults acc-0 and net-0 run from the first session on)
        # (a process is placed as it starts; its receive runtime starts when it links, a
        # moment later: simd, started last, may not have linked yet when the CPUs match)
        deadline = time.monotonic() + 60
        while True:
            names = {role: set(thread_names(pid).values()) for role, pid in seen.items()}
            if all("rx-0" in t for t in names.values()) or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        for role, threads in names.items():
            assert "rx-0" in threads and not threads & {"acc-0", "net-0"}, (role, threads)
        # the recorder also yields by priority: nice 10 above the fleet
        assert os.getpriority(os.PRIO_PROCESS, seen["recorder"]) == \
            min(os.getpriority(os.PRIO_PROCESS, seen["simd"]) + 10, 19)
    finally:
        stop_all(procs, seen)


def test_fleet_up_places_processes_of_one_agent_each(procs, tmp_path):
    """simd on the first CPU, agent process k on the CPU k + 1 after it (round robin)."""
    mine = sorted(os.sched_getaffinity(0))
    want = {"simd": {frozenset({mine[0]})}}
    want.update({f"agent {k}": {frozenset({mine[(k + 1) % len(mine)]})} for k in range(3)})
    p = procs.module("fleet", "tools.cli", "up", "-n", "3", "--agents-per-process", "1",
                     "--clock", "lockstep", "--duration", "900",
                     "--meeting", f"tcp/127.0.0.1:{free_port()}", "--record",
                     str(tmp_path / "run.mcap"))
    seen: dict[str, int] = {}
    try:
        wait_placed(p, procs, simd_and_agents, want, seen)
        assert (f"placement: simd on CPU {mine[0]}, agent process k on CPU "
                f"{', '.join(str(mine[(k + 1) % len(mine)]) for k in range(3))}"
                ) in procs.log("fleet")
    finally:
        stop_all(procs, seen)
