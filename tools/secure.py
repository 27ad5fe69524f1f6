"""``fleet secure init DIR -n N``: a security profile for a fleet, derived from the fleet itself.

It creates a certificate authority and one identity per role (``cryptography``), and one
ready Zenoh config per role, ``DIR/<role>.json5``, that any Zenoh program can load:

- TLS links only, mutual authentication (every link presents a certificate of this CA; the
  certificate's common name is the role);
- default-deny access control derived from the roles (below), the same policy in every
  file, so every process enforces it on what it receives and sends, whether linked to a
  router or directly to a peer.

Roles: ``router``; ``simd``; ``agent-K`` for each agent and ``agents-<ids>`` for each agentd
that hosts several (``fleet up``'s default grouping, or ``--agents-per-process``), whose rules
name exactly its agents' keys, never ``fleet/*``; ``operator`` (the fleet's control
commands, ``fleet up``, ``fleet replay``); ``viewer`` (``fleet dash``, ``fleet record``).

What each may do (put = publish; sub = subscribe and receive; serve = declare a queryable
and reply; ask = query):

- agent-K: put ``fleet/K/state``, ``fleet/K/view``, ``fleet/K/cmd``; sub the states of other
  agents, its own sensor, the configuration keys, ``sim/status``; serve the configuration
  keys, ``fleet/K/config``, ``fleet/K/vehicle``; ask the configuration keys; tokens
  ``fleet/alive/agent/K`` and its claims ``fleet/alive/agent/K/*`` (bus/node.py: Claims).
  A host of several: the same for each of its agents, with its batch keys
  ``fleet/<ids>/sensor`` and ``fleet/<ids>/cmd`` and token ``fleet/alive/host/<ids>``;
- simd: put ``fleet/*/sensor`` and ``sim/status``; sub ``fleet/*/cmd`` and ``fleet/faults``;
  ask ``fleet/faults`` and ``fleet/*/vehicle``; tokens ``fleet/alive/simd`` and its claims
  ``fleet/alive/simd/*``;
- operator: put the configuration keys (topology, formation, reference, faults) and
  ``replay/**`` (``fleet replay --prefix replay/``, its tokens too); sub ``sim/status`` and
  the views; serve and ask the configuration keys; ask ``fleet/*/config``;
- viewer: only subscribe (``fleet/**``, ``sim/**``, ``replay/**``) and query; its one token
  is the recorder's, ``fleet/alive/recorder``;
- everyone: liveliness subscriptions and queries on ``fleet/alive/**`` and ``replay/**``; the
  router may pass everything (it routes; it enforces the same policy on its own links).
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from fleetform.bus import keys
from fleetform.bus.messages import CONFIG_KINDS
from fleetform.bus.session import MEETING_POINT, PROFILE_FORMAT, check_listen

if TYPE_CHECKING:  # imported where used: fleet secure alone needs cryptography
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

CONFIG_KEYS = [k.key for k in CONFIG_KINDS]
ALIVE = "fleet/alive/**"
EVERYTHING = ["fleet/**", "sim/**", "replay/**"]
MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
            "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]
# loopback addresses a profile's certificates name by default: the simulated hosts of
# ``fleet up --hosts`` live on 127.0.0.2, 127.0.0.3, ...
DEFAULT_ADDRESSES = [f"127.0.0.{k}" for k in range(1, 18)]
VALID_DAYS = 365


@dataclass
class Role:
    """What one identity may do on the bus."""

    name: str
    put: list[str] = field(default_factory=list)
    sub: list[str] = field(default_factory=list)
    serve: list[str] = field(default_factory=list)
    ask: list[str] = field(default_factory=list)
    tokens: list[str] = field(default_factory=list)


def agent_role(ids: list[int]) -> Role:
    """A lone agent (agent-K) or a host of several (agents-<ids>): exactly its keys."""
    name = f"agent-{ids[0]}" if len(ids) == 1 else f"agents-{keys.ids_spec(ids)}"
    r = Role(name)
    for i in ids:
        r.put += [keys.state(i), keys.view(i)]
        r.serve += [keys.config_held(i), keys.vehicle(i)]
        r.tokens += [keys.agent_alive(i), keys.claims(keys.agent_alive(i))]
    if len(ids) == 1:
        r.put.append(keys.cmd(ids[0]))
        r.sub.append(keys.sensor(ids[0]))
    else:
        r.put.append(keys.host_cmd(ids))
        r.sub.append(keys.host_sensor(ids))
        r.tokens.append(keys.host_alive(ids))
    r.sub += [keys.ALL_STATES, *CONFIG_KEYS, keys.SIM_STATUS]
    r.serve += CONFIG_KEYS
    r.ask += [*CONFIG_KEYS, ALIVE]
    return r


def roles(n: int, groups: list[list[int]]) -> list[Role]:
    """Every role of a fleet of n agents hosted as ``groups`` (lone agents always too)."""
    out = [
        Role("simd", put=["fleet/*/sensor", keys.SIM_STATUS], sub=[keys.ALL_CMDS, keys.FAULTS],
             ask=[keys.FAULTS, keys.ALL_VEHICLES, ALIVE],
             tokens=[keys.SIMD_ALIVE, keys.SIMD_CLAIMS]),
        # replay/**: fleet replay --prefix replay/, its agents' tokens too (no one flying
        # watches them: the fleet's liveliness is fleet/alive/**)
        Role("operator", put=[*CONFIG_KEYS, "replay/**"], sub=[keys.SIM_STATUS, keys.ALL_VIEWS],
             serve=CONFIG_KEYS, ask=[*CONFIG_KEYS, keys.ALL_CONFIG_HELD, ALIVE],
             tokens=["replay/**"]),
        Role("viewer", sub=EVERYTHING,
             ask=[*CONFIG_KEYS, keys.ALL_CONFIG_HELD, ALIVE, "replay/**"],
             tokens=[keys.ALL_RECORDERS]),
    ]
    out += [agent_role([i]) for i in range(n)]
    out += [agent_role(g) for g in groups if len(g) > 1]
    return out


def _rule(rid: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> dict:
    return {"id": rid, "messages": messages, "flows": flows, "permission": "allow",
            "key_exprs": key_exprs}


def access_control(all_roles: list[Role]) -> dict:
    """The default-deny policy: per role, what it may send (ingress, as others see it) and
    receive (egress); declarations and liveliness told to everyone; the router trusted to
    route (it enforces the same policy on its own links)."""
    rules = [
        _rule("router", MESSAGES, ["ingress", "egress"], ["**"]),
        # telling anyone who subscribes or serves what, who is alive, or passing a query on
        # (its answer is what is checked) gives nothing away; a wildcard declaration or
        # query (fleet/*/cmd, fleet/*/config) could match no narrower rule of the receiver
        _rule("tell", ["declare_subscriber", "declare_queryable", "liveliness_token",
                       "declare_liveliness_subscriber", "liveliness_query", "query"],
              ["egress"], EVERYTHING),
        # following liveliness: the fleet's, and a replay's (fleet replay --prefix replay/)
        _rule("alive", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"],
              [ALIVE, "replay/**"]),
        _rule("alive-replies", ["reply"], ["egress"], [ALIVE, "replay/**"]),
    ]
    subjects = [{"id": "router", "cert_common_names": ["router"]}]
    policies = [{"id": "router", "rules": ["router"], "subjects": ["router"]}]
    for r in all_roles:
        mine = []

        def add(suffix: str, messages: list[str], flows: list[str], key_exprs: list[str],
                r: Role = r, mine: list[str] = mine) -> None:
            if key_exprs:
                rules.append(_rule(f"{r.name}/{suffix}", messages, flows, key_exprs))
                mine.append(f"{r.name}/{suffix}")
        add("put", ["put", "delete"], ["ingress"], r.put)
        add("receive", ["put", "delete"], ["egress"], r.sub)
        add("subscribe", ["declare_subscriber"], ["ingress"], r.sub)
        add("serve", ["declare_queryable", "reply"], ["ingress"], r.serve)
        add("ask", ["query"], ["ingress"], r.ask)
        add("answers", ["reply"], ["egress"], r.ask)
        add("token", ["liveliness_token"], ["ingress"], r.tokens)
        subjects.append({"id": r.name, "cert_common_names": [r.name]})
        policies.append({"id": r.name, "rules": [*mine, "tell", "alive", "alive-replies"],
                         "subjects": [r.name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def permitted(config_file: str | Path, role: str, what: str = "put") -> list[str]:
    """The key expressions ``role`` may send as ``what`` (``put``, ``token``, ...: the rules
    ``<role>/<what>`` of access_control) by the policy in a profile's config file."""
    conf = json.loads(Path(config_file).read_text())
    return [k for rule in conf.get("access_control", {}).get("rules", [])
            if rule.get("id") == f"{role}/{what}" for k in rule.get("key_exprs", [])]


# -- certificates --------------------------------------------------------------------------
def _write_private(path: Path, data: bytes) -> None:
    """Owner-only from the first byte (no window in which others may read it)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization
    return cert.public_bytes(serialization.Encoding.PEM)


def make_ca(dir_: Path) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A new certificate authority (EC P-256), kept in DIR/ca.pem and DIR/ca.key."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "fleetform CA"),
                      x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fleetform")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                         crl_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))
    _write_private(dir_ / "ca.key", _pem_key(key))
    _write_private(dir_ / "ca.pem", _pem_cert(cert))
    return key, cert


def make_identity(dir_: Path, role: str, ca_key: ec.EllipticCurvePrivateKey,
                  ca_cert: x509.Certificate, addresses: list[str]) -> None:
    """DIR/<role>.pem and DIR/<role>.key: the role as the certificate's common name, valid
    for both ends of a TLS link, naming the addresses it may be reached at."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    names: list[x509.GeneralName] = [x509.DNSName("localhost")]
    for a in addresses:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(a)))
        except ValueError:
            names.append(x509.DNSName(a))
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, role)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .sign(ca_key, hashes.SHA256()))
    _write_private(dir_ / f"{role}.key", _pem_key(key))
    _write_private(dir_ / f"{role}.pem", _pem_cert(cert))


def role_config(dir_: Path, role: str, policy: dict, meeting: str) -> dict:
    """A complete Zenoh config for one role: loopback TLS endpoints, mTLS with its own
    identity, the fleet's access control."""
    d = dir_.resolve()
    tls = {"root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True,
           "verify_name_on_connect": True,
           "listen_certificate": str(d / f"{role}.pem"),
           "listen_private_key": str(d / f"{role}.key"),
           "connect_certificate": str(d / f"{role}.pem"),
           "connect_private_key": str(d / f"{role}.key")}
    router = role == "router"
    return {
        "mode": "router" if router else "peer",
        "connect": {"endpoints": [] if router else [meeting], "timeout_ms": -1,
                    "exit_on_failure": False,
                    "retry": {"period_init_ms": 100, "period_max_ms": 1000,
                              "period_increase_factor": 2}},
        "listen": {"endpoints": [meeting if router else "tls/127.0.0.1:0"]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"protocols": ["tls"], "tls": tls}},
        "access_control": policy,
    }


def init(dir_: Path, n: int, groups: list[list[int]], addresses: list[str],
         meeting: str) -> list[str]:
    """Write the profile; the roles created."""
    dir_.mkdir(parents=True, exist_ok=True)
    os.chmod(dir_, 0o700)
    all_roles = roles(n, groups)
    policy = access_control(all_roles)
    ca_key, ca_cert = make_ca(dir_)
    names = ["router", *(r.name for r in all_roles)]
    for role in names:
        make_identity(dir_, role, ca_key, ca_cert, addresses)
        _write_private(dir_ / f"{role}.json5", json.dumps(
            role_config(dir_, role, policy, meeting), indent=1).encode())
    manifest = {"format": PROFILE_FORMAT, "agents": n,
                "hosts": [keys.ids_spec(g) for g in groups], "roles": names,
                "meeting_point": meeting, "addresses": addresses}
    _write_private(dir_ / "fleet.json", json.dumps(manifest, indent=1).encode())
    return names


def export(src: Path, roles: list[str], dst: Path, at: Path | None = None) -> list[str]:
    """What a machine running ``roles`` needs, from the profile ``src`` into ``dst``: each
    role's certificate, key and Zenoh config (its file paths pointing to ``at``, where the
    bundle will be on that machine; default ``dst``), the CA's certificate, the operator's
    certificate (signed configuration is checked against it: bus/signing.py) and
    fleet.json. Never the CA's key, nor another role's key. Returns the files written."""
    try:
        manifest = json.loads((src / "fleet.json").read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{src} is not a security profile ({exc})") from None
    unknown = [r for r in roles if r not in manifest.get("roles", [])]
    if unknown:
        raise ValueError(f"no role {', '.join(unknown)} in {src} (it has "
                         f"{', '.join(manifest.get('roles', []))})")
    if dst.exists() and any(dst.iterdir()):
        raise ValueError(f"{dst} is not empty")
    if at is not None and not at.is_absolute():
        raise ValueError(f"--at must be an absolute path, got {at}")
    old, new = str(src.resolve()), str(at) if at is not None else str(dst.resolve())
    dst.mkdir(parents=True, exist_ok=True)
    os.chmod(dst, 0o700)
    files = ["ca.pem", "operator.pem"]
    for role in roles:
        files += [f"{role}.pem", f"{role}.key"]
    for name in dict.fromkeys(files):  # the operator's certificate once
        _write_private(dst / name, (src / name).read_bytes())
    for role in roles:
        conf = json.loads((src / f"{role}.json5").read_text())
        tls = conf["transport"]["link"]["tls"]
        for k, v in tls.items():
            if isinstance(v, str) and v.startswith(old + os.sep):
                tls[k] = new + v[len(old):]
        _write_private(dst / f"{role}.json5", json.dumps(conf, indent=1).encode())
    manifest["exported"] = roles
    _write_private(dst / "fleet.json", json.dumps(manifest, indent=1).encode())
    return [*dict.fromkeys(files), *(f"{r}.json5" for r in roles), "fleet.json"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("secure", help="security profiles (TLS, mutual auth, access control)")
    ss = s.add_subparsers(dest="secure_command", required=True, metavar="COMMAND")
    i = ss.add_parser("init", help="create a CA, one identity and one zenoh config per role",
                      description=__doc__.split("\n\n", 1)[1],
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    i.add_argument("dir", metavar="DIR", help="where to write it (created owner-only)")
    i.add_argument("-n", type=int, required=True, help="number of agents")
    i.add_argument("--agents-per-process", type=int, default=None, metavar="K",
                   help="also identities for agentd processes hosting K agents each "
                        "(default: fleet up's own grouping)")
    i.add_argument("--address", action="append", default=None, metavar="ADDR",
                   help="an address (IP or DNS name) the certificates name; repeatable "
                        f"(default: {DEFAULT_ADDRESSES[0]} .. {DEFAULT_ADDRESSES[-1]})")
    i.add_argument("--meeting", default="tls/" + MEETING_POINT.split("/", 1)[1],
                   metavar="ENDPOINT", help="the meeting point the configs name")
    i.add_argument("--force", action="store_true", help="overwrite an existing profile")
    i.set_defaults(func=run_init)
    e = ss.add_parser("export", help="copy what one machine's roles need into a directory of "
                                     "its own (never the CA's key)",
                      description="Copy from the profile DIR what a machine running ROLE... "
                                  "needs: each role's certificate, key and zenoh config, the "
                                  "CA's and the operator's certificates (agents and simd check "
                                  "signed configuration against it) and fleet.json, into OUT, "
                                  "owner-only. The configs name their files under --at (where "
                                  "OUT will be on that machine; default OUT itself). Use it "
                                  "there as '--secure OUT'.")
    e.add_argument("dir", metavar="DIR", help="the profile ('fleet secure init')")
    e.add_argument("roles", nargs="+", metavar="ROLE",
                   help="roles of that machine: agent-3, agents-0-49, simd, router, operator, "
                        "viewer (DIR/fleet.json lists them)")
    e.add_argument("--to", required=True, metavar="OUT", help="a new or empty directory")
    e.add_argument("--at", default=None, metavar="PATH",
                   help="where OUT will be on the target machine (default: OUT)")
    e.set_defaults(func=run_export)


def run_init(args: argparse.Namespace) -> int:
    from fleetform.tools.launcher import host_groups

    if args.n < 1:
        raise ValueError(f"-n must be >= 1, got {args.n}")
    check_listen(args.meeting)  # the router's config listens there
    d = Path(args.dir)
    if (d / "ca.key").exists() and not args.force:
        raise ValueError(f"{d} already holds a profile (its CA); --force to replace it")
    groups = host_groups(args.n, args.agents_per_process)
    names = init(d, args.n, groups, args.address or DEFAULT_ADDRESSES, args.meeting)
    print(f"wrote a security profile for {args.n} agents to {d}: CA and {len(names)} "
          f"identities ({', '.join(names[:6])}{', ...' if len(names) > 6 else ''}), each "
          f"with its zenoh config {d}/<role>.json5 (owner-only)")
    return 0


def run_export(args: argparse.Namespace) -> int:
    out = Path(args.to)
    files = export(Path(args.dir), args.roles, out, Path(args.at) if args.at else None)
    print(f"wrote {len(files)} files for {', '.join(args.roles)} to {out} (owner-only; no CA "
          f"key{'' if 'operator' in args.roles else ', no operator key'}): use it as "
          f"--secure {args.at or out}")
    return 0
