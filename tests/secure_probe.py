"""Processes that try to get around a secured fleet, for the tests (loopback only, bounded):

    python -m tests.secure_probe impostor DIR ROLE ENDPOINT SECONDS
        holds ROLE's identity but no scruples (its own access control removed) and publishes
        well-formed fleet/1/state messages at 100 Hz: agent 1 moved 1 m, seq from 10^9
    python -m tests.secure_probe formation DIR ROLE ENDPOINT
        publishes a well-formed Formation (version 10^12) with ROLE's identity, 3 s
    python -m tests.secure_probe serve DIR ROLE ENDPOINT SECONDS
        answers configuration queries, as every agent may, with forged topology, formation,
        reference and faults (version 10^12, signed with ROLE's own key: a compromised
        agent's), for SECONDS
    python -m tests.secure_probe nocert DIR ENDPOINT
        tries to open a session with no certificate (TLS, then plain TCP) and subscribe;
        prints what happened
"""

from __future__ import annotations

import json
import sys
import time

import zenoh

from fleetform.bus.messages import FaultRule, Faults, Formation, Reference, State, Topology, encode
from fleetform.bus.signing import ConfigSigner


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


def serve(dir_: str, role: str, endpoint: str, seconds: float) -> int:
    v = 10**12
    forged = [Topology(seq=1, t=0.0, stamp=1, version=v, name="forged", n=3,
                       edges=[(1, 0), (2, 1)], pinned={2: 1.0}),
              Formation(seq=1, t=0.0, stamp=1, version=v + 1, name="forged",
                        offsets={0: (0.0, 5.0), 1: (5.0, 0.0), 2: (5.0, 5.0)}, altitude=3.0),
              Reference(seq=1, t=0.0, stamp=1, version=v + 2, kind="goto",
                        params={"x": 9.0, "y": 9.0}),
              Faults(seq=1, t=0.0, stamp=1, version=v + 3,
                     rules=[FaultRule(link="sensor", loss=1.0)])]
    signer = ConfigSigner(open(f"{dir_}/{role}.key", "rb").read())
    for m in forged:
        signer.sign(m)
    with zenoh.open(identity_config(dir_, role, endpoint)) as s:
        qs = []
        for m in forged:
            key = f"fleet/{type(m).__name__.lower()}"

            def answer(query: zenoh.Query, key: str = key, m=m) -> None:
                query.reply(key, encode(m))
            qs.append(s.declare_queryable(key, answer))
        print("serving forged configuration", flush=True)
        time.sleep(seconds)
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
    if what == "serve":
        return serve(sys.argv[2], sys.argv[3], sys.argv[4], float(sys.argv[5]))
    return nocert(sys.argv[2], sys.argv[3])


if __name__ == "__main__":
    raise SystemExit(main())
