"""argparse value types shared by the daemons and the ``fleet`` commands: each gives a
one-line error (argparse's own form, after the usage)."""

from __future__ import annotations

import argparse


def _parsed(text: str, kind: type, what: str):
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None


def _number(text: str) -> float:
    return _parsed(text, float, "a number")


def probability(text: str) -> float:
    v = _number(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"a probability is between 0 and 1, got {v}")
    return v


def finite(text: str) -> float:
    """Any finite number (a sim time, which may lie in the past)."""
    v = _number(text)
    if not (-1e12 < v < 1e12):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {v}")
    return v


def nonneg(text: str) -> float:
    v = _number(text)
    if not (v >= 0.0 and v < 1e6):
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def positive(text: str) -> float:
    v = _number(text)
    if not (v > 0.0 and v < 1e9):
        raise argparse.ArgumentTypeError(f"must be > 0, got {v}")
    return v


def _integer(text: str) -> int:
    return _parsed(text, int, "a whole number")


def count(text: str) -> int:
    """A whole number >= 1 (hosts, columns, rows)."""
    v = _integer(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def seed(text: str) -> int:
    """A spawn seed (numpy's generators take whole numbers >= 0)."""
    v = _integer(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"a seed is a whole number >= 0, got {v}")
    return v


def port(text: str) -> int:
    """A TCP port to listen on, 1 .. 65535."""
    v = _integer(text)
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 1 .. 65535, got {v}")
    return v


def window(text: str) -> tuple[float, float]:
    """T0:T1 (sim seconds, T1 > T0): an outage window."""
    a, sep, b = text.partition(":")
    try:
        t0, t1 = float(a), float(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"an outage is T0:T1 in sim seconds, got {text!r}") \
            from None
    if not sep or not t1 > t0:
        raise argparse.ArgumentTypeError(f"an outage is T0:T1 with T1 > T0, got {text!r}")
    return t0, t1


def burst(text: str) -> tuple[float, float, float]:
    """ENTER:LEAVE[:LOSS], probabilities of the Gilbert-Elliott burst loss model."""
    parts = text.split(":")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) not in (2, 3) or not all(0.0 <= v <= 1.0 for v in vals):
        raise argparse.ArgumentTypeError("--burst is ENTER:LEAVE[:LOSS], probabilities "
                                         f"(Gilbert-Elliott), got {text!r}")
    return vals[0], vals[1], vals[2] if len(vals) == 3 else 1.0
