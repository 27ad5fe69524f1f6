"""Processes that try to get around a secured fleet, for the tests (loopback only, bounded):

    python -m tests.secure_probe impostor DIR ROLE ENDPOINT SECONDS
        holds ROLE's identity but no scruples (its own access control removed) and publishes
        well-formed fleet/1/state messages at 100 Hz: agent 1 moved 1 m, seq from 10^9
    python -m tests.secure_probe formation DIR ROLE ENDPOINT
        publishes a well-formed Formation (version 10^12) with ROLE's identity, 3 s
    python -m tests.secure_probe nocert DIR ENDPOINT
        tries to open a session with no certificate (TLS, then plain TCP) and subscribe;
        prints what happened
"""

from __future__ import annotations

import json
import sys
import time

import zenoh

from fleetform.bus.messages import Formation, State, encode


def identity_config(dir_: str, role: str, endpoint: str) -> zenoh.Config:
    with open(f"{dir_}/{role}.json5") as f:
        raw = json.load(f)
    raw.pop("access_control", None)  # an impostor does not restrain itself
    raw["connect"]["endpoints"] = [endpoint]
    return zenoh.Config.from_json5(json.dumps(raw))


def impostor(dir_: str, role: str, endpoint: str, seconds: float) -> int:
    with zenoh.open(identity_config(dir_, role, endpoint)) as s:
        pub = s.declare_publisher("fleet/1/state")
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < seconds:
            k += 1
            st = State(seq=10**9 + k, t=k / 100, stamp=time.time_ns(), id=1, tick=k,
                       pos=(2.0, 0.0, 1.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0),
                       att=(0.0, 0.0, 0.0), topology_version=1, formation_version=2)
            pub.put(encode(st))
            time.sleep(0.01)
        print(f"published {k} forged states")
    return 0


def formation(dir_: str, role: str, endpoint: str) -> int:
    msg = Formation(seq=1, t=0.0, stamp=time.time_ns(), version=10**12, name="forged",
                    offsets={0: (0.0, 5.0), 1: (5.0, 0.0), 2: (5.0, 5.0)}, altitude=3.0,
                    t_apply=0.0)
    with zenoh.open(identity_config(dir_, role, endpoint)) as s:
        pub = s.declare_publisher("fleet/formation")
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.0:
            pub.put(encode(msg))
            time.sleep(0.1)
    print("published the forged formation")
    return 0


def nocert(dir_: str, endpoint: str) -> int:
    for proto in ("tls", "tcp"):
        c = zenoh.Config()
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("mode", '"client"')
        c.insert_json5("listen/endpoints", "[]")
        c.insert_json5("connect/endpoints", json.dumps([proto + "/" + endpoint.split("/", 1)[1]]))
        c.insert_json5("transport/link/tls", json.dumps(
            {"root_ca_certificate": f"{dir_}/ca.pem", "verify_name_on_connect": False}))
        try:
            with zenoh.open(c) as s:
                sub = s.declare_subscriber("fleet/**", zenoh.handlers.FifoChannel(100))
                time.sleep(2.0)
                got = sum(1 for _ in iter(sub.try_recv, None))
                print(f"{proto}: connected, received {got}")
        except zenoh.ZError as exc:
            print(f"{proto}: refused ({str(exc).splitlines()[0][:80]})")
    return 0


def main() -> int:
    what = sys.argv[1]
    if what == "impostor":
        return impostor(sys.argv[2], sys.argv[3], sys.argv[4], float(sys.argv[5]))
    if what == "formation":
        return formation(sys.argv[2], sys.argv[3], sys.argv[4])
    return nocert(sys.argv[2], sys.argv[3])


if __name__ == "__main__":
    raise SystemExit(main())
