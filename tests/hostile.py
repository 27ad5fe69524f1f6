"""A hostile publisher for tests: floods every key a fleet subscribes with malformed input
(bad JSON, wrong types and shapes, NaN, inf, absurd magnitudes, unknown ids, stale seq,
replayed duplicates), fresh messages on keys in no agent's form, odd and churning liveliness
tokens, and queries with payloads, for a bounded time, then stops. Loopback only (the
endpoint given).

    python -m tests.hostile ENDPOINT SECONDS RATE N_AGENTS
"""

from __future__ import annotations

import json
import random
import sys
import time

import zenoh

from fleetform.bus.session import make_config

GOOD_STATE = {"seq": 1, "t": 0.0, "stamp": 1, "id": 0, "tick": 0, "pos": [0.0, 0.0, 1.0],
              "vel": [0.0, 0.0, 0.0], "acc": [0.0, 0.0, 0.0], "att": [0.0, 0.0, 0.0],
              "topology_version": 1, "formation_version": 2}


def garbage(key: str, i: int, rng: random.Random) -> bytes:
    if "-" in key.split("/")[1]:
        return batch_garbage(key, i, rng)
    base = dict(GOOD_STATE, id=i)
    if key.endswith("/sensor"):
        base.update(rate=[0.0, 0.0, 0.0])
    if key.endswith("/cmd"):
        base = {"seq": 1, "t": 0.0, "stamp": 1, "id": i, "sensor_seq": 1, "tick": 0,
                "u": [2.0, 0.0, 0.0, 0.0]}
    choice = rng.randrange(9)
    if choice == 0:
        return b"{not json at all"
    if choice == 1:
        return b"\xff\xfe\x00garbage"
    if choice == 2:
        return json.dumps({**base, "pos": "up"}).encode()  # wrong type
    if choice == 3:
        return json.dumps({**base, "pos": [1.0, 2.0]}).encode()  # wrong shape
    if choice == 4:
        return json.dumps(base).replace('"t": 0.0', '"t": NaN').encode()  # NaN
    if choice == 5:
        return json.dumps(base).replace('"t": 0.0', '"t": 1e999').encode()  # inf
    if choice == 6:
        return json.dumps({**base, "pos": [1e12, 0.0, 0.0], "u": [1e12, 0, 0, 0]}).encode()
    if choice == 7:
        return json.dumps({**base, "id": 9999 if rng.random() < 0.5 else -1}).encode()
    return json.dumps(base).encode()  # seq 1 again: stale / duplicate


def batch_garbage(key: str, n: int, rng: random.Random) -> bytes:
    """For a host's batch keys (fleet/0-<n-1>/sensor, .../cmd): malformed batches, and
    well-formed ones that carry ids the key does not name or replay an old seq."""
    inner_key = "fleet/0/" + key.rsplit("/", 1)[-1]
    inner = json.loads(garbage(inner_key, 0, random.Random(1)))  # a plausible member
    field = "sensors" if key.endswith("/sensor") else "commands"
    choice = rng.randrange(4)
    if choice == 0:
        return garbage(inner_key, 0, rng)  # a lone message where a batch belongs
    if choice == 1:
        return json.dumps({"seq": 1, "t": 0.0, "stamp": 1, "tick": 0,
                           field: [garbage(inner_key, 0, rng).decode(errors="replace")]}
                          ).encode()
    if choice == 2:
        return json.dumps({"seq": 10**9, "t": 0.0, "stamp": 1, "tick": 0,
                           field: [dict(inner, id=n + 7, seq=10**9)]}).encode()  # not its id
    return json.dumps({"seq": 1, "t": 0.0, "stamp": 1, "tick": 0,
                       field: [inner]}).encode()  # stale seq


CONFIG_GARBAGE = [
    b'{"seq":1,"t":0,"stamp":1,"version":1000000,"name":"x","n":3,"edges":[[0,0]]}',  # loop
    b'{"seq":1,"t":0,"stamp":1,"version":1000001,"name":"x","n":3,"edges":[[0,7]]}',  # id
    b'{"seq":1,"t":0,"stamp":1,"version":1000002,"name":"x","offsets":{"0":[NaN,0]},'
    b'"altitude":1}',
    b'{"seq":1,"t":0,"stamp":1,"version":1000003,"kind":"spiral"}',
    b'{"seq":1,"t":0,"stamp":1,"version":1000004,"kind":"circle","params":{"period":0}}',
    b'{"seq":1,"t":0,"stamp":1,"version":1000005,"rules":[{"loss":7}]}',
    b"[1,2,3]",
]
# Keys that look like an agent's or a host's and are not (a leading zero, a digit int()
# takes or refuses, a range that is one id): well-formed, fresh messages on them must reach
# no vehicle and no agent, and odd liveliness tokens must break no reader.
ODD_KEYS = ["fleet/01/cmd", "fleet/\u0661/cmd", "fleet/\u00b2/cmd", "fleet/0-01/cmd",
            "fleet/1-1/cmd", "fleet/01/state", "fleet/\u0661/view",
            # an agent's key with more after it, or a thousand parts between
            "fleet/1/state/state", "fleet/1/cmd/cmd", "fleet/1/x/state", "fleet/0-1/cmd/cmd",
            "fleet/1/" + "x/" * 1000 + "cmd", "fleet/1/" + "x/" * 1000 + "state"]
ODD_TOKENS = ["fleet/alive/agent/\u00b2", "fleet/alive/agent/01", "fleet/alive/agent/\u0661",
              "fleet/alive/host/0-01", "fleet/alive/host/2", "fleet/alive/agent/" + "7" * 5000,
              "fleet/alive/host/0-" + "9" * 5000, "fleet/alive/agent/1/x",
              "fleet/alive/agent/" + "x/" * 1000 + "1"]
# Tokens in the grammar for agents and hosts that no fleet of a few has, declared and
# undeclared over and over (50 times a second each while the flood runs).
CHURN_TOKENS = ["fleet/alive/agent/77", "fleet/alive/host/70-71", "fleet/alive/agent/9999",
                "fleet/alive/recorder/x"]
# Queries on every queryable of a fleet, with payloads and parameters no answer uses.
QUERIES = ["fleet/**", "fleet/*/config", "fleet/1/vehicle", "fleet/topology?x=1;y",
           "fleet/faults", "fleet/alive/**"]
QUERY_PAYLOADS = [b"", b"{not json", b"\xff" * 3000, b'{"version": 1e999}']


def odd(key: str, seq: int) -> bytes:
    """A message for agent 1 that its own key would carry, fresh (a seq above any real one)."""
    if key.endswith("/cmd"):
        cmd = {"seq": seq, "t": 0.0, "stamp": 1, "id": 1, "sensor_seq": 1, "tick": 0,
               "u": [0.0, 0.0, 0.0, 0.0]}
        if "-" in key.split("/")[1]:
            return json.dumps({"seq": seq, "t": 0.0, "stamp": 1, "commands": [cmd]}).encode()
        return json.dumps(cmd).encode()
    return json.dumps(dict(GOOD_STATE, id=1, seq=seq, pos=[9.0, 9.0, 9.0])).encode()


CONFIG_KEYS = ["fleet/topology", "fleet/topology", "fleet/formation", "fleet/reference",
               "fleet/reference", "fleet/faults", "fleet/formation"]


def main() -> int:
    endpoint, seconds, rate, n = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), \
        int(sys.argv[4])
    rng = random.Random(5)
    keys = [(f"fleet/{i}/{kind}", i) for i in range(n) for kind in ("sensor", "cmd", "state")]
    # the batch keys of hosts 0-1, 0-2, ...: whichever a fleet of n runs
    keys += [(f"fleet/0-{k}/{kind}", k + 1) for k in range(1, n) for kind in ("sensor", "cmd")]
    sent = 0
    with zenoh.open(make_config(connect=[endpoint])) as s:
        pubs = {k: s.declare_publisher(k) for k, _ in keys}
        cpubs = {k: s.declare_publisher(k) for k in set(CONFIG_KEYS)}
        opubs = {k: s.declare_publisher(k) for k in ODD_KEYS}
        tokens = [s.liveliness().declare_token(k) for k in ODD_TOKENS]  # noqa: F841 - held
        churn: list[zenoh.LivelinessToken] = []
        t0 = time.monotonic()
        rounds = 0
        while time.monotonic() - t0 < seconds:
            rounds += 1
            if churn:
                for t in churn:
                    t.undeclare()
                churn = []
            else:
                churn = [s.liveliness().declare_token(k) for k in CHURN_TOKENS]
            if rounds % 10 == 0:
                s.get(QUERIES[rng.randrange(len(QUERIES))], lambda _reply: None,
                      payload=QUERY_PAYLOADS[rng.randrange(len(QUERY_PAYLOADS))], timeout=1.0)
            for _ in range(max(int(rate / 100), 1)):
                if rng.random() < 0.05:
                    k = ODD_KEYS[rng.randrange(len(ODD_KEYS))]
                    opubs[k].put(odd(k, 10**9 + sent))
                elif rng.random() < 0.1:
                    k = rng.randrange(len(CONFIG_KEYS))
                    cpubs[CONFIG_KEYS[k]].put(CONFIG_GARBAGE[k])
                else:
                    key, i = keys[rng.randrange(len(keys))]
                    pubs[key].put(garbage(key, i, rng))
                sent += 1
            time.sleep(0.01)
    print(sent)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
