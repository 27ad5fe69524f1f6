"""Operator-signed configuration, for fleets flown with a security profile (docs/deploy.md).

The access control decides who may *publish* a configuration key, but not what a process
*answers* when a late joiner asks for the configuration: every agent serves it, so a
compromised agent identity could hand a forged formation to the next agent that starts. With
``--secure DIR`` the operator signs every topology, formation, reference and faults message
(ECDSA P-256, SHA-256, with ``DIR/operator.key``), and agents and simd hold only messages
whose signature verifies against ``DIR/operator.pem``, a certificate of the profile's CA for
the role ``operator``.

The signature covers the message's kind and content: every field but the transport fields
``seq``, ``t`` and ``stamp`` (a republication's own) and ``sig`` itself, encoded as JSON with
sorted keys, so a message decoded and encoded again on the way still verifies.
"""

from __future__ import annotations

import base64
import binascii
from collections.abc import Callable
from pathlib import Path

import msgspec

from fleetform.bus.messages import ConfigMessage, config_kind

UNSIGNED_FIELDS = ("seq", "t", "stamp", "sig")
OPERATOR = "operator"  # the role whose key signs configuration (tools/secure.py)


def signed_bytes(msg: ConfigMessage) -> bytes:
    """What the signature of ``msg`` covers: its kind and every field but the unsigned."""
    content = {f: getattr(msg, f) for f in msg.__struct_fields__ if f not in UNSIGNED_FIELDS}
    # ids as keys become strings first (as on the wire): sorted order needs string keys
    plain = msgspec.to_builtins({"kind": config_kind(msg).name, "content": content},
                                str_keys=True)
    return msgspec.json.encode(plain, order="deterministic")


class ConfigSigner:
    """Signs configuration with the operator's private key (PEM, PKCS 8, unencrypted)."""

    def __init__(self, key_pem: bytes) -> None:
        from cryptography.hazmat.primitives import serialization
        from cryptography.hazmat.primitives.asymmetric import ec

        key = serialization.load_pem_private_key(key_pem, password=None)
        if not isinstance(key, ec.EllipticCurvePrivateKey):
            raise ValueError("the operator's key is not an EC key")
        self._key = key

    @classmethod
    def from_profile(cls, profile: str | Path) -> ConfigSigner:
        path = Path(profile) / f"{OPERATOR}.key"
        try:
            return cls(path.read_bytes())
        except OSError as exc:
            raise ValueError(f"cannot read the operator's key {path} ({exc.strerror}): only "
                             "the operator signs configuration") from None

    def sign(self, msg: ConfigMessage) -> None:
        """Set ``msg.sig`` (kept if already set: a republication signs nothing new)."""
        if msg.sig:
            return
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec

        raw = self._key.sign(signed_bytes(msg), ec.ECDSA(hashes.SHA256()))
        msg.sig = base64.b64encode(raw).decode("ascii")


class ConfigVerifier:
    """Checks that configuration was signed by the profile's operator: ``problem(msg)`` is
    None for a message that verifies, else the one-line reason to refuse it.

    The operator's certificate must be issued by the CA and name the role ``operator``, so a
    certificate copied from another role, or made by another CA, signs nothing here. Verified
    messages are remembered (a late joiner asks again, publishers repeat until confirmed)."""

    def __init__(self, operator_pem: bytes, ca_pem: bytes) -> None:
        from cryptography import x509
        from cryptography.exceptions import InvalidSignature
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import NameOID

        cert = x509.load_pem_x509_certificate(operator_pem)
        ca = x509.load_pem_x509_certificate(ca_pem)
        try:
            cert.verify_directly_issued_by(ca)
        except (InvalidSignature, ValueError, TypeError) as exc:
            raise ValueError(f"the operator's certificate is not issued by the profile's CA "
                             f"({type(exc).__name__})") from None
        names = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
        if names != [OPERATOR]:
            raise ValueError(f"the operator's certificate names {names}, not {OPERATOR!r}")
        key = cert.public_key()
        if not isinstance(key, ec.EllipticCurvePublicKey):
            raise ValueError("the operator's certificate does not hold an EC key")
        self._key = key
        self._verified: set[tuple[str, bytes]] = set()

    @classmethod
    def from_profile(cls, profile: str | Path) -> ConfigVerifier:
        d = Path(profile)
        try:
            return cls((d / f"{OPERATOR}.pem").read_bytes(), (d / "ca.pem").read_bytes())
        except OSError as exc:
            raise ValueError(f"cannot read {exc.filename} ({exc.strerror}): a secured agent "
                             "or simd checks configuration against the operator's "
                             "certificate") from None

    def problem(self, msg: ConfigMessage) -> str | None:
        if not msg.sig:
            return f"{config_kind(msg).name} version {msg.version} is not signed by the operator"
        body = signed_bytes(msg)
        if (msg.sig, body) in self._verified:
            return None
        from cryptography.exceptions import InvalidSignature
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec

        try:
            self._key.verify(base64.b64decode(msg.sig, validate=True), body,
                             ec.ECDSA(hashes.SHA256()))
        except (InvalidSignature, binascii.Error, ValueError):
            return (f"{config_kind(msg).name} version {msg.version}: the signature is not "
                    "the operator's")
        if len(self._verified) < 4096:  # bounded: a flood of forgeries is never remembered
            self._verified.add((msg.sig, body))
        return None


def profile_signer(profile: str | Path | None) -> ConfigSigner | None:
    """The operator's signer under ``--secure DIR``; None without a profile."""
    return ConfigSigner.from_profile(profile) if profile else None


def profile_verifier(profile: str | Path | None
                     ) -> Callable[[ConfigMessage], str | None] | None:
    """The signature check of a process given ``--secure DIR`` (``ConfigVerifier.problem``);
    None without a profile (nothing is checked)."""
    return ConfigVerifier.from_profile(profile).problem if profile else None
