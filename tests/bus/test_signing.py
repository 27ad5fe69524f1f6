"""Operator-signed configuration: what verifies, what is refused, and that the book and a
late joiner's fetch keep only what the operator signed."""

import shutil

import msgspec
import pytest

from fleetform.bus.messages import FaultRule, Faults, Formation, Reference, Topology, decode, encode
from fleetform.bus.signing import ConfigSigner, ConfigVerifier, signed_bytes
from fleetform.scenarios.book import ConfigBook
from fleetform.tools.secure import init


@pytest.fixture(scope="module")
def profiles(tmp_path_factory):
    """Two profiles (two CAs), 3 agents each."""
    out = []
    for name in ("a", "b"):
        d = tmp_path_factory.mktemp("sign") / name
        init(d, 3, [[0, 1, 2]], ["127.0.0.1"], "tls/127.0.0.1:7447")
        out.append(d)
    return out


def formation(version: int = 5, **kw) -> Formation:
    return Formation(seq=1, t=0.0, stamp=1, version=version, name="hline",
                     offsets={0: (0.0, 0.0), 1: (1.0, 0.0), 2: (2.0, 0.0)}, altitude=1.0,
                     t_apply=2.0, **kw)


def test_signed_messages_verify_after_a_republication(profiles):
    signer, verify = ConfigSigner.from_profile(profiles[0]), ConfigVerifier.from_profile(
        profiles[0])
    msgs = [formation(),
            Topology(seq=1, t=0.0, stamp=1, version=6, name="L1", n=3,
                     edges=[(0, 1), (1, 2)], pinned={0: 1.0}),
            Reference(seq=1, t=0.0, stamp=1, version=7, kind="circle",
                      params={"radius": 1.0, "period": 20.0}),
            Faults(seq=1, t=0.0, stamp=1, version=8, rules=[FaultRule(loss=0.3)], seed=4)]
    for m in msgs:
        signer.sign(m)
        assert m.sig and verify.problem(m) is None
        # an agent serving it re-encodes it with its own transport fields: still the operator's
        again = decode(encode(msgspec.structs.replace(m, seq=99, t=12.5, stamp=7)), type(m))
        assert verify.problem(again) is None


def test_unsigned_altered_moved_or_foreign_signatures_are_refused(profiles):
    signer, verify = ConfigSigner.from_profile(profiles[0]), ConfigVerifier.from_profile(
        profiles[0])
    assert "not signed" in verify.problem(formation())
    good = formation()
    signer.sign(good)
    altered = msgspec.structs.replace(good, offsets={0: (0.0, 5.0), 1: (1.0, 0.0),
                                                     2: (2.0, 0.0)})
    assert "not the operator's" in verify.problem(altered)
    # the same signature on another version, or on another kind with the same content
    assert "not the operator's" in verify.problem(msgspec.structs.replace(good, version=6))
    assert "not the operator's" in verify.problem(msgspec.structs.replace(good, t_apply=0.0))
    assert "not the operator's" in verify.problem(msgspec.structs.replace(good, sig="!!"))
    # signed by another profile's operator, or by an agent's key of this one
    other = formation()
    ConfigSigner.from_profile(profiles[1]).sign(other)
    assert "not the operator's" in verify.problem(other)
    agent = formation()
    ConfigSigner((profiles[0] / "agent-2.key").read_bytes()).sign(agent)
    assert "not the operator's" in verify.problem(agent)
    # a verified message, then a forgery of it: the memory of verified ones is by content
    assert verify.problem(good) is None
    assert "not the operator's" in verify.problem(altered)


def test_the_operator_certificate_must_be_the_profiles_operator(profiles, tmp_path):
    mixed = tmp_path / "mixed"
    shutil.copytree(profiles[0], mixed)
    shutil.copy(profiles[1] / "operator.pem", mixed / "operator.pem")  # another CA's
    with pytest.raises(ValueError, match="not issued by the profile's CA"):
        ConfigVerifier.from_profile(mixed)
    shutil.copy(profiles[0] / "agent-1.pem", mixed / "operator.pem")  # this CA, other role
    with pytest.raises(ValueError, match="not 'operator'"):
        ConfigVerifier.from_profile(mixed)
    (mixed / "operator.pem").unlink()
    with pytest.raises(ValueError, match="cannot read"):
        ConfigVerifier.from_profile(mixed)


def test_signed_bytes_cover_content_not_transport():
    a, b = formation(), formation()
    b.seq, b.t, b.stamp, b.sig = 5, 3.0, 9, "x"
    assert signed_bytes(a) == signed_bytes(b)
    b.altitude = 1.5
    assert signed_bytes(a) != signed_bytes(b)


def test_a_secured_book_holds_only_what_the_operator_signed(profiles):
    signer, verify = ConfigSigner.from_profile(profiles[0]), ConfigVerifier.from_profile(
        profiles[0])
    book = ConfigBook(verify=verify.problem)
    forged = formation(version=10**12)
    ConfigSigner((profiles[0] / "agent-2.key").read_bytes()).sign(forged)
    assert "not the operator's" in book.add(forged)
    assert "not signed" in book.add(formation(version=4))
    good = formation()
    signer.sign(good)
    assert book.add(good) is None
    assert [m.version for m in book.messages["formation"]] == [5]
    # re-signed (ECDSA signatures differ each time) is the same message, not a conflict
    again = formation()
    signer.sign(again)
    assert again.sig != good.sig and book.add(again) is None
    # an unsecured book holds the unsigned message
    assert ConfigBook().add(formation(version=4)) is None


def test_without_a_profile_nothing_is_signed_or_checked(profiles):
    from fleetform.bus.signing import profile_signer, profile_verifier
    assert profile_signer(None) is None and profile_verifier(None) is None
    assert profile_verifier(profiles[0])(formation()) is not None  # unsigned: refused
