"""fleet up places a fleet whose agents are in one agentd: simd and that host on the first
CPU (every thread of them), the router and the recorder on the others."""

import os
import signal
import time
from pathlib import Path

import pytest

from fleetform.bus.node import thread_names
from tests.conftest import free_port

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2,
                                 reason="placement needs two CPUs")]

ROLES = {"simd.daemon": "simd", "agentd.daemon": "agentd", "cli router": "router",
         "cli record": "recorder"}


def children(pid: int) -> dict[str, int]:
    """fleet up's children by role (their parent is it)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid:
            for pattern, role in ROLES.items():
                if f"fleetform.{pattern}" in cmd or f"tools.{pattern}" in cmd:
                    out[role] = int(d.name)
    return out


def thread_cpus(pid: int) -> set[frozenset[int]]:
    """The CPU sets of every thread of ``pid``."""
    out = set()
    for t in Path(f"/proc/{pid}/task").iterdir():
        try:
            out.add(frozenset(os.sched_getaffinity(int(t.name))))
        except OSError:
            pass  # a thread that just ended
    return out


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
        deadline = time.monotonic() + 120
        got: dict[str, set] = {}
        while time.monotonic() < deadline and p.poll() is None:
            seen.update(children(p.pid))
            got = {role: thread_cpus(pid) for role, pid in seen.items()}
            if got == want:
                break
            time.sleep(0.2)
        assert got == want, (got, procs.log("fleet"))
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
        procs.stop(["fleet"], timeout=30)
        for pid in seen.values():  # never left behind, whatever happened above
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
