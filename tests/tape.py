"""A stand-in publisher for tests of a daemon's put order."""


class Tape:
    """Stands in for a publisher: what was put, in order, as (what, payload) on one tape
    that several stand-ins (and monkeypatched calls) share."""

    def __init__(self, tape: list, what: str) -> None:
        self.tape, self.what = tape, what

    def put(self, payload: bytes) -> None:
        self.tape.append((self.what, payload))
